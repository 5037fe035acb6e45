"""Causal block-wise audio (AudioStream): the streamed blocks are the offline signal, bit for bit."""
from __future__ import annotations

import dataclasses

import fino_sim  # noqa: F401  (sets MUJOCO_GL before mujoco loads)

# isort: split
import mujoco
import numpy as np
import pytest
from test_audio import box_scene, robot_log

from fino_sim.sensors.audio import AudioConfig, AudioStream, RobotSoundLog, synthesize
from fino_sim.sensors.contacts import ContactLog, ContactLogger

FS = 16000


@pytest.fixture(scope="module")
def episode():
    """A real push episode (Panda, expert, no rendering): its contact and robot logs."""
    from fino_sim.rollout import make_env

    env = make_env("push", robot="Panda", render=False, audio=True)
    env.reset(seed=0)
    while not env.done:
        env.step(env.expert_action())
    log = env._contacts.to_arrays()
    assert log.n_impacts >= 1 and log.n_slides >= 1
    return log, env._robot_sound, float(env.time)


def stream(log, robot, t_ends, seed, config=None, truncate=False):
    s = AudioStream(np.random.default_rng(seed), config)
    blocks = []
    for t in t_ends:
        blocks.append(s.advance(truncated(log, t) if truncate else log,
                                truncated_robot(robot, t) if truncate else robot, t))
    out = s.finish(t_ends[-1])
    blocks.append(out[0][sum(map(len, blocks)):])  # the last `latency` samples, delivered by finish
    return blocks, out


def joined(blocks, audio):
    """The delivered blocks and the tail ``finish`` adds (the samples still in the stream's lag)."""
    n = sum(map(len, blocks))
    assert 0 < len(audio) - n <= 0.008 * FS
    return np.concatenate(blocks + [audio[n:]])


def truncated(log: ContactLog, t_end: float) -> ContactLog:
    """The log without its entries at or after ``t_end``."""
    i, s = log.impact_time < t_end, log.slide_time < t_end
    return dataclasses.replace(
        log, impact_time=log.impact_time[i], impact_body1=log.impact_body1[i], impact_body2=log.impact_body2[i],
        impact_speed=log.impact_speed[i], impact_impulse=log.impact_impulse[i], impact_mass=log.impact_mass[i],
        impact_radius=log.impact_radius[i], impact_pos=log.impact_pos[i], slide_time=log.slide_time[s],
        slide_body1=log.slide_body1[s], slide_body2=log.slide_body2[s], slide_force=log.slide_force[s],
        slide_speed=log.slide_speed[s])


def truncated_robot(robot: RobotSoundLog, t_end: float) -> RobotSoundLog:
    out = RobotSoundLog()
    t, q, g = robot.to_arrays()
    for k in np.flatnonzero(t < t_end):
        out.append(t[k], q[k], g[k])
    return out


def irregular(duration: float, seed: int) -> list[float]:
    """Block ends: 0 to 130 ms apart, some off the sample grid, some repeated (empty blocks)."""
    rng = np.random.default_rng(seed)
    t, out = 0.0, []
    while t < duration:
        t = min(t + float(rng.choice([0.0, 1 / FS, 0.0031, rng.uniform(0, 0.13)])), duration)
        out.append(t)
    return out


@pytest.mark.sim
def test_stream_equals_offline_on_a_real_episode(episode):
    log, robot, duration = episode
    audio, events, info = synthesize(log, robot, duration, np.random.default_rng(5), return_info=True)
    assert len(audio) == round(duration * FS) and audio.dtype == np.float32
    steps = list(np.arange(1, round(duration / 0.05) + 1) * 0.05)
    for t_ends in (steps, irregular(duration, 0)):
        blocks, (a2, e2, i2) = stream(log, robot, t_ends, 5)
        assert all(b.dtype == np.float32 for b in blocks)
        lag = round(i2["stream_latency_s"] * FS)  # the stream delivers this many samples behind the clock
        ends = np.maximum.accumulate(np.maximum(np.round(np.array(t_ends) * FS).astype(int) - lag, 0))
        assert [len(b) for b in blocks[:-1]] == list(np.diff(np.r_[0, ends]))
        assert len(blocks[-1]) == len(audio) - ends[-1] == lag
        assert np.array_equal(np.concatenate(blocks), audio) and np.array_equal(a2, audio)
        assert e2 == events and i2 == info
    kinds = {e["kind"] for e in events}
    assert {"impact", "slide", "robot"} <= kinds, kinds


