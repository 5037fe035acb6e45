"""The job runner (fino_sim.jobs) with fake job functions: no MuJoCo, no env.

The job functions are in tests/job_functions.py, module-level so that 'spawn' workers can import them by name,
and apart from this module so that a worker does not import pytest.
"""
from __future__ import annotations

import functools
import json
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from job_functions import (
    CALLS_HERE,
    broken_init,
    exit_on_two,
    fail_on_three,
    fail_on_three_kw,
    first_fast,
    record_job,
    sleep_forever,
    square_late,
)
from proc_util import alive, children, sigint_as_in_a_terminal

from fino_sim.jobs import LocalBackend, RecordLog, WorkerDied, run_jobs

TESTS = Path(__file__).resolve().parent
def key_of(job_or_record) -> int:
    return job_or_record["job"] if isinstance(job_or_record, dict) else job_or_record


def _log(path: Path) -> RecordLog:
    return RecordLog(str(path), key=key_of, fields=("job", "value"), written_by="test_jobs")


# ----------------------------------------------------------------------------- ordering and workers
def test_in_process_runs_in_job_order():
    CALLS_HERE.clear()
    seen = []
    LocalBackend(1).run([4, 1, 3], record_job, lambda i, r: seen.append((i, r["job"])))
    assert seen == [(0, 4), (1, 1), (2, 3)] and CALLS_HERE == [4, 1, 3]
    CALLS_HERE.clear()
    assert [r["value"] for r in run_jobs([5, 2], record_job, backend=LocalBackend(0), progress=False)] == [50, 20]
    assert CALLS_HERE == [5, 2]                               # workers=0: here too


def test_pool_returns_results_in_job_order_and_reuses_each_worker():
    jobs = list(range(8))
    arrived = []
    results = run_jobs(jobs, square_late, backend=LocalBackend(2), progress=False,
                       postfix=lambda so_far: arrived.append(so_far[-1]["job"]) or {})
    assert [r["job"] for r in results] == jobs and [r["square"] for r in results] == [j * j for j in jobs]
    assert sorted(arrived) == jobs and arrived != jobs         # handed over as they finished, returned in order
    pids = {r["pid"] for r in results}
    assert len(pids) == 2 and os.getpid() not in pids
    for pid in pids:                                           # a worker runs job after job, keeping its state
        nth = sorted(r["nth_here"] for r in results if r["pid"] == pid)
        assert nth == list(range(1, len(nth) + 1))
    assert max(r["nth_here"] for r in results) > 1
    assert not mp.active_children()


def test_one_job_runs_here_even_with_workers():
    assert run_jobs([7], square_late, backend=LocalBackend(4), progress=False)[0]["pid"] == os.getpid()


def test_backend_rejects_bad_worker_counts():
    for bad in (-1, "2", True, 1.5):
        with pytest.raises(ValueError, match="workers must be an integer >= 0"):
            LocalBackend(bad)
    with pytest.raises(ValueError, match="initializer must be callable"):
        LocalBackend(2, initializer="quiet")


# ----------------------------------------------------------------------------- resumable records
def test_resume_from_a_log_cut_by_a_kill(tmp_path):
    path = tmp_path / "runs.jsonl"
    CALLS_HERE.clear()
    full = run_jobs(range(6), record_job, log=_log(path), key=key_of, progress=False)
    assert CALLS_HERE == list(range(6)) and [json.loads(x) for x in path.read_text().splitlines()] == full

    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:3]) + "\n" + lines[3][:9])       # killed while writing the 4th record
    CALLS_HERE.clear()
    with pytest.warns(UserWarning, match="runs.jsonl: line 4 is cut short"):
        resumed = run_jobs(range(6), record_job, log=_log(path), key=key_of, progress=False)
    assert CALLS_HERE == [3, 4, 5] and resumed == full
    assert [json.loads(x) for x in path.read_text().splitlines()] == full      # the cut line is gone

    CALLS_HERE.clear()
    assert run_jobs(range(8), record_job, log=_log(path), key=key_of, progress=False) == full + [
        {"job": 6, "value": 60}, {"job": 7, "value": 70}]
    assert CALLS_HERE == [6, 7]                               # only the jobs without a record ran


