"""What keeps a generate or validate worker's memory bounded: the env cache limit, release_memory, the index
view of a meta record, and the job orders (one task at a time, in blocks) that let a worker hold one env.

Everything here but one test runs without MuJoCo: make_env's cache is exercised with a stand-in for
``gym.make``, and the planners are pure functions of their arguments.
"""
from __future__ import annotations

import gc
import itertools
import sys
import types
import weakref
from collections import OrderedDict

import numpy as np
import pytest
from fake_producer import fake_episode

from fino_sim import rollout
from fino_sim import validate as v
from fino_sim.config import MODES, TASKS
from fino_sim.data import layout, writer
from fino_sim.data.generate import BLOCK_PER_WORKER, GenerateConfig, _jobs, episode_seed, plan_task
from fino_sim.failures import FailureSpec


# ----------------------------------------------------------------------------- env_cache_limit
class _FakeEnv:
    """What make_env needs of gym.make's result: ``.unwrapped``; counts closes (a dropped env is not closed)."""

    def __init__(self, task_id: str, options: dict):
        self.task_id, self.options, self.closed = task_id, options, 0
        self.unwrapped = self

    def close(self):
        self.closed += 1


@pytest.fixture
def fake_builds(monkeypatch):
    """An empty env cache (the session's real one is left alone) and a gym.make that records its builds."""
    import gymnasium

    built: list[_FakeEnv] = []

    def make(task_id, disable_env_checker=True, **options):
        built.append(_FakeEnv(task_id, options))
        return built[-1]

    monkeypatch.setattr(rollout, "_ENV_CACHE", OrderedDict())
    monkeypatch.setattr(gymnasium, "make", make)
    return built


def _cached(robot="Panda") -> list[str]:
    """Tasks of the cached envs with ``robot``, least recently used first."""
    return [task for task, opts in rollout._ENV_CACHE if dict(opts)["robot"] == robot]


def test_env_cache_limit_drops_the_least_recently_used_env_of_the_same_options(fake_builds):
    panda = {"robot": "Panda", "render": False, "audio": False}
    baxter = {**panda, "robot": "Baxter"}
    with rollout.env_cache_limit(2):
        push = rollout.make_env("push", **panda)
        rollout.make_env("place", **panda)
        rollout.make_env("push", **baxter)               # other options: counts against its own limit
        assert rollout.make_env("push", **panda) is push   # a hit: push is now the most recently used
        assert len(fake_builds) == 3
        rollout.make_env("pour", **panda)                 # a third Panda env: place (least recent) goes
        assert _cached("Panda") == ["push", "pour"] and _cached("Baxter") == ["push"]
        rollout.make_env("place", **panda)                # built again: push goes
        assert _cached("Panda") == ["pour", "place"] and _cached("Baxter") == ["push"]
        assert len(fake_builds) == 5
    assert all(env.closed == 0 for env in fake_builds)    # dropped, not closed: a caller may still hold one
    assert rollout._CACHE_LIMIT[0] is None                # the previous limit (none) is back
    rollout.make_env("put_in", **panda)
    assert _cached("Panda") == ["pour", "place", "put_in"]   # without a limit nothing is dropped


def test_env_cache_limits_nest_and_a_limit_of_one_keeps_one_env(fake_builds):
    with rollout.env_cache_limit(3):
        with rollout.env_cache_limit(1):
            for task in ("push", "place", "pour"):
                rollout.make_env(task, robot="Panda")
                assert _cached() == [task]
        assert rollout._CACHE_LIMIT[0] == 3
    assert rollout._CACHE_LIMIT[0] is None


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "1", None])
def test_env_cache_limit_rejects_a_bad_limit(bad):
    with pytest.raises(ValueError, match=r"env cache limit must be an integer >= 1, got"):
        with rollout.env_cache_limit(bad):
            pass


