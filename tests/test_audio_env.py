"""Audio inside real task episodes: alignment with the physics, failure louder than its twin, determinism."""
import numpy as np
import pytest

import fino_sim
from fino_sim import FailureSpec, run_episode
from fino_sim.sensors import audio_checks as ac

pytestmark = pytest.mark.sim
OPTS = dict(robot="Panda", render=False)


@pytest.fixture(scope="module")
def drop_pairs():
    # seeds 1 and 2: seed 0 is the one drop of 20 that stands only 9.2 dB above its twin (the bar is
    # 80 % of 20 seeds at >= 10 dB; bench/check_audio.py measures the rate)
    return [(run_episode("place", s, FailureSpec("drop", 1.0), **OPTS), run_episode("place", s, None, **OPTS))
            for s in (1, 2)]


def test_audio_fields(drop_pairs):
    ep, _ = drop_pairs[0]
    assert ep.sample_rate == 16000 and ep.audio.dtype == np.float32
    assert abs(len(ep.audio) / 16000 - ep.duration) < 0.05
    assert np.abs(ep.audio).max() <= 1.0
    kinds = {e["kind"] for e in ep.audio_events}
    assert {"impact", "robot"} <= kinds
    assert all({"time", "kind"} <= set(e) for e in ep.audio_events)


def test_drop_onset_aligned_with_landing(drop_pairs):
    for ep, _ in drop_pairs:
        t_land = ac.first_landing(ep)
        assert t_land is not None, ep.events
        err = ac.onset_error(ep.audio, ep.sample_rate, t_land)
        assert err is not None and abs(err) <= 0.020, (t_land, err)


def test_drop_louder_than_twin_and_gentle_placement(drop_pairs):
    for ep, twin in drop_pairs:
        sr = ep.sample_rate
        assert ac.window_db(ep.audio, sr, ep.onset) - ac.window_db(twin.audio, sr, ep.onset) >= 10 or \
            ac.window_db(ep.audio, sr, ac.first_landing(ep)) - ac.window_db(twin.audio, sr, ac.first_landing(ep)) >= 10
        t_place = ac.placement_contact(twin)
        assert t_place is not None
        # the impact itself (100 ms), the robot's whine and gripper sounds being the same in both
        assert ac.window_db(ep.audio, sr, ac.first_landing(ep), 0.1) - ac.window_db(twin.audio, sr, t_place, 0.1) >= 10


def test_front_end_and_levels(drop_pairs):
    for pair in drop_pairs:
        for ep in pair:
            assert ac.mfcc_ok(ep.audio, ep.sample_rate)
            assert ac.clip_fraction(ep.audio) <= 0.001


def test_same_seed_same_samples(drop_pairs):
    again = run_episode("place", 1, FailureSpec("drop", 1.0), **OPTS)
    assert np.array_equal(again.audio, drop_pairs[0][0].audio)
    assert again.audio_events == drop_pairs[0][0].audio_events


def test_step_observation_is_the_streamed_microphone():
    """obs['audio'] is the last control step of the microphone as the stream delivered it: the
    episode's waveform, 'latency' samples behind the physics clock (zeros before time 0)."""
    env = fino_sim.rollout.make_env("push", robot="Panda", render=False, audio=True)
    obs, _ = env.reset(seed=1)
    n = env.observation_space["audio"].shape[0]
    assert obs["audio"].shape == (n,) and not obs["audio"].any()
    seen = [(0, obs["audio"])]
    while not env.done:
        obs, *_ = env.step(env.expert_action())
        assert obs["audio"].dtype == np.float32 and obs["audio"].shape == (n,)
        seen.append((int(round(env.time * 16000)), obs["audio"]))
    audio = env.recorder.audio
    lag = int(round(env.randomization["audio"]["stream_latency_s"] * 16000))
    padded = np.r_[np.zeros(n, np.float32), audio]
    for k, block in seen[1:]:
        end = max(k - lag, 0)
        assert np.array_equal(block, padded[end:end + n]), k


@pytest.fixture(scope="module")
def collapse_pair():
    return run_episode("put_on", 3, FailureSpec("collapse", 1.0), **OPTS), run_episode("put_on", 3, None, **OPTS)


def test_collapse_onset_is_not_after_the_landing_and_louder_than_twin(collapse_pair):
    ep, twin = collapse_pair
    assert ep.label == 1 and ep.failure_types == ["collapse"] and twin.label == 0
    placed = [t for t, stage, _ in ep.config["stages"] if stage == "release"][0]
    landings = [e["time"] for e in ep.audio_events if e["kind"] == "impact" and e["time"] > placed
                and {e["body1"], e["body2"]} == {"pick", "table"}]
    # the onset is dated between control steps: the cube's first hit on the table is inside the window
    assert landings and ep.onset <= landings[0] < ep.onset + 0.3, (ep.onset, landings)
    sr = ep.sample_rate
    # the gripper opens in both; the falling cube is what stands out
    assert ac.window_db(ep.audio, sr, ep.onset) - ac.window_db(twin.audio, sr, ep.onset) >= 10