def test_a_complete_last_record_without_its_newline_is_kept_and_not_glued_to(tmp_path):
    path = tmp_path / "runs.jsonl"
    path.write_text(json.dumps({"job": 0, "value": 0}))
    CALLS_HERE.clear()
    run_jobs([0, 1], record_job, log=_log(path), key=key_of, progress=False)
    assert CALLS_HERE == [1]
    assert [json.loads(x) for x in path.read_text().splitlines()] == [{"job": 0, "value": 0}, {"job": 1, "value": 10}]


@pytest.mark.parametrize("bad, expected", [
    ('{"job": 1}', "line 1 lacks the field(s) ['value']"),
    ("[1, 2]", "line 1 is not a JSON object"),
    ("nope}", "line 1 is not JSON"),
])
def test_a_bad_line_that_is_not_the_last_is_an_error(tmp_path, bad, expected):
    path = tmp_path / "runs.jsonl"
    path.write_text(bad + "\n" + json.dumps({"job": 2, "value": 20}) + "\n")
    with pytest.raises(ValueError) as e:
        _log(path).load()
    assert str(path) in str(e.value) and expected in str(e.value) and "written by test_jobs" in str(e.value)
    assert path.read_text().startswith(bad)                    # nothing cut


def test_log_needs_matching_unique_keys(tmp_path):
    path = tmp_path / "runs.jsonl"
    with pytest.raises(ValueError, match="needs key"):
        run_jobs([1], record_job, log=_log(path), progress=False)
    with pytest.raises(ValueError, match="two jobs share the key 1"):
        run_jobs([1, 2, 1], record_job, log=_log(path), key=key_of, progress=False)
    with pytest.raises(ValueError, match=r"the record of job 1 has key 1, expected 101"):
        run_jobs([1], record_job, log=_log(path), key=lambda j: j + 100, progress=False)
    assert not path.exists() or path.read_text() == ""         # a mis-keyed record is never logged


# ----------------------------------------------------------------------------- errors
@pytest.mark.parametrize("workers", [1, 2])
def test_a_job_exception_keeps_its_type_and_names_the_job(workers):
    with pytest.raises(ValueError, match="bad input in job 3") as e:
        run_jobs(range(6), fail_on_three, backend=LocalBackend(workers), progress=False)
    notes = getattr(e.value, "__notes__", [])
    if sys.version_info >= (3, 11):
        assert any("raised by the job 3 (number 3 of the 6 run)" in n for n in notes), notes
    if workers > 1:
        assert "fail_on_three" in str(e.value.__cause__)       # the worker's traceback
    assert not mp.active_children()


def test_a_dead_worker_is_an_error_not_a_hang():
    t0 = time.monotonic()
    with pytest.raises(WorkerDied, match="a worker process died"):
        LocalBackend(2).run(range(6), exit_on_two, lambda i, r: None)
    assert time.monotonic() - t0 < 30 and not mp.active_children()


def test_a_failing_worker_initializer_is_an_error():
    with pytest.raises(WorkerDied, match="initializer failed"):
        LocalBackend(2, initializer=broken_init).run(range(4), record_job, lambda i, r: None)
    CALLS_HERE.clear()
    with pytest.raises(RuntimeError, match="no licence"):
        LocalBackend(1, initializer=broken_init).run(range(4), record_job, lambda i, r: None)
    assert CALLS_HERE == [] and not mp.active_children()


