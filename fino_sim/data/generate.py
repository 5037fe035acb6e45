"""``fino-sim generate``: plan, simulate and write a dataset; resumable and safe against ``kill -9``.

Every episode is fully determined by (config, task, index): its seed and its injected failure
come from ``numpy.random.SeedSequence([seed, task_index, index])`` (:func:`plan_episode`), its
bag number from the plan (primary episodes are bags 1..n in index order; with ``twins`` each
injected episode's clean twin gets bag n+1, n+2, ... in index order). Workers simulate and write
into the staging area; the main process alone commits (moves into place) and rewrites the
indexes, so a run killed at any moment and re-run ends with the same files as an
uninterrupted run.

Memory: a worker keeps one built env (:data:`ENVS_PER_WORKER`; a Baxter env with its camera holds
~300 MB: five of them took a worker to 2.2 GB) and the jobs run in blocks of
:data:`BLOCK_PER_WORKER` episodes per worker of one task, tasks in turn, so that a worker rebuilds an
env about once per block. The main process keeps of each episode only what the indexes need (its
meta record without the audio events, which run to ~0.5 MB of JSON for a pour).
"""
from __future__ import annotations

import datetime as _dt
import functools
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, Optional, Sequence, Union

import numpy as np

from ..config import DEFAULT_ROBOT, MODES, ROBOTS, TASKS, SensorConfig, check_choice, check_mode, check_task
from ..failures import FailureSpec
from ..jobs import Backend, LocalBackend, default_workers, progress_bar
from . import layout, writer

LOCK_FILE = ".generate.lock"
#: Fields of GenerateConfig that change what is written; a resume must match them exactly.
CONTENT_FIELDS = ("tasks", "n", "failure_rate", "modes", "severity", "seed", "robot", "size", "fps", "arm_camera",
                  "twins", "domain")
_TASK_INDEX = {t: i for i, t in enumerate(TASKS)}
#: Built envs a worker keeps (the least recently used is dropped when it builds another).
ENVS_PER_WORKER = 1
#: Consecutive episodes of one task per worker before the next task's turn: an env build (3-10 s) then
#: costs a worker ~2-5 % of its block of episodes (15-40 s each).
BLOCK_PER_WORKER = 10


def _split(value) -> list[str]:
    if isinstance(value, str):
        return [v.strip() for v in value.split(",") if v.strip()]
    return [str(v).strip() for v in value]


def parse_severity(value) -> tuple[float, float]:
    """``"lo:hi"`` (or one number, or a pair) -> (lo, hi) with 0 <= lo <= hi <= 1."""
    try:
        if isinstance(value, str):
            parts = value.split(":")
            if len(parts) not in (1, 2):
                raise ValueError
            lo, hi = float(parts[0]), float(parts[-1])
        elif isinstance(value, (int, float)):
            lo = hi = float(value)
        else:
            lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"severity must be 'lo:hi' with 0 <= lo <= hi <= 1 (e.g. '0.3:1.0'), got {value!r}") from None
    if not (0.0 <= lo <= hi <= 1.0):
        raise ValueError(f"severity range must satisfy 0 <= lo <= hi <= 1, got {value!r}")
    return lo, hi


