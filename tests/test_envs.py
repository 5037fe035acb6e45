"""Gymnasium contract of the five task envs (issue 2, acceptance 2, 5, 6).

check_env for every registered id, observation dtypes, same-seed determinism rollouts,
``reset(seed=...)`` independent of global RNGs, ValueErrors for bad task/mode/robot, Episode
fields, and rendered depth against ``mj_ray``. Robot Panda at low resolution to stay cheap;
envs are built once per module (building costs seconds, resets are cheap).
"""
import random
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env, data_equivalence

import fino_sim  # noqa: F401  (registers the ids, selects EGL before MuJoCo loads)
from fino_sim import Episode, FailureSpec, run_episode
from fino_sim.config import CROP_BOX, FAILURE_TYPES, MODES, ROBOTS, TASKS
from fino_sim.policies.base import PHASES
from fino_sim.sensors.camera import ray_zdepth

ENV_IDS = sorted(k for k, spec in gym.registry.items() if spec.namespace == "fino_sim")
TASK_OF = {env_id: task for task, env_id in TASKS.items()}
SIZE = 32
#: Envs under test: Panda, 32x32, camera at 2.5 Hz (a render costs ~35 ms even at 32x32 on
#: 2 CPU cores; every frame is still compared bit for bit), no audio (tests/test_audio.py).
ENV_OPTS = dict(robot="Panda", size=SIZE, fps=2.5, audio=False)
#: Control steps per determinism rollout; None = to the end (labels compared too). Pour is
#: capped: its bead physics costs ~70 ms a step on 2 cores (~400 steps an episode); 60 steps
#: cover the approach and the grasp.
DET_STEPS = {"push": None, "place": None, "pour": 60, "put_in": None, "put_on": None}


@pytest.fixture(scope="module")
def envs():
    """env id -> unwrapped env (ENV_OPTS), built on first use, closed at the end."""
    cache = {}

    def get(env_id):
        if env_id not in cache:
            cache[env_id] = gym.make(env_id, **ENV_OPTS).unwrapped
        return cache[env_id]

    yield get
    for env in cache.values():
        env.close()
        env.close()  # closing twice must be allowed (check_env's close check, done here)


def copy_obs(obs: dict) -> dict:
    return {k: np.array(v, copy=True) for k, v in obs.items()}


def rollout(env, seed: int, failure, n_steps):
    """Reset and step the scripted expert.

    Returns ((reset obs, reset info, randomization), [(obs, reward, terminated, truncated, info)]).
    """
    obs, info = env.reset(seed=seed, options={"failure": failure})
    first = (copy_obs(obs), info, dict(env.randomization))
    steps = []
    while n_steps is None or len(steps) < n_steps:
        obs, reward, term, trunc, info = env.step(env.expert_action())
        steps.append((copy_obs(obs), reward, term, trunc, info))
        if term or trunc:
            break
    return first, steps


def assert_same_obs(a: dict, b: dict, where: str) -> None:
    assert a.keys() == b.keys(), where
    for k in a:
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, f"{where}: {k}"
        assert np.array_equal(a[k], b[k]), f"{where}: observation {k!r} differs"