@pytest.mark.sim
def test_a_real_env_dropped_by_the_limit_is_freed(monkeypatch):
    """Two Panda physics-only envs (a few seconds): once dropped and memory released, nothing holds the first."""
    monkeypatch.setattr(rollout, "_ENV_CACHE", OrderedDict())
    options = {"robot": "Panda", "render": False, "audio": False}
    with rollout.env_cache_limit(1):
        first = weakref.ref(rollout.make_env("push", **options))
        rollout.make_env("place", **options)
    rollout.release_memory()
    assert first() is None, "the dropped push env is still referenced"
    assert _cached() == ["place"]


# ----------------------------------------------------------------------------- release_memory
class _Held:
    """An object that only a traceback frame's locals refer to."""


def _error_holding(obj) -> BaseException:
    def fail(held):
        raise ImportError("no accelerator")

    try:
        fail(obj)
    except ImportError as e:
        return e


@pytest.mark.parametrize("collect", [True, False])
def test_release_memory_cuts_the_traceback_pyopengl_keeps(monkeypatch, collect):
    module, name = rollout._KEPT_TRACEBACKS[0]
    if module not in sys.modules:   # OpenGL not imported in this process: a stand-in module of the same name
        monkeypatch.setitem(sys.modules, module, types.ModuleType(module))
    held = _Held()
    alive = weakref.ref(held)
    error = _error_holding(held)
    monkeypatch.setattr(sys.modules[module], name, error, raising=False)
    del held
    assert error.__traceback__ is not None and alive() is not None
    rollout.release_memory(collect=collect)
    assert error.__traceback__ is None
    gc.collect()
    assert alive() is None, "the traceback's frame still holds its locals"
    assert getattr(sys.modules[module], name) is error     # the error itself stays where the library keeps it


def test_release_memory_runs_without_a_kept_error(monkeypatch):
    module, name = rollout._KEPT_TRACEBACKS[0]
    if module in sys.modules:
        monkeypatch.setattr(sys.modules[module], name, None, raising=False)
    rollout.release_memory(collect=False)
    rollout.release_memory()


# ----------------------------------------------------------------------------- index_view
def test_index_view_leaves_out_the_audio_events_and_keeps_the_rest():
    meta = {"action": "pour", "bag": 3, "label": 1, "audio_events": [{"time": 0.5, "kind": "impact"}] * 3,
            "events": [{"t": 0.5}], "extra": {"index": 2}, "spec": {"mode": "spill", "severity": 1.0}}
    view = writer.index_view(meta)
    assert "audio_events" not in view
    assert view == {k: val for k, val in meta.items() if k != "audio_events"}
    assert "audio_events" in meta                              # the record itself is not changed
    assert writer.index_view(view) == view                     # nothing to leave out: an equal copy
    assert writer.index_view(view) is not view


def test_indexes_from_index_views_equal_those_from_full_metas(tmp_path):
    episodes = [("pour", 1, FailureSpec("spill", 0.9)), ("pour", 3, None), ("push", 2, FailureSpec("topple", 1.0))]
    metas = {}
    for bag, (task, seed, failure) in enumerate(episodes, start=1):
        ep = fake_episode(task, seed, failure=failure)
        metas[(task, bag)] = writer.write_episode(tmp_path, ep, bag)
    assert any(m["audio_events"] for m in metas.values())
    files = [layout.annotation_path(tmp_path, a) for a in ("pour", "push")]
    files += [tmp_path / layout.EPISODES_FILE, tmp_path / layout.DATASET_FILE]

    def indexes(ms) -> list[str]:
        writer.write_indexes(tmp_path, ms, {"config": {"size": 32}}, ["pour", "push"])
        return [p.read_text() for p in files]

    assert indexes({k: writer.index_view(m) for k, m in metas.items()}) == indexes(metas)


# ----------------------------------------------------------------------------- generate's job order
def _gen_cfg(tmp_path, **kw) -> GenerateConfig:
    base = dict(tasks="push,pour,put_on", n=25, out=str(tmp_path / "data"), size=32, workers=1, seed=3, twins=True)
    return GenerateConfig(**{**base, **kw})