def test_unpicklable_job_functions_are_refused_before_any_worker_starts():
    with pytest.raises(ValueError, match="the job function .* cannot be sent to worker processes"):
        LocalBackend(2).run([1, 2], lambda j: j, lambda i, r: None)
    part = functools.partial(fail_on_three_kw, extra=lambda: 0)
    with pytest.raises(ValueError, match=r"argument extra= of fail_on_three_kw .* cannot be sent"):
        LocalBackend(2).run([1, 2], part, lambda i, r: None)
    assert LocalBackend(1).run([1, 2], lambda j: j, lambda i, r: None) is None   # in this process: fine


def test_interrupt_in_the_caller_stops_the_workers_at_once():
    """Ctrl-C reaches the caller (the workers ignore it): the pool is stopped, not waited for."""
    t0 = time.monotonic()

    def interrupt(i, r):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        LocalBackend(2).run([0] + [1] * 5, functools.partial(first_fast, slow=sleep_forever), interrupt)
    assert time.monotonic() - t0 < 20 and not mp.active_children()


# ----------------------------------------------------------------------------- parent death


_INTERRUPTED = ("import sys, job_functions; from fino_sim.jobs import LocalBackend\n"
                "try:\n"
                "    print('start', flush=True)\n"
                "    LocalBackend(2).run(range(200), job_functions.sleepy_pid, lambda i, pid: print(pid, flush=True))\n"
                "except KeyboardInterrupt:\n"
                "    print('interrupted', flush=True); sys.exit(130)\n")


@pytest.mark.parametrize("after, wait_s", [(0, 0.0), (0, 0.15), (1, 0.0), (3, 0.1)])
def test_ctrl_c_in_a_separate_process_is_never_lost(after, wait_s):
    """SIGINT to the caller ``wait_s`` after its ``after``-th result: while the pool starts (0 results:
    workers being spawned, the first jobs sent) or between results. ``run`` raises KeyboardInterrupt each
    time, and no worker is left."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-c", _INTERRUPTED], env=env, cwd=TESTS, stdout=subprocess.PIPE,
                            text=True, preexec_fn=sigint_as_in_a_terminal)
    try:
        lines = [proc.stdout.readline() for _ in range(1 + after)]
        assert lines[0] == "start\n", lines
        time.sleep(wait_s)
        kids = children(proc.pid)
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130 and out.endswith("interrupted\n"), (proc.returncode, out[-300:])
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and any(alive(p) for p in kids):
        time.sleep(0.05)
    assert not [p for p in kids if alive(p)], "worker processes outlived the interrupted run"


def test_workers_die_with_a_killed_parent():
    script = ("import sys; from fino_sim.jobs import LocalBackend; import job_functions; "
              "LocalBackend(2).run(list(range(200)), job_functions.sleepy_pid, lambda i, pid: print(pid, flush=True))")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-c", script], env=env, cwd=TESTS, stdout=subprocess.PIPE, text=True)
    try:
        workers = {int(proc.stdout.readline()) for _ in range(4)}     # both workers have run jobs
        kids = children(proc.pid)
        assert workers <= set(kids) and len(workers) == 2
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        proc.stdout.close()
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and any(alive(p) for p in kids):
        time.sleep(0.05)
    assert not [p for p in kids if alive(p)], "worker processes outlived their killed parent"


def test_stop_joins_a_manager_thread_whose_start_was_interrupted():
    """A Ctrl-C inside ``pool.submit`` can leave the pool's manager thread created but not marked started;
    ``Thread.join`` raises RuntimeError on it, which would replace the KeyboardInterrupt. ``_join_thread``
    waits for it instead and gives up after its timeout."""
    import threading

    from fino_sim.jobs import _join_thread

    never_started = threading.Thread(target=lambda: None)
    with pytest.raises(RuntimeError):
        never_started.join(0.01)
    t0 = time.monotonic()
    _join_thread(never_started, 0.2)
    assert 0.2 <= time.monotonic() - t0 < 5.0
    late = threading.Thread(target=time.sleep, args=(0.05,))
    threading.Timer(0.05, late.start).start()
    _join_thread(late, 5.0)
    assert late.ident is not None and not late.is_alive()