@pytest.mark.sim
def test_advance_reads_no_entry_at_or_after_t_end(episode):
    log, robot, duration = episode
    t_ends = irregular(duration, 1)
    full, (a_full, e_full, _) = stream(log, robot, t_ends, 2)
    cut, (a_cut, e_cut, _) = stream(log, robot, t_ends, 2, truncate=True)
    assert all(np.array_equal(x, y) for x, y in zip(full, cut, strict=True))
    assert np.array_equal(a_full, a_cut) and e_full == e_cut


@pytest.mark.sim
def test_live_logger_stepped_in_control_steps_matches_offline():
    """A box dropped on a table, logged live and streamed every 50 ms (25 substeps): impacts found in
    a step's first substep are dated into the previous step, and the stream still equals the offline
    render of the same log."""
    for seed in range(3):
        rng = np.random.default_rng(seed)
        m, d = box_scene(float(rng.uniform(0.1, 0.2)), tuple(rng.uniform(-10, 10, 2)))
        logger = ContactLogger(m, {0: "table", 1: "wood"}, rng=rng)
        robot = robot_log(1.0, seed)
        s = AudioStream(np.random.default_rng(seed))
        blocks = []
        for k in range(1, 21):
            for _ in range(25):
                mujoco.mj_step(m, d)
                logger.record(d)
            blocks.append(s.advance(logger, robot, k * 0.05))
        audio, events, info = s.finish(1.0)
        ref, ref_events, ref_info = synthesize(logger, robot, 1.0, np.random.default_rng(seed), return_info=True)
        assert np.array_equal(joined(blocks, audio), ref) and np.array_equal(audio, ref)
        assert events == ref_events and info == ref_info
        assert [e["kind"] for e in events].count("impact") >= 1
        assert 0 < info["stream_latency_s"] <= 0.008


@pytest.mark.sim
def test_finish_renders_the_last_block_and_same_seed_same_samples(episode):
    log, robot, duration = episode
    blocks, (audio, events, info) = stream(log, robot, [0.5, 1.0, 1.0, 2.3], 9)
    s = AudioStream(np.random.default_rng(9))
    first = [s.advance(log, robot, t) for t in (0.5, 1.0, 1.0, 2.3)]
    a2, e2, _ = s.finish(duration)  # renders [2.3 s, duration) from the logs given last
    assert np.array_equal(a2[:len(audio)], audio)
    assert np.array_equal(np.concatenate(first), audio[:sum(map(len, first))])
    assert np.array_equal(a2, synthesize(log, robot, duration, np.random.default_rng(9))[0])
    assert np.isfinite(a2).all() and np.abs(a2).max() <= 1.0
    other = synthesize(log, robot, duration, np.random.default_rng(10))[0]
    assert not np.array_equal(other, a2)
    with pytest.raises(RuntimeError, match="finished"):
        s.advance(log, robot, duration + 1)
    s = AudioStream(np.random.default_rng(0))
    s.advance(log, robot, 1.0)
    with pytest.raises(ValueError, match="before the previous t_end"):
        s.advance(log, robot, 0.5)


@pytest.mark.sim
def test_clipping_is_counted_and_never_wraps(episode):
    log, robot, duration = episode
    loud = AudioConfig(level_dbfs=30.0, whine_dbfs_range=(0.0, 0.0))
    blocks, (audio, _, info) = stream(log, robot, irregular(duration, 3), 4, loud)
    assert info["clipped_samples"] > 0 and info["clip_fraction"] == info["clipped_samples"] / len(audio)
    assert np.abs(audio).max() <= 1.0 and np.count_nonzero(np.abs(audio) == 1.0) >= info["clipped_samples"]
    assert np.isfinite(audio).all() and np.array_equal(np.concatenate(blocks), audio)