def _runs(jobs: list[dict]) -> list[tuple[str, list[int]]]:
    """The jobs as runs of consecutive jobs of one task: [(task, [index, ...]), ...]."""
    return [(t, [j["index"] for j in group]) for t, group in itertools.groupby(jobs, key=lambda j: j["task"])]


def _jobs_before_the_reorder(config: GenerateConfig) -> list[dict]:
    """Generate's jobs as they were planned before the block order: index by index, every task in turn."""
    per_task = {t: plan_task(config, t) for t in config.tasks}
    out = []
    for index in range(config.n):
        for t in config.tasks:
            p = per_task[t][index]
            out.append({**p, "failure": None if p["failure"] is None else p["failure"].to_dict(),
                        "stage": [b for b in (p["bag"], p["twin_bag"]) if b is not None],
                        "retry_seeds": [episode_seed(config, t, index, k) for k in range(1, config.max_retries + 1)]})
    return out


@pytest.mark.parametrize("workers", [1, 2, 3])
def test_generate_jobs_come_in_blocks_of_one_task(tmp_path, workers):
    cfg = _gen_cfg(tmp_path, workers=workers)
    jobs, _ = _jobs(cfg, {})
    block = BLOCK_PER_WORKER * workers
    expected = [(t, list(range(start, min(start + block, cfg.n)))) for start in range(0, cfg.n, block)
                for t in cfg.tasks]
    assert _runs(jobs) == expected
    keys = [(j["task"], j["index"]) for j in jobs]
    assert sorted(keys) == sorted((t, i) for t in cfg.tasks for i in range(cfg.n))   # each exactly once


def test_generate_jobs_are_the_same_for_the_same_arguments(tmp_path):
    assert _jobs(_gen_cfg(tmp_path), {}) == _jobs(_gen_cfg(tmp_path), {})
    assert _jobs(_gen_cfg(tmp_path, workers=2), {})[0] != _jobs(_gen_cfg(tmp_path), {})[0]   # block size differs
    assert _jobs(_gen_cfg(tmp_path, seed=4), {})[0] != _jobs(_gen_cfg(tmp_path), {})[0]


@pytest.mark.parametrize("workers", [1, 2])
def test_generate_jobs_keep_the_seeds_and_plans_they_had_before_the_reorder(tmp_path, workers):
    cfg = _gen_cfg(tmp_path, workers=workers)
    jobs, _ = _jobs(cfg, {})
    before = _jobs_before_the_reorder(cfg)
    assert len(jobs) == len(before)
    by_key = {(j["task"], j["index"]): j for j in jobs}
    assert by_key == {(j["task"], j["index"]): j for j in before}
    for (task, index), job in by_key.items():   # SeedSequence([seed, task index, index]), whatever the order
        expected = int(np.random.SeedSequence([cfg.seed, list(TASKS).index(task), index]).generate_state(1)[0])
        assert job["seed"] == expected


def test_generate_jobs_skip_committed_bags_and_keep_the_block_order(tmp_path):
    cfg = _gen_cfg(tmp_path, n=12)
    full, _ = _jobs(cfg, {})
    twin = next(j for j in full if j["twin_bag"] is not None)
    plain = next(j for j in full if j["twin_bag"] is None)
    done = {(plain["task"], plain["bag"]): {}, (twin["task"], twin["twin_bag"]): {}}   # committed bags
    jobs, _ = _jobs(cfg, done)
    expected = []
    for j in full:
        stage = [b for b in j["stage"] if (j["task"], b) not in done]
        if stage:
            expected.append({**j, "stage": stage})
    assert jobs == expected
    assert len(jobs) == len(full) - 1 and [twin["bag"]] in [j["stage"] for j in jobs if j["index"] == twin["index"]]


# ----------------------------------------------------------------------------- validate's job order
def _conditions(task, severities):
    return [(None, None)] + [(m, s) for m in MODES[task] for s in severities]


