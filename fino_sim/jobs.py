"""Running many independent jobs (episodes): one runner for ``validate``, ``generate`` and the evaluation harness.

A *job* is any picklable value, a *job function* ``fn(job) -> result`` a module-level function (or a
``functools.partial`` of one), so that it can be sent to another process. A :class:`Backend` runs a
list of jobs and hands each result to a callback in the calling process as soon as it is ready; the
caller alone writes files, so a run killed at any moment leaves only what the caller committed.

- :class:`LocalBackend` runs the jobs in 'spawn' worker processes on this machine (``workers`` >= 2),
  or one after the other in this process (``workers`` 0 or 1, or a single job). A worker lives for
  the whole run, so whatever the job function caches at module level (``rollout.make_env`` keeps
  one env per task and option set) is built once per worker and reused by every later job. Workers
  die with the calling process, even under ``kill -9``, and ignore Ctrl-C: the caller stops them.
- :class:`RecordLog` is a resumable JSON-lines file of result records: each record is appended
  (and fsynced) when its job finishes, and a re-run reuses the records already there. A last line
  cut short by a kill is cut from the file before anything is appended.
- :func:`run_jobs` puts these together with a progress bar: skip the jobs whose records are in the
  log, run the others on a backend, log each result, return every result in job order.

Another backend (e.g. one that runs the jobs on a cluster) is any object with :meth:`Backend.run`.
"""
from __future__ import annotations

import functools
import json
import os
import pickle
import time
import warnings
from dataclasses import dataclass
from typing import Any, Callable, Hashable, Iterable, Optional, Protocol, Sequence

__all__ = ["Backend", "LocalBackend", "RecordLog", "WorkerDied", "default_workers", "progress_bar", "run_jobs"]

#: Seconds a stopped worker gets to exit after SIGTERM before it is sent SIGKILL.
_STOP_GRACE_S = 5.0


class Backend(Protocol):
    """Where jobs run. ``run`` returns when every job has finished and its result has been handed over.

    ``on_result(i, result)`` is called in the calling process, once per job, in the order the jobs
    finish; ``i`` is the job's position in ``jobs``. An exception raised by ``fn`` is raised by
    ``run`` with its own type (the jobs not yet finished are dropped, their results never handed
    over); so is an exception raised by ``on_result``. A backend may retry a job whose process was
    lost, since a job function has no effect outside its result and files it writes atomically.
    """

    def run(self, jobs: Sequence[Any], fn: Callable[[Any], Any], on_result: Callable[[int, Any], None]) -> None:
        ...


class WorkerDied(RuntimeError):
    """A worker process ended without returning its job's result (killed, out of memory, crashed in native code)."""


def default_workers() -> int:
    """One worker per CPU core of this machine."""
    return os.cpu_count() or 1


@dataclass
class LocalBackend:
    """Jobs in ``workers`` spawned processes on this machine; ``workers`` 0 or 1 runs them in this process.

    ``initializer()`` (module-level, picklable) runs once in each worker before its first job, or once
    in this process before the jobs when they run here (e.g. to quiet a library's logging).
    """

    workers: int = 1
    initializer: Optional[Callable[[], None]] = None

    def __post_init__(self):
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 0:
            raise ValueError(f"workers must be an integer >= 0 (0 or 1: run in this process), got {self.workers!r}")
        if self.initializer is not None and not callable(self.initializer):
            raise ValueError(f"initializer must be callable or None, got {self.initializer!r}")

    def run(self, jobs: Sequence[Any], fn: Callable[[Any], Any], on_result: Callable[[int, Any], None]) -> None:
        jobs = list(jobs)
        if not jobs:
            return
        if self.workers <= 1 or len(jobs) == 1:     # one job: building a worker would only add its start-up
            self._run_here(jobs, fn, on_result)
        else:
            self._run_pool(jobs, fn, on_result)

    def _run_here(self, jobs, fn, on_result) -> None:
        if self.initializer is not None:
            self.initializer()
        for i, job in enumerate(jobs):
            try:
                result = fn(job)
            except Exception as e:
                _name_job(e, i, jobs, "in this process")
                raise
            on_result(i, result)

    def _run_pool(self, jobs, fn, on_result) -> None:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed
        from concurrent.futures.process import BrokenProcessPool

        _check_picklable("the job function", fn)
        _check_picklable("the job", jobs[0])
        if self.initializer is not None:
            _check_picklable("the worker initializer", self.initializer)
        ctx = mp.get_context("spawn")   # not fork: MuJoCo/EGL contexts do not survive a fork
        pool = ProcessPoolExecutor(max_workers=min(self.workers, len(jobs)), mp_context=ctx,
                                   initializer=_start_worker, initargs=(os.getpid(), self.initializer))
        finished = 0
        try:
            futures = {pool.submit(fn, job): i for i, job in enumerate(jobs)}   # started in this order
            for fut in as_completed(futures):
                i = futures[fut]
                try:
                    result = fut.result()
                except BrokenProcessPool:
                    raise WorkerDied(f"a worker process died (killed, out of memory, crashed in native code, or its "
                                     f"initializer failed: see above) while running the job {_short(jobs[i])} or "
                                     f"one beside it; {finished} of {len(jobs)} job(s) had finished and were "
                                     "handed over") from None
                except Exception as e:
                    _name_job(e, i, jobs, "in a worker process (its traceback is the cause above)")
                    raise
                on_result(i, result)
                finished += 1
        except BaseException:
            _stop(pool)
            raise
        pool.shutdown(wait=True)