@dataclass
class GenerateConfig:
    """Options of ``fino-sim generate`` (see the README). ``n`` counts planned episodes per task; twins come on top."""

    tasks: Union[str, Sequence[str]] = "all"
    n: int = 10
    out: str = "data/sim"
    failure_rate: float = 0.6
    modes: Optional[Union[str, Sequence[str]]] = None     # None / "all": every mode each task supports
    severity: Union[str, Sequence[float]] = "0.3:1.0"
    seed: int = 0
    workers: Optional[int] = None                         # None: os.cpu_count()
    robot: str = DEFAULT_ROBOT
    size: int = 224
    fps: float = 10.0
    arm_camera: bool = False
    twins: bool = False
    max_retries: int = 10                                  # invalid episodes retried with derived seeds
    #: what the episodes are drawn from: a preset name, a .toml/.json file, a Domain or its fields (dict);
    #: resolved here to its fields (what dataset.json records); None: the ``failure`` preset
    domain: Any = None
    #: a folder of WAV files mixed in as acoustic background (sets the domain's ``background_dir``)
    audio_background: Optional[str] = None

    def __post_init__(self):
        self.tasks = self._parse_tasks(self.tasks)
        if isinstance(self.n, bool) or not isinstance(self.n, (int, np.integer)) or self.n < 1:
            raise ValueError(f"n (episodes per task) must be a positive integer, got {self.n!r}")
        self.n = int(self.n)
        rate = float(self.failure_rate)
        if not (0.0 <= rate <= 1.0):
            raise ValueError(f"failure_rate must be in [0, 1], got {self.failure_rate!r}")
        self.failure_rate = rate
        self.severity = list(parse_severity(self.severity))
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        self.seed = int(self.seed)
        self.workers = default_workers() if self.workers is None else int(self.workers)
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers!r}")
        check_choice("robot", self.robot, ROBOTS)
        sensors = SensorConfig(size=self.size, fps=self.fps, arm_camera=self.arm_camera)
        self.size, self.fps = int(sensors.size), float(sensors.fps)
        self.arm_camera, self.twins = bool(self.arm_camera), bool(self.twins)
        if int(self.max_retries) < 0:
            raise ValueError(f"max_retries must be >= 0, got {self.max_retries!r}")
        self.max_retries = int(self.max_retries)
        self.modes = self._parse_modes(self.modes)
        self.out = str(self.out)
        from ..domains import load_domain

        domain = load_domain(self.domain)
        if self.audio_background is not None:
            domain = domain.replace(source="--audio-background", background_dir=str(self.audio_background))
            self.audio_background = domain.background_dir
        self.domain = domain.to_dict()

    @staticmethod
    def _parse_tasks(value) -> list[str]:
        names = _split(value)
        if names == ["all"]:
            return list(TASKS)
        if not names:
            raise ValueError(f"tasks must name at least one task or 'all'; valid tasks: {', '.join(TASKS)}")
        for t in names:
            check_task(t)
        return [t for t in TASKS if t in names]   # canonical order: "pour,push" == "push,pour"

    def _parse_modes(self, value) -> Optional[list[str]]:
        if value is None or _split(value) in ([], ["all"]):
            return None
        modes = list(dict.fromkeys(_split(value)))
        if len(self.tasks) == 1:
            for m in modes:
                check_mode(self.tasks[0], m)
            return modes
        valid = sorted({m for t in self.tasks for m in MODES[t]})
        for m in modes:
            if m not in valid:
                raise ValueError(f"failure mode {m!r} is supported by none of the tasks {', '.join(self.tasks)}; "
                                 f"valid modes: {', '.join(valid)}")
        for t in self.tasks:
            if not any(m in MODES[t] for m in modes):
                raise ValueError(f"none of the modes {', '.join(modes)} applies to task {t!r}; "
                                 f"valid modes for {t}: {', '.join(MODES[t])}")
        return modes

    def task_modes(self, task: str) -> list[str]:
        """The modes injected into ``task``: the requested ones it supports (all of its modes by default)."""
        return list(MODES[task]) if self.modes is None else [m for m in self.modes if m in MODES[task]]

    def to_dict(self) -> dict:
        """What dataset.json records: every field except ``out`` (where it lives) and ``workers`` (per run)."""
        return {k: v for k, v in asdict(self).items() if k not in ("out", "workers")}

    def content_dict(self) -> dict:
        d = asdict(self)
        return {k: d[k] for k in CONTENT_FIELDS}


# ----------------------------------------------------------------------------- plan
def _seed_sequence(config: GenerateConfig, task: str, index: int, attempt: int = 0) -> np.random.SeedSequence:
    key = [config.seed, _TASK_INDEX[task], index] + ([attempt] if attempt else [])
    return np.random.SeedSequence(key)


def episode_seed(config: GenerateConfig, task: str, index: int, attempt: int = 0) -> int:
    """The simulator seed of episode ``index`` of ``task``; ``attempt`` > 0 derives the retry seeds."""
    return int(_seed_sequence(config, task, index, attempt).generate_state(1)[0])


def _draw_failure(config: GenerateConfig, task: str, index: int) -> Optional[FailureSpec]:
    rng = np.random.default_rng(_seed_sequence(config, task, index).spawn(1)[0])
    inject, pick, severity = rng.random(), rng.random(), rng.uniform(*config.severity)
    modes = config.task_modes(task)
    if inject >= config.failure_rate or not modes:
        return None
    return FailureSpec(modes[min(int(pick * len(modes)), len(modes) - 1)], round(float(severity), 4))