def test_registered_ids_are_the_five_tasks():
    assert ENV_IDS == sorted(TASKS.values())


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.sim
def test_check_env(envs, env_id):
    env = envs(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # gymnasium's checker reports through warnings
        # Advice only, not the contract: the action is an absolute end-effector pose
        # [x, y, z, rotvec, gripper], and proprio (joint positions) is unbounded.
        for advice in (".*symmetric and normalized space", ".*space (minimum|maximum) value is -?infinity"):
            warnings.filterwarnings("ignore", message=advice, category=UserWarning)
        # The close check would build a default (Baxter, 224) env per id; closing twice is
        # checked on these envs at module teardown instead.
        check_env(env, skip_render_check=True, skip_close_check=True)


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.sim
def test_observation_dtypes_in_space(envs, env_id):
    env = envs(env_id)
    space = env.observation_space
    assert set(space.spaces) >= {"rgb", "depth", "proprio"}
    assert space["rgb"].dtype == np.uint8 and space["rgb"].shape == (SIZE, SIZE, 3)
    assert space["depth"].dtype == np.uint16 and space["depth"].shape == (SIZE, SIZE)
    assert space["proprio"].dtype == np.float32 and len(space["proprio"].shape) == 1
    obs, _ = env.reset(seed=3)
    for _ in range(3):
        obs, *_ = env.step(env.expert_action())
    assert obs["rgb"].dtype == np.uint8 and obs["rgb"].shape == (SIZE, SIZE, 3)
    assert obs["depth"].dtype == np.uint16 and obs["depth"].shape == (SIZE, SIZE)
    assert obs["proprio"].dtype == np.float32
    assert space.contains(obs)
    assert obs["rgb"].std() > 5, "head camera frame is blank"
    assert (obs["depth"] > 0).mean() > 0.5, "most head-camera pixels should have a depth reading"


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.sim
def test_same_seed_same_rollout(envs, env_id):
    env = envs(env_id)
    task = TASK_OF[env_id]
    failure = FailureSpec(next(iter(MODES[task])), 1.0)
    first_a, steps_a = rollout(env, 11, failure, DET_STEPS[task])
    first_b, steps_b = rollout(env, 11, failure, DET_STEPS[task])
    assert_same_obs(first_a[0], first_b[0], "reset")
    assert data_equivalence(first_a[1], first_b[1], exact=True)
    assert data_equivalence(first_a[2], first_b[2], exact=True), "randomization differs"
    assert len(steps_a) == len(steps_b)
    for k, (sa, sb) in enumerate(zip(steps_a, steps_b, strict=True)):
        assert_same_obs(sa[0], sb[0], f"step {k}")
        assert sa[1:4] == sb[1:4], f"step {k}: reward/terminated/truncated differ"
        assert data_equivalence(sa[4], sb[4], exact=True), f"step {k}: info differs:\n{sa[4]}\n{sb[4]}"
    if DET_STEPS[task] is None:
        last = steps_a[-1][4]
        assert steps_a[-1][2] or steps_a[-1][3], "rollout to the end must terminate or truncate"
        for key in ("label", "failure_types", "onset", "near_miss", "invalid"):
            assert key in last, f"final info lacks {key!r}"


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.sim
def test_different_seed_differs(envs, env_id):
    env = envs(env_id)
    obs_a, _ = env.reset(seed=21)
    obs_a, rand_a = copy_obs(obs_a), dict(env.randomization)
    obs_b, _ = env.reset(seed=22)
    assert not data_equivalence(rand_a, env.randomization), "two seeds gave the same randomization"
    assert not np.array_equal(obs_a["rgb"], obs_b["rgb"]), "two seeds gave the same first frame"


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.sim
def test_reset_seed_ignores_global_rngs(envs, env_id):
    env = envs(env_id)
    runs = []
    for global_seed in (1, 987654):
        np.random.seed(global_seed)
        random.seed(global_seed)
        first, steps = rollout(env, 5, None, 10)
        runs.append((first, steps, first[2], env.np_random.bit_generator.state))
        # Disturb the global generators between runs as other code would.
        np.random.random(100)
        random.random()
    (fa, sa, ra, ga), (fb, sb, rb, gb) = runs
    assert_same_obs(fa[0], fb[0], "reset")
    assert data_equivalence(ra, rb, exact=True), "randomization depends on global RNG state"
    for k, (x, y) in enumerate(zip(sa, sb, strict=True)):
        assert_same_obs(x[0], y[0], f"step {k}")
    assert ga == gb


# --- bad input ---------------------------------------------------------------------------------
def test_unknown_task_lists_tasks():
    with pytest.raises(ValueError) as err:
        run_episode("nope", 0)
    assert "nope" in str(err.value)
    for task in TASKS:
        assert task in str(err.value)


def test_unsupported_mode_lists_task_modes():
    with pytest.raises(ValueError) as err:
        run_episode("push", 0, FailureSpec("drop"))
    msg = str(err.value)
    assert "drop" in msg and "push" in msg
    for mode in MODES["push"]:
        assert mode in msg


def test_unknown_robot_lists_robots():
    with pytest.raises(ValueError) as err:
        run_episode("push", 0, robot="UR5")
    assert "UR5" in str(err.value)
    for robot in ROBOTS:
        assert robot in str(err.value)
    with pytest.raises(ValueError, match="Panda"):
        gym.make(TASKS["push"], robot="UR5")


def test_unknown_mode_and_bad_severity():
    with pytest.raises(ValueError) as err:
        FailureSpec("explode")
    for mode in {m for modes in MODES.values() for m in modes}:
        assert mode in str(err.value)
    for sev in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="severity"):
            FailureSpec("drop", sev)


@pytest.mark.sim
def test_reset_rejects_unsupported_mode(envs):
    env = envs(TASKS["push"])
    with pytest.raises(ValueError, match="topple"):
        env.reset(seed=0, options={"failure": FailureSpec("drop")})