def _short(job, limit: int = 400) -> str:
    text = repr(job)
    return text if len(text) <= limit else text[:limit] + "...(cut)"


def _name_job(error: BaseException, i: int, jobs: Sequence, where: str) -> None:
    if hasattr(error, "add_note"):      # Python >= 3.11: shown under the exception's message
        error.add_note(f"raised by the job {_short(jobs[i])} (number {i} of the {len(jobs)} run) {where}")


def _check_picklable(what: str, obj) -> None:
    """A clear error before any worker starts when ``obj`` cannot be pickled (a lambda, a local function).

    A ``functools.partial`` is checked piece by piece, so the error names the argument at fault.
    """
    parts = [(what, obj)]
    if isinstance(obj, functools.partial):
        name = getattr(obj.func, "__qualname__", repr(obj.func))
        parts = ([(what, obj.func)] + [(f"argument {j} of {name}", a) for j, a in enumerate(obj.args)]
                 + [(f"argument {k}= of {name}", v) for k, v in obj.keywords.items()])
    for part, value in parts:
        try:
            pickle.dumps(value)
        except (pickle.PicklingError, AttributeError, TypeError) as e:
            raise ValueError(f"{part} {value!r} cannot be sent to worker processes ({e}); "
                             "use a module-level function (or a functools.partial of one) or workers=1") from None