@pytest.mark.sim
def test_scrape_continues_smoothly_across_blocks():
    """A box pushed across the table for 0.6 s: streamed in 50 ms blocks, the scrape runs through
    the block boundaries without a step (the largest sample-to-sample change there is no larger
    than inside the blocks)."""
    m, d = box_scene(0.0)
    d.qpos[2] = 0.0299
    logger = ContactLogger(m, {0: "table", 1: "hard_plastic"}, rng=np.random.default_rng(0))
    mujoco.mj_forward(m, d)
    logger.prime(d)
    quiet = AudioConfig(room_noise_dbfs_range=(-140, -140), fan_noise_dbfs_range=(-140, -140),
                        hum_dbfs_range=(-140, -140), self_noise_dbfs_range=(-140, -140))
    s = AudioStream(np.random.default_rng(3), quiet)
    blocks = []
    for k in range(1, 21):
        for _ in range(25):
            if 0.2 < d.time < 0.8:
                d.qvel[0] = 0.1
            mujoco.mj_step(m, d)
            logger.record(d)
        blocks.append(s.advance(logger, None, k * 0.05))
    audio, events, _ = s.finish(1.0)
    slides = [e for e in events if e["kind"] == "slide"]
    assert len(slides) == 1 and slides[0]["distance_m"] > 0.04  # one run through 12 blocks
    assert np.array_equal(joined(blocks, audio), audio)
    x = audio.astype(np.float64)
    diff = np.abs(np.diff(x))
    edges = np.cumsum([len(b) for b in blocks]) - 1
    inside = np.ones(len(diff), bool)
    inside[edges] = False
    during = (np.arange(len(diff)) > 0.3 * FS) & (np.arange(len(diff)) < 0.7 * FS)
    assert np.sqrt(np.mean(x[int(0.3 * FS):int(0.7 * FS)] ** 2)) > 1e-4  # the scrape is there
    assert diff[edges[during[edges]]].max() <= diff[inside & during].max()


def test_impact_logged_after_its_step_ends_is_still_rendered_in_full():
    """The logger dates an impact found at a step's first substep up to one substep before the step
    began; it reaches the stream one block late and must sound as it does offline."""
    from test_audio import hand_log

    full = hand_log([(0.0995, 0, 1, 2.0), (0.3, 0, 2, 1.0)])
    early = truncated(full, 0.099)  # what the live log held at t_end = 0.1
    s = AudioStream(np.random.default_rng(0))
    blocks = [s.advance(early, None, 0.1), s.advance(full, None, 0.2), s.advance(full, None, 0.5)]
    audio, events, _ = s.finish(0.5)
    ref, ref_events = synthesize(full, None, 0.5, np.random.default_rng(0))
    assert np.array_equal(joined(blocks, audio), ref) and events == ref_events
    assert [e["kind"] for e in events] == ["bead", "bead"]


def test_hand_made_log_streamed_in_any_blocks_equals_offline():
    """Impacts, slides and a moving arm, streamed in blocks from 0 to 900 ms (longer than one
    internal pass), equal the offline render bit for bit."""
    from test_audio import hand_log

    log = hand_log([(0.0995, 0, 1, 2.0), (0.3, 0, 2, 1.0), (0.3004, 1, 2, 0.5), (1.2, 0, 1, 3.0)])
    t = np.arange(0.4, 1.0, 0.002)  # bead A slides on the table 0.4-1.0 s (0.2 N, 0.1 m/s), a gap at 0.7 s
    t = t[np.abs(t - 0.7) > 0.01]
    log = dataclasses.replace(log, slide_time=t, slide_body1=np.zeros(len(t), np.int32),
                              slide_body2=np.ones(len(t), np.int32), slide_force=np.full(len(t), 0.2),
                              slide_speed=np.full(len(t), 0.1))
    robot = robot_log(1.6, 0)
    ref, ref_events, ref_info = synthesize(log, robot, 1.6, np.random.default_rng(7), return_info=True)
    for seed in range(3):
        rng = np.random.default_rng(seed)
        t_ends, t_end = [], 0.0
        while t_end < 1.6:
            t_end = min(t_end + float(rng.choice([0.0, 0.0031, 0.05, rng.uniform(0.0, 0.9)])), 1.6)
            t_ends.append(t_end)
        blocks, (audio, events, info) = stream(log, robot, t_ends, 7)
        assert np.array_equal(np.concatenate(blocks), ref) and np.array_equal(audio, ref)
        assert events == ref_events and info == ref_info
    kinds = [e["kind"] for e in ref_events]
    assert kinds.count("slide") == 2 and kinds.count("bead") == 4 and "robot" in kinds