def plan_task(config: GenerateConfig, task: str) -> list[dict]:
    """The plan of every episode of ``task``: index, bag, seed, failure, twin_bag (None without twins)."""
    check_task(task)
    plans, next_twin = [], config.n + 1
    for index in range(config.n):
        failure = _draw_failure(config, task, index)
        twin_bag = None
        if config.twins and failure is not None:
            twin_bag, next_twin = next_twin, next_twin + 1
        plans.append({"task": task, "index": index, "bag": index + 1, "seed": episode_seed(config, task, index),
                      "failure": failure, "twin_bag": twin_bag})
    return plans


def plan_episode(config: GenerateConfig, task: str, index: int) -> dict:
    """The plan of one episode (``seed``, ``failure``, ``bag``, ``twin_bag``): enough to regenerate it alone."""
    if not (0 <= int(index) < config.n):
        raise ValueError(f"episode index must be in [0, {config.n}) for n={config.n}, got {index!r}")
    return plan_task(config, task)[int(index)]


# ----------------------------------------------------------------------------- one job (runs in a worker)
def _default_episode_fn():
    from ..rollout import run_episode
    return run_episode


def run_job(job: dict, root: str, episode_fn: Optional[Callable], episode_kwargs: dict, max_retries: int) -> list[dict]:
    """Simulate one planned episode (and its twin), retrying invalid ones, and stage the bags in ``job['stage']``.

    Retry ``k`` uses seed ``episode_seed(..., attempt=k)`` for both the episode and its twin, so
    the pair always shares its seed. Returns the staged meta records as the indexes need them
    (:func:`~fino_sim.data.writer.index_view`: without the audio events, which stay in the meta file).
    With the default ``episode_fn`` the process keeps at most :data:`ENVS_PER_WORKER` envs.
    """
    from .. import rollout

    if episode_fn is not None:
        staged = _stage_job(job, root, episode_fn, episode_kwargs, max_retries)
    else:
        with rollout.env_cache_limit(ENVS_PER_WORKER):
            staged = _stage_job(job, root, _default_episode_fn(), episode_kwargs, max_retries)
        rollout.release_memory(collect=False)   # the episode's frames (freed by now) leave the process too
    return [writer.index_view(meta) for meta in staged]


def _stage_job(job: dict, root: str, fn: Callable, episode_kwargs: dict, max_retries: int) -> list[dict]:
    task, failure, twin_bag = job["task"], FailureSpec.from_dict(job["failure"]), job["twin_bag"]
    invalid = []
    for attempt in range(max_retries + 1):
        seed = job["seed"] if attempt == 0 else job["retry_seeds"][attempt - 1]
        episode = fn(task, seed, failure=failure, **episode_kwargs)
        twin = None
        if not episode.invalid and twin_bag is not None:
            twin = fn(task, seed, failure=None, **episode_kwargs)
        bad = episode if episode.invalid else twin if twin is not None and twin.invalid else None
        if bad is None:
            break
        invalid.append({"seed": int(seed), "reason": bad.invalid_reason, "twin": bad is twin})
    else:
        raise RuntimeError(f"{task} episode {job['index']} (bag {job['bag']}) was invalid {max_retries + 1} times "
                           f"in a row: {invalid}")
    for ep in (episode, twin):
        if ep is not None and ep.task != task:
            raise ValueError(f"episode_fn returned an episode of task {ep.task!r} for task {task!r}")
    extra = {"index": job["index"], "plan_seed": job["seed"], "attempts": attempt + 1, "invalid_attempts": invalid}
    staged = []
    if job["bag"] in job["stage"]:
        staged.append(writer.stage_episode(root, episode, job["bag"], twin_of=twin_bag, extra=extra))
    if twin is not None and twin_bag in job["stage"]:
        staged.append(writer.stage_episode(root, twin, twin_bag, twin_of=job["bag"], extra=extra))
    return staged


# ----------------------------------------------------------------------------- generate
def _lock(root: Path):
    import fcntl

    f = open(root / LOCK_FILE, "w")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.close()
        raise RuntimeError(f"another fino-sim generate is writing {root} (lock {root / LOCK_FILE} is held)") from None
    return f