def _start_worker(parent_pid: int, initializer: Optional[Callable[[], None]]) -> None:
    """In a new worker: die with the parent, leave Ctrl-C to the parent, then run the initializer.

    PR_SET_PDEATHSIG makes the kernel send SIGKILL to this process when the parent thread exits, so a
    worker orphaned by ``kill -9`` of the parent does not go on running (and writing) on its own.
    """
    import signal

    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)   # 1 = PR_SET_PDEATHSIG (Linux)
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        pass
    if os.getppid() != parent_pid:     # the parent died before prctl took effect
        os._exit(1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the parent gets the KeyboardInterrupt and stops the pool
    if initializer is not None:
        initializer()


def _join_thread(thread, timeout: float) -> None:
    """``thread.join(timeout)``, also for a thread whose start a KeyboardInterrupt cut short: it was created
    but not yet marked started, and ``join`` refuses such a thread until it is."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            thread.join(max(0.0, deadline - time.monotonic()))
            return
        except RuntimeError:
            if time.monotonic() >= deadline:
                return
            time.sleep(0.01)


def _stop(pool) -> None:
    """Drop the pending jobs and end the workers now (their unfinished results would be discarded anyway).

    Returns once the pool's manager thread has ended too: it reaps the workers, and nothing is left
    running (or being reaped) behind the caller's back.
    """
    procs = list((getattr(pool, "_processes", None) or {}).values())
    manager = getattr(pool, "_executor_manager_thread", None)
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        if p.is_alive():
            p.terminate()
    if manager is not None:
        _join_thread(manager, _STOP_GRACE_S)
    for p in procs:
        p.join(_STOP_GRACE_S)
        if p.is_alive():   # pragma: no cover - a worker stuck in native code that ignores SIGTERM
            p.kill()
            p.join()


# ----------------------------------------------------------------------------- resumable records
class RecordLog:
    """A JSON-lines file of result records (one JSON object per line), keyed by ``key(record)``.

    ``fields``: the keys every record must have; ``written_by``: what writes the file, for error
    messages (e.g. "'fino-sim validate --log'").
    """

    def __init__(self, path: str, key: Callable[[dict], Hashable], fields: Iterable[str] = (),
                 written_by: str = "fino-sim"):
        self.path = str(path)
        self.key = key
        self.fields = frozenset(fields)
        self.written_by = written_by

    def load(self) -> dict[Hashable, dict]:
        """The records already in the file, by key (a later record of the same key wins); {} without a file.

        A last line cut short (the run was killed while writing it) is dropped with a warning and cut
        from the file, so that new records start on a line of their own; any other line that is not a
        complete record is an error naming the file and the line.
        """
        if not os.path.exists(self.path):
            return {}
        with open(self.path, encoding="utf-8") as f:
            text = f.read()
        lines = text.split("\n")
        last = max((i for i, line in enumerate(lines) if line.strip()), default=-1)
        records: dict[Hashable, dict] = {}
        cut = False
        for i, line in enumerate(lines):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                rec, problem = None, "is not JSON"
            else:
                missing = self.fields - set(rec) if isinstance(rec, dict) else None
                problem = ("is not a JSON object" if not isinstance(rec, dict) else
                           f"lacks the field(s) {sorted(missing)}" if missing else None)
            if problem is not None:
                if i == last and not line.endswith("}"):
                    warnings.warn(f"{self.path}: line {i + 1} is cut short (a killed run); that job is run again",
                                  stacklevel=2)
                    self._truncate(len("\n".join(lines[:i]).encode("utf-8")) + (1 if i else 0))
                    cut = True
                    continue
                raise ValueError(f"{self.path}: line {i + 1} {problem}; expected one record per line "
                                 f"as written by {self.written_by}")
            records[self.key(rec)] = rec
        if text and not text.endswith("\n") and not cut:
            with open(self.path, "a", encoding="utf-8") as f:   # a complete last record lacking its newline
                f.write("\n")
        return records

    def _truncate(self, size: int) -> None:
        with open(self.path, "r+", encoding="utf-8") as f:
            f.truncate(size)

    def append(self, record: dict) -> None:
        """Add one record as a line of its own, on disk before this returns."""
        line = json.dumps(record)
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(line + "\n")
            f.flush()
            os.fsync(f.fileno())


# ----------------------------------------------------------------------------- progress and the runner
def progress_bar(desc: str, total: int, done: int = 0, enabled: bool = True):
    """A tqdm bar of episodes (``done`` of ``total`` already finished before this run)."""
    from tqdm import tqdm

    return tqdm(total=total, initial=done, unit="ep", desc=desc, disable=not enabled, dynamic_ncols=True)


def run_jobs(jobs: Sequence[Any], fn: Callable[[Any], Any], *, backend: Optional[Backend] = None,
             log: Optional[RecordLog] = None, key: Optional[Callable[[Any], Hashable]] = None, desc: str = "jobs",
             progress: bool = True, postfix: Optional[Callable[[list], dict]] = None) -> list:
    """Run ``fn`` on every job and return the results in job order.

    ``backend``: where the jobs run (default ``LocalBackend(1)``: here). ``log``: a :class:`RecordLog`
    whose records are the results (dicts); a job whose ``key(job)`` has a record there is not run
    again, its record is its result, and every new result is appended as soon as it arrives (a run
    stopped at any moment resumes). ``postfix(results so far, the latest last)``: fields shown on the
    progress bar.
    """
    jobs = list(jobs)
    backend = LocalBackend(1) if backend is None else backend
    results: list = [None] * len(jobs)
    todo = list(range(len(jobs)))
    keys: list = []
    if log is not None:
        if key is None:
            raise ValueError("run_jobs: a log needs key(job), the key its record is stored under")
        keys = [key(j) for j in jobs]
        if len(set(keys)) != len(keys):
            dup = next(k for k in keys if keys.count(k) > 1)
            raise ValueError(f"run_jobs: two jobs share the key {dup!r}, so their records in {log.path} "
                             "could not be told apart")
        known = log.load()
        todo = [i for i, k in enumerate(keys) if k not in known]
        for i, k in enumerate(keys):
            if k in known:
                results[i] = known[k]
    pending = set(todo)
    so_far = [r for i, r in enumerate(results) if i not in pending]
    bar = progress_bar(desc, len(jobs), len(so_far), progress)

    def on_result(k: int, result) -> None:
        i = todo[k]
        if log is not None:
            if not isinstance(result, dict) or log.key(result) != keys[i]:
                got = log.key(result) if isinstance(result, dict) else type(result).__name__
                raise ValueError(f"run_jobs: the record of job {jobs[i]!r} has key {got!r}, expected {keys[i]!r}; "
                                 f"it could not be found in {log.path} on a re-run")
            log.append(result)
        results[i] = result
        so_far.append(result)
        if postfix is not None:
            bar.set_postfix(postfix(so_far), refresh=False)
        bar.update(1)

    try:
        backend.run([jobs[i] for i in todo], fn, on_result)
    finally:
        bar.close()
    return results
