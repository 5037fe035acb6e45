"""run_episode: the one place where a task env, its scripted expert, an injection and a seed meet."""
from __future__ import annotations

from .config import ROBOTS, TASKS, check_choice, check_mode, check_task
from .episode import Episode
from .failures import FailureSpec

_ENV_CACHE: dict[tuple, object] = {}
_OPTIONS = ("robot", "size", "fps", "render", "depth_noise", "arm_camera", "audio", "mesh_fraction")


def make_env(task: str, **options):
    """A task env, built once per process and option set (building costs seconds; resets are cheap)."""
    check_task(task)
    unknown = set(options) - set(_OPTIONS)
    if unknown:
        raise ValueError(f"unknown option(s) {sorted(unknown)}; valid options: {', '.join(_OPTIONS)}")
    if "robot" in options:
        check_choice("robot", options["robot"], ROBOTS)
    key = (task, tuple(sorted(options.items())))
    env = _ENV_CACHE.get(key)
    if env is None:
        import gymnasium as gym

        env = gym.make(TASKS[task], disable_env_checker=True, **options).unwrapped
        _ENV_CACHE[key] = env
    return env


def run_episode(task: str, seed: int, failure: FailureSpec | None = None, **options) -> Episode:
    """Run the task's scripted expert once and return the labelled :class:`Episode`.

    ``failure`` is a :class:`FailureSpec` or None; options: ``robot`` ("Baxter" | "Panda"),
    ``size`` (224 = FAILURE crop, 640 = full 640x480 frame, or a small size for tests), ``fps``,
    ``render`` (False = physics only), ``depth_noise``, ``arm_camera``, ``audio``, ``mesh_fraction``
    (share of faces kept by the visual meshes when rendering; 1.0 = full meshes).
    """
    check_task(task)
    if failure is not None:
        if not isinstance(failure, FailureSpec):
            raise ValueError(f"failure must be a fino_sim.FailureSpec or None, got {type(failure).__name__}")
        check_mode(task, failure.mode)
    env = make_env(task, **options)
    env.reset(seed=int(seed), options={"failure": failure})
    info = {}
    while True:
        _, _, terminated, truncated, info = env.step(env.expert_action())
        if terminated or truncated:
            break
    return episode_from_env(env, task, seed, failure, info)


def episode_from_env(env, task, seed, failure, info) -> Episode:
    """The :class:`Episode` an env's recorder holds after its episode ended with ``info``."""
    rec = env.recorder
    return Episode(
        task=task, seed=int(seed), spec=failure, **rec.arrays(),
        phases=rec.phases(env.time), events=info.get("failure_events", []),
        label=info.get("label"), failure_types=info.get("failure_types", []), onset=info.get("onset"),
        near_miss=bool(info.get("near_miss", False)), invalid=bool(info.get("invalid", False)),
        invalid_reason=info.get("invalid_reason"),
        config={"task": task, "robot": env.robot, "size": env.sensors.size, "fps": env.sensors.fps,
                "render": env.sensors.render, "depth_noise": env.sensors.depth_noise,
                "mesh_fraction": env.sensors.mesh_fraction,
                "arm_camera": env.sensors.arm_camera, "audio": env.use_audio, "control_freq": int(round(1 / env.dt)),
                "goal": info.get("goal", {}), "stages": [list(s) for s in rec.stages]},
        injection=None if env.injection is None else dict(env.injection),
        randomization=env.randomization, duration=env.time,
    )