def _check_existing(root: Path, config: GenerateConfig) -> dict:
    """Refuse to resume into a dataset made with a different content config; return its dataset.json (or {}).

    A dataset.json written before domains existed has no ``domain``: it was made with the ``failure`` preset."""
    info = writer.read_dataset_info(root)
    if info is None:
        if (root / layout.RGB_DIR).exists() or (root / layout.META_DIR).exists():
            raise ValueError(f"{root} holds a dataset without {layout.DATASET_FILE}; refusing to write into it "
                             "(it may be real data): choose an empty --out folder")
        return {}
    if info.get("schema_version") != layout.SCHEMA_VERSION:
        raise ValueError(f"{root / layout.DATASET_FILE}: schema version {info.get('schema_version')!r}, "
                         f"this generator writes {layout.SCHEMA_VERSION}")
    old = dict(info.get("config") or {})
    if "domain" not in old:
        from ..domains import FAILURE

        old["domain"] = FAILURE.to_dict()
    new = config.content_dict()
    diff = [f"{k} (existing {old.get(k)!r}, requested {new[k]!r})" for k in CONTENT_FIELDS
            if old.get(k) != new[k] and k != "domain"]
    if old["domain"] != new["domain"]:
        fields_differ = sorted(k for k in set(old["domain"]) | set(new["domain"])
                               if old["domain"].get(k) != new["domain"].get(k))
        diff.append(f"domain (existing {old['domain'].get('name')!r}, requested {new['domain'].get('name')!r}; "
                    f"fields {', '.join(fields_differ)})")
    if diff:
        raise ValueError(f"{root} was generated with a different config, so resuming would mix datasets; "
                         f"fields that differ: {'; '.join(diff)}. Re-run with the original options "
                         "or choose another --out.")
    return info


def _check_metas(metas: dict, plans: dict) -> None:
    for (task, bag), meta in metas.items():
        plan = plans.get((task, bag))
        path = layout.meta_path("<out>", task, bag)
        if plan is None:
            raise ValueError(f"{path}: bag {bag} is not in the plan of this config")
        extra = meta.get("extra") or {}
        spec = None if plan["failure"] is None or plan["role"] == "clean" else plan["failure"].to_dict()
        if extra.get("plan_seed") != plan["seed"] or meta.get("spec") != spec:
            raise ValueError(f"{path}: was made from seed {extra.get('plan_seed')} spec {meta.get('spec')}, "
                             f"the plan says seed {plan['seed']} spec {spec}; delete it to regenerate")


def _jobs(config: GenerateConfig, metas: dict) -> tuple[list[dict], dict]:
    """Jobs for every plan with a missing bag, and {(task, bag): plan-with-role}.

    The jobs come in blocks of ``BLOCK_PER_WORKER * workers`` consecutive indices of one task, the
    tasks in turn (one block of each, then the next block of each), so that a worker holding one env
    rebuilds it about once per block, and a stopped run has covered every task to within a block.
    """
    per_task = {t: plan_task(config, t) for t in config.tasks}
    bags, jobs = {}, []
    for t, plans in per_task.items():
        for p in plans:
            bags[(t, p["bag"])] = {**p, "role": "injected" if p["failure"] else "plain"}
            if p["twin_bag"] is not None:
                bags[(t, p["twin_bag"])] = {**p, "role": "clean"}
    block = BLOCK_PER_WORKER * max(config.workers, 1)
    order = [(t, i) for start in range(0, config.n, block) for t in config.tasks
             for i in range(start, min(start + block, config.n))]
    for t, index in order:
        p = per_task[t][index]
        stage = [b for b in (p["bag"], p["twin_bag"]) if b is not None and (t, b) not in metas]
        if stage:
            retry = [episode_seed(config, t, index, k) for k in range(1, config.max_retries + 1)]
            jobs.append({**p, "failure": None if p["failure"] is None else p["failure"].to_dict(),
                         "stage": stage, "retry_seeds": retry})
    return jobs, bags


def _disk_bytes(root: Path) -> int:
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file())


def generate(config: GenerateConfig, episode_fn: Optional[Callable] = None, progress: bool = True,
             backend: Optional[Backend] = None) -> dict:
    """Generate (or resume) the dataset ``config`` describes; return a summary dict (see :func:`summary_line`).

    ``episode_fn(task, seed, failure=..., robot=, size=, fps=, render=True, arm_camera=)`` makes
    one Episode; the default is :func:`fino_sim.run_episode`. With ``workers > 1`` it must be
    importable by name (it is sent to 'spawn' worker processes). ``backend``: where the episodes run
    (a :class:`fino_sim.jobs.Backend`; default ``LocalBackend(config.workers)``).
    """
    t0 = time.perf_counter()
    root = Path(config.out)
    root.mkdir(parents=True, exist_ok=True)
    lock = _lock(root)
    try:
        return _generate_locked(config, root, episode_fn, progress, t0,
                                LocalBackend(config.workers) if backend is None else backend)
    finally:
        lock.close()


