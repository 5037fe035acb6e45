"""run_episode: the one place where a task env, its scripted expert, an injection and a seed meet."""
from __future__ import annotations

import contextlib
import gc
import sys
from collections import OrderedDict
from typing import Iterator, Optional

from .config import ROBOTS, TASKS, check_choice, check_mode, check_task
from .episode import Episode
from .failures import FailureSpec

#: Built envs by (task, options), least recently used first.
_ENV_CACHE: "OrderedDict[tuple, object]" = OrderedDict()
#: The most envs ``make_env`` keeps (None: no limit); see :func:`env_cache_limit`.
_CACHE_LIMIT: list[Optional[int]] = [None]
_OPTIONS = ("robot", "size", "fps", "render", "depth_noise", "arm_camera", "audio", "mesh_fraction", "domain")


def make_env(task: str, **options):
    """A task env, built once per process and option set (building costs seconds; resets are cheap).

    Every env built stays cached (a Baxter env with its camera holds ~150-300 MB) unless a limit is
    set with :func:`env_cache_limit`: then the least recently used envs of the same options beyond it
    are dropped.
    """
    check_task(task)
    unknown = set(options) - set(_OPTIONS)
    if unknown:
        raise ValueError(f"unknown option(s) {sorted(unknown)}; valid options: {', '.join(_OPTIONS)}")
    if "robot" in options:
        check_choice("robot", options["robot"], ROBOTS)
    if "domain" in options:
        # resolved first, so that a preset's name, its file and its Domain share one env; the default
        # (failure) is the env built without the option
        from .domains import FAILURE, load_domain

        options = dict(options, domain=load_domain(options["domain"]))
        if options["domain"] == FAILURE:
            del options["domain"]
    opts = tuple(sorted(options.items()))
    key = (task, opts)
    env = _ENV_CACHE.get(key)
    if env is None:
        import gymnasium as gym

        limit = _CACHE_LIMIT[0]
        if limit is not None:
            _shrink_cache(limit - 1, opts)   # before building: the memory the dropped envs free is reused
        env = gym.make(TASKS[task], disable_env_checker=True, **options).unwrapped
        _ENV_CACHE[key] = env
        release_memory()               # building leaves ~300 MB of freed compiler/XML buffers on the heap
    else:
        _ENV_CACHE.move_to_end(key)
    return env


@contextlib.contextmanager
def env_cache_limit(n: int) -> Iterator[None]:
    """Inside the block ``make_env`` keeps at most ``n`` envs (>= 1) per option set: building another one
    drops the least recently used env of the same options (robot, size, ...; envs of other options stay).

    A dropped env is not closed (a caller may still hold it): it is freed, GL contexts included, once
    nothing refers to it. On exit the previous limit is back and the cache keeps what it holds.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"env cache limit must be an integer >= 1, got {n!r}")
    previous = _CACHE_LIMIT[0]
    _CACHE_LIMIT[0] = n
    try:
        yield
    finally:
        _CACHE_LIMIT[0] = previous


def _shrink_cache(n: int, opts: tuple) -> None:
    """Drop the least recently used envs with options ``opts`` until at most ``n`` of them are left."""
    same = [k for k in _ENV_CACHE if k[1] == opts]
    if len(same) <= n:
        return
    for k in same[:len(same) - n]:
        del _ENV_CACHE[k]
    release_memory()


#: (module, global) where a library keeps an exception with its traceback for good. PyOpenGL keeps the
#: ImportError of its optional accelerator: the traceback holds every frame that was running when OpenGL was
#: first imported (MuJoCo imports it while the first env is built), and with them, once they return, their
#: last locals: ``gym.make``'s env, ``run_episode``'s env, a generate job's first episode.
_KEPT_TRACEBACKS = (("OpenGL._dispatch", "_IMPORT_ERROR"),)


def release_memory(collect: bool = True) -> None:
    """Free what the process no longer uses: kept tracebacks cut, garbage cycles collected (robosuite envs
    are full of them; ``collect=False`` skips this full collection, 0.2-0.6 s with an env built), free heap
    pages handed back to the OS.

    glibc keeps freed small blocks in the process, so a freed env or episode would otherwise still count in
    its resident memory; ``malloc_trim`` returns them (a no-op elsewhere).
    """
    for module, name in _KEPT_TRACEBACKS:
        error = getattr(sys.modules.get(module), name, None)
        if isinstance(error, BaseException):
            error.__traceback__ = None
    if collect:
        gc.collect()
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):   # pragma: no cover - not glibc
        pass


def run_episode(task: str, seed: int, failure: FailureSpec | None = None, **options) -> Episode:
    """Run the task's scripted expert once and return the labelled :class:`Episode`.

    ``failure`` is a :class:`FailureSpec` or None; options: ``robot`` ("Baxter" | "Panda"),
    ``size`` (224 = FAILURE crop, 640 = full 640x480 frame, or a small size for tests), ``fps``,
    ``render`` (False = physics only), ``depth_noise``, ``arm_camera``, ``audio``, ``mesh_fraction``
    (share of faces kept by the visual meshes when rendering; 1.0 = full meshes), ``domain`` (what the
    episode's randomized quantities are drawn from: a preset name, a .toml/.json file or a
    :class:`fino_sim.domains.Domain`; default ``"failure"``, see ``docs/domains.md``).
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
                "domain": env.domain.name,
                "goal": info.get("goal", {}), "stages": [list(s) for s in rec.stages]},
        injection=None if env.injection is None else dict(env.injection),
        randomization=env.randomization, duration=env.time, robot_contacts=env.robot_contact_entries(),
    )
