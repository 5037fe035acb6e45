"""Job functions for tests/test_jobs.py's worker pools, in a module of their own.

A 'spawn' worker imports the module of each function it is sent, by name. This one imports neither pytest
nor a test module (a third of a second per process), only what the functions use.
"""
from __future__ import annotations

import os
import time

CALLS_HERE: list = []         # jobs run by square_late / record_job in this process (a worker's own copy in a worker)


def square_late(job: int) -> dict:
    """Job 0 takes longest, so the other worker finishes later jobs before it: completion order is not job order."""
    CALLS_HERE.append(job)
    time.sleep(1.0 if job == 0 else 0.05)
    return {"job": job, "square": job * job, "pid": os.getpid(), "nth_here": len(CALLS_HERE)}


def record_job(job: int) -> dict:
    CALLS_HERE.append(job)
    return {"job": job, "value": 10 * job}


def fail_on_three(job: int) -> int:
    if job == 3:
        raise ValueError(f"bad input in job {job}")
    return job


def fail_on_three_kw(job: int, extra=None) -> int:
    return fail_on_three(job)


def exit_on_two(job: int) -> int:
    if job == 2:
        os._exit(7)          # a worker killed mid-job: no exception, no result
    time.sleep(0.2)
    return job


def sleep_forever(job: int) -> int:
    time.sleep(60)
    return job


def first_fast(job: int, slow) -> int:
    return job if job == 0 else slow(job)


def sleepy_pid(job: int) -> int:
    time.sleep(0.3)
    return os.getpid()


def broken_init() -> None:
    raise RuntimeError("no licence for this library")
