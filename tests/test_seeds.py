"""Per-stage randomness: each stage of an episode draws from its own child of the episode seed.

An extra draw in one stage (here the expert) must leave every other stage's draws as they were:
the scene layout, the camera jitter, the depth noise and the audio levels.
"""
import numpy as np
import pytest

import fino_sim  # noqa: F401  (registers the ids, selects EGL before MuJoCo loads)
from fino_sim.seeds import RNG_STAGES, stage_rngs


@pytest.fixture(scope="module")
def env():
    from fino_sim.rollout import make_env

    e = make_env("push", robot="Panda", size=32, fps=2.5)
    yield e
    e.close()


def _reset(env, seed):
    obs, _ = env.reset(seed=seed)
    audio = {k: v for k, v in env._audio_stream.ep.items()}
    return dict(env.randomization), env.layout, obs["depth"].copy(), audio


def test_stage_rngs_are_independent_children_of_the_seed():
    a, b = stage_rngs(5), stage_rngs(5)
    assert list(a) == list(RNG_STAGES)
    draws = {k: a[k].random(4) for k in a}
    assert all(np.array_equal(draws[k], b[k].random(4)) for k in b), "same seed, same stage draws"
    assert len({tuple(v) for v in draws.values()}) == len(RNG_STAGES), "stages share a stream"
    assert not np.array_equal(stage_rngs(6)["layout"].random(4), draws["layout"])


@pytest.mark.sim
def test_extra_expert_draw_leaves_other_stages_unchanged(env, monkeypatch):
    before = _reset(env, 11)
    original = type(env)._expert

    def greedy_expert(self, rng):
        rng.random(17)  # a stage that draws more than it used to
        return original(self, rng)

    monkeypatch.setattr(type(env), "_expert", greedy_expert)
    after = _reset(env, 11)
    rand_b, layout_b, depth_b, audio_b = before
    rand_a, layout_a, depth_a, audio_a = after
    assert rand_a == rand_b  # layout, lights, camera jitter
    for k in layout_b:
        assert np.array_equal(np.asarray(layout_a[k]), np.asarray(layout_b[k])), f"layout {k!r} moved"
    assert np.array_equal(depth_a, depth_b), "depth noise moved"
    assert audio_a == audio_b, "audio levels moved"


@pytest.mark.sim
def test_unseeded_reset_follows_the_first_seed(env):
    env.reset(seed=3)
    seeded = dict(env.randomization)
    env.reset()
    r1 = dict(env.randomization)
    env.reset(seed=3)
    env.reset()
    assert dict(env.randomization) == r1
    assert r1 != seeded