# --- Episode --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def push_episode():
    """A rendered push episode at size 32, camera at the default 10 Hz, no injection (injected
    episodes' fields are checked in tests/test_labels.py)."""
    return run_episode("push", 4, None, robot="Panda", size=SIZE, audio=False)


@pytest.mark.sim
def test_episode_fields(push_episode):
    ep = push_episode
    assert isinstance(ep, Episode)
    assert ep.task == "push" and ep.seed == 4
    assert ep.spec is None
    assert not ep.invalid and ep.invalid_reason is None

    t = len(ep.timestamps)
    assert t >= 2
    assert ep.rgb.shape == (t, SIZE, SIZE, 3) and ep.rgb.dtype == np.uint8
    assert ep.depth.shape == (t, SIZE, SIZE) and ep.depth.dtype == np.uint16
    ts = np.asarray(ep.timestamps)
    assert ts.shape == (t,) and np.issubdtype(ts.dtype, np.floating)
    assert ts[0] == 0.0 and np.all(np.diff(ts) > 0) and ts[-1] <= ep.duration
    # 10 Hz camera: frame spacing 0.1 s (to a control step, 0.05 s)
    assert np.all(np.abs(np.diff(ts) - 0.1) <= 0.05 + 1e-9)

    s = len(ep.actions)
    assert ep.actions.shape == (s, 7) and ep.actions.dtype == np.float32
    assert ep.proprio.ndim == 2 and ep.proprio.shape[0] == s and ep.proprio.dtype == np.float32
    assert len(ep.step_times) == s and np.all(np.diff(ep.step_times) > 0)
    assert ep.duration == pytest.approx(ep.step_times[-1])

    assert tuple(ep.phases) == PHASES
    prev_end = 0.0
    for name in PHASES:
        start, end = ep.phases[name]
        assert prev_end <= start < end, f"phase {name}: {ep.phases}"
        prev_end = end
    assert ep.phases["approach"][0] == 0.0
    assert ep.phases["retreat"][1] == pytest.approx(ep.duration)

    assert isinstance(ep.events, list)
    assert ep.label in (0, 1)
    assert isinstance(ep.failure_types, list) and set(ep.failure_types) <= set(FAILURE_TYPES)
    assert (ep.onset is None) == (ep.label == 0)
    assert bool(ep.failure_types) == (ep.label == 1)
    if ep.onset is not None:
        assert 0.0 <= ep.onset <= ep.duration
    assert isinstance(ep.near_miss, bool) and isinstance(ep.invalid, bool)
    assert ep.near_miss is False
    assert isinstance(ep.config, dict)
    assert ep.config["robot"] == "Panda" and ep.config["size"] == SIZE
    assert ep.injection is None


# --- depth vs mj_ray (acceptance 5) ------------------------------------------------------------------
@pytest.mark.parametrize("size", [224, 640])
@pytest.mark.sim
def test_depth_matches_mj_ray(size):
    env = gym.make(TASKS["put_on"], robot="Panda", size=size, depth_noise=False).unwrapped
    try:
        obs, _ = env.reset(seed=2)
        depth = obs["depth"]
        h, w = depth.shape
        assert (h, w) == ((480, 640) if size == 640 else (224, 224))
        rng = np.random.default_rng(0)
        pixels = np.stack([rng.integers(0, h, 40), rng.integers(0, w, 40)], axis=1)
        # plus 10 on the nearest surfaces (objects, the arm), not just the table
        near = np.argsort(np.where(depth > 0, depth, np.iinfo(np.uint16).max), axis=None)[: h * w // 20]
        pick = rng.choice(near, 10, replace=False)
        pixels = np.concatenate([pixels, np.stack(np.unravel_index(pick, depth.shape), axis=1)])
        m, d = env.scene.sim.model._model, env.scene.sim.data._data
        crop = None if size == 640 else CROP_BOX
        assert env._camera.camera == "head" and env._camera.crop == crop
        ray_mm = ray_zdepth(m, d, "head", pixels, h, w, crop=crop)
        rendered = depth[pixels[:, 0], pixels[:, 1]].astype(float)
        valid = (rendered > 0) & np.isfinite(ray_mm)
        assert valid.sum() >= 40, f"only {valid.sum()} of {len(pixels)} sample pixels valid in both"
        err = np.abs(rendered[valid] - ray_mm[valid])
        assert err.mean() < 5.0, f"mean |depth - mj_ray| = {err.mean():.2f} mm (max {err.max():.1f})"
    finally:
        env.close()