@pytest.mark.parametrize("workers, seeds", [(1, 12), (2, 12), (2, 3), (4, 50)])
def test_validate_jobs_come_in_blocks_of_one_task_seed_by_seed(workers, seeds):
    tasks, severities = ["push", "place", "pour"], [1.0, 0.5]
    jobs = v.plan_jobs(tasks, seeds, "Baxter", severities, workers)
    block = v.SEEDS_PER_WORKER * workers
    runs = [(t, [j[3] for j in group]) for t, group in itertools.groupby(jobs, key=lambda j: j[0])]
    assert [(t, sorted(set(s))) for t, s in runs] == [
        (t, list(range(start, min(start + block, seeds)))) for start in range(0, seeds, block) for t in tasks]
    for task, block_seeds in runs:   # seed by seed, each with every condition of the task in order
        n = len(_conditions(task, severities))
        assert block_seeds == [s for s in sorted(set(block_seeds)) for _ in range(n)]
    expected = {(t, m, s, seed, "Baxter") for t in tasks for m, s in _conditions(t, severities)
                for seed in range(seeds)}
    assert len(jobs) == len(expected) and set(jobs) == expected
    assert jobs == v.plan_jobs(tasks, seeds, "Baxter", severities, workers)


def test_validate_jobs_of_one_task_run_seed_by_seed_with_every_condition():
    jobs = v.plan_jobs(["push"], 7, "Panda", [1.0])
    assert jobs == [("push", m, s, seed, "Panda") for seed in range(7) for m, s in _conditions("push", [1.0])]


def test_validate_plan_rejects_a_bad_worker_count():
    with pytest.raises(ValueError, match="workers must be an integer >= 1, got 0"):
        v.plan_jobs(["push"], 2, "Panda", [1.0], 0)


def _fake_record(job):
    task, mode, severity, seed, robot = job
    fail = mode is not None and seed % 3 != 0
    types_ = [MODES[task][mode]] if fail and seed % 2 else (["collision"] if fail else [])
    return {"task": task, "mode": mode, "severity": severity, "seed": seed, "robot": robot, "label": int(fail),
            "failure_types": types_, "onset": 0.5 + 0.1 * seed if fail else None, "near_miss": mode is not None
            and not fail, "invalid": False, "invalid_reason": None, "build_s": 0.0, "wall_s": 0.25 + 0.01 * seed}


def test_validate_table_does_not_depend_on_the_job_order(monkeypatch):
    monkeypatch.setattr(v, "run_job", _fake_record)
    args = (["push", "place"], 7, "Panda", [1.0, 0.5])

    plan = v.plan_jobs

    def rows(order) -> list[dict]:
        monkeypatch.setattr(v, "plan_jobs", lambda *a: order(plan(*a)))
        return v.validate(*args[:2], robot=args[2], severities=args[3], progress=False)

    planned = rows(list)
    reversed_ = rows(lambda jobs: jobs[::-1])
    shuffled = rows(lambda jobs: [jobs[i] for i in np.random.default_rng(0).permutation(len(jobs))])
    assert planned == reversed_ == shuffled
    assert v.format_table(planned) == v.format_table(shuffled)
    assert [(r["task"], r["mode"], r["severity"]) for r in planned] == [
        (t, m or "none", s) for t in args[0] for m, s in _conditions(t, args[3])]


def test_validate_run_job_keeps_one_env_and_releases_memory_after_each_job(monkeypatch):
    seen, released = [], []
    monkeypatch.setattr(v, "_run_episode", lambda job: seen.append(rollout._CACHE_LIMIT[0]) or _fake_record(job))
    monkeypatch.setattr(rollout, "release_memory", lambda collect=True: released.append(collect))
    job = ("push", "topple", 1.0, 4, "Panda")
    assert v.run_job(job) == _fake_record(job)
    assert seen == [v.ENVS_PER_WORKER] == [1] and released == [False]
    assert rollout._CACHE_LIMIT[0] is None