def _generate_locked(config, root, episode_fn, progress, t0, backend: Backend) -> dict:
    info = _check_existing(root, config)
    writer.clear_staging(root)
    metas = {k: writer.index_view(m) for k, m in writer.load_metas(root, config.tasks).items()}
    jobs, bags = _jobs(config, metas)
    _check_metas(metas, bags)
    writer.remove_partial(root, config.tasks)
    run = {"started": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"), "workers": config.workers,
           "generated": 0, "retries": 0, "wall_s": 0.0, "finished": False}
    runs = list(info.get("runs", [])) + [run]
    header = {"config": config.to_dict(), "planned": {t: sum(1 for k in bags if k[0] == t) for t in config.tasks},
              "complete": False, "runs": runs}
    kept = len(metas)

    def flush(final=False, changed=None):
        run["wall_s"] = round(time.perf_counter() - t0, 3)
        run["finished"] = final
        header["complete"] = len(metas) == len(bags)
        writer.write_indexes(root, metas, header, config.tasks, changed=changed)

    flush()
    bar = progress_bar("generate", len(bags), len(metas), progress)

    def on_result(staged: list[dict]) -> None:
        for meta in staged:
            writer.commit_staged(root, meta["task"], meta["bag"])
            metas[(meta["task"], meta["bag"])] = meta
            run["generated"] += 1
            if not writer.is_clean_twin(meta):   # a pair's retries count once
                run["retries"] += int(meta["extra"]["attempts"]) - 1
            flush(changed=(meta["task"],))
            bar.update(1)
        _postfix(bar, metas, run)

    kwargs = {"robot": config.robot, "size": config.size, "fps": config.fps, "render": True,
              "arm_camera": config.arm_camera}
    from ..domains import FAILURE, Domain

    domain = Domain.from_dict(config.domain, source=f"{root / layout.DATASET_FILE} domain")
    if domain != FAILURE:     # the default episode_fn's default; a custom episode_fn sees no new option
        kwargs["domain"] = domain
    job_fn = functools.partial(run_job, root=str(root), episode_fn=episode_fn, episode_kwargs=kwargs,
                               max_retries=config.max_retries)
    try:
        backend.run(jobs, job_fn, lambda i, staged: on_result(staged))   # committed here, as each job finishes
    finally:
        bar.close()
    flush(final=True)
    writer.clear_staging(root)
    return _summary(root, config, metas, bags, run, kept, time.perf_counter() - t0)


def _postfix(bar, metas: dict, run: dict) -> None:
    labels = [m["label"] for m in metas.values()]
    bar.set_postfix({"success": labels.count(0), "failure": labels.count(1), "retries": run["retries"]}, refresh=False)


def _summary(root, config, metas, bags, run, kept, wall) -> dict:
    labels = [m["label"] for m in metas.values()]
    disk = _disk_bytes(root)
    return {
        "out": str(root), "planned": len(bags), "complete": len(metas), "generated": run["generated"], "kept": kept,
        "retries": run["retries"], "success": labels.count(0), "failure": labels.count(1),
        "near_miss": sum(bool(m["near_miss"]) for m in metas.values()),
        "per_task": writer.counts(metas.values(), config.tasks), "wall_s": round(wall, 3),
        "episodes_per_min": round(60.0 * run["generated"] / wall, 2) if wall > 0 else math.nan,
        "disk_bytes": disk, "bytes_per_episode": disk // max(len(metas), 1), "workers": config.workers,
        "reference_crop": writer.reference_crop(config.size),
    }


def summary_line(summary: dict) -> str:
    """One line for the CLI: what was made, how fast, and where it is.

    Frames that the original FINO-Net code's fixed 640x480 crop does not fit (any ``--size`` but 640) get a
    warning in the line: that code would read them without an error and train on black padding.
    """
    mb = summary["bytes_per_episode"] / 1e6
    crop = summary.get("reference_crop") or {"applies": True}
    width, height = crop.get("frame", (0, 0))
    warning = ("" if crop["applies"]
               else f"; warning: {width}x{height} frames, the original FINO-Net code needs --size 640")
    return (f"{summary['complete']}/{summary['planned']} episodes complete ({summary['generated']} new, "
            f"{summary['kept']} kept, {summary['retries']} invalid retried): {summary['success']} success / "
            f"{summary['failure']} failure, {summary['near_miss']} near misses; {summary['wall_s']:.1f} s "
            f"({summary['episodes_per_min']:.1f} ep/min), {mb:.2f} MB/episode{warning} -> {summary['out']}")
