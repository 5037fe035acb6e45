"""A :class:`fino_sim.jobs.Backend` that runs the jobs as Ray tasks, on this machine or on a Ray cluster.

Install it with ``pip install 'fino-sim[ray]'``; ``fino-sim generate --backend ray`` and ``fino-sim
validate --backend ray`` use it. Every job is one Ray task needing ``num_cpus`` CPUs. Ray keeps its
worker processes and gives each new task to an idle one, so whatever the job function caches at module
level (``rollout.make_env`` keeps one env per task and option set) is built once per worker process and
reused by its later jobs, as with :class:`fino_sim.jobs.LocalBackend`.

- The results come back to the calling process, which alone commits them (``generate`` moves each
  staged episode into place there): the output folder must be a path that every node sees under the
  same name (a shared filesystem), since the workers write their staged episodes into it.
- A task whose worker process died (killed, out of memory, its node lost) is run again by Ray, up to
  ``max_retries`` times, on any worker. A job writes only its own staging folder, which it empties before
  writing, and nothing is committed without its result, so a lost attempt leaves nothing that counts.
- An exception raised by the job function is raised here with its own type (Ray's ``RayTaskError``,
  which carries the remote traceback, is its cause) and the unfinished tasks are cancelled.

At most ``workers`` tasks are submitted at a time (default: as many as the CPUs of the cluster allow,
counted again as tasks finish, so that nodes joining during a run get work). Ray itself is imported
when a backend is made, so this module imports without it.
"""
from __future__ import annotations

import re
import socket
from dataclasses import dataclass, field
from typing import Any, Callable, Optional, Sequence

from .jobs import WorkerDied, _name_job, _short

__all__ = ["INSTALL_HINT", "RayBackend"]

INSTALL_HINT = "pip install 'fino-sim[ray]'"
#: Seconds to wait for a TCP connection to ``HOST:PORT`` before the address is reported unreachable.
CONNECT_TIMEOUT_S = 10.0
#: Seconds cancelled tasks get to end before :meth:`RayBackend.run` raises (Ray kills them; this only waits).
_CANCEL_GRACE_S = 5.0
#: Seconds one wait for a finished task lasts before the submission window is topped up again.
_POLL_S = 1.0
_HOST_PORT = re.compile(r"^(ray://)?(\[[0-9a-fA-F:]+\]|[A-Za-z0-9_.-]+):(\d+)$")


def _import_ray():
    try:
        import ray
    except ImportError as e:
        raise RuntimeError(f"the Ray backend needs the 'ray' package, which this Python cannot import ({e}); "
                           f"install it with: {INSTALL_HINT}") from None
    return ray


def _check_address(address: Optional[str]) -> Optional[str]:
    if address is None or address in ("auto", "local"):
        return address
    m = _HOST_PORT.match(address) if isinstance(address, str) else None
    if m is None or not 0 < int(m.group(3)) < 65536:
        raise ValueError(f"Ray address must be 'auto' (the cluster started on this machine by `ray start`), "
                         f"'local' (a new Ray instance here), HOST:PORT of the head node (port 1-65535, e.g. "
                         f"10.0.0.5:6379) or ray://HOST:PORT (Ray Client), got {address!r}")
    return address


# ----------------------------------------------------------------------------- in a Ray worker
#: Initializers already run in this process (by module and name), so each runs once per worker.
_INITIALIZED: set = set()


def _run_job(fn: Callable[[Any], Any], job: Any, initializer: Optional[Callable[[], None]]) -> Any:
    """The body of every Ray task: the worker initializer on its first job, then ``fn(job)``."""
    if initializer is not None:
        name = (getattr(initializer, "__module__", None), getattr(initializer, "__qualname__", repr(initializer)))
        if name not in _INITIALIZED:
            initializer()
            _INITIALIZED.add(name)
    return fn(job)


_REMOTE: list = []     # the Ray remote function wrapping _run_job, made once per process


def _remote(ray):
    if not _REMOTE:
        _REMOTE.append(ray.remote(_run_job))
    return _REMOTE[0]


# ----------------------------------------------------------------------------- the backend
@dataclass
class RayBackend:
    """Jobs as Ray tasks. ``address``: ``"auto"`` joins the cluster that ``ray start`` runs on this machine,
    ``HOST:PORT`` the cluster whose head node listens there (``ray start --head`` prints it), ``ray://HOST:PORT``
    goes through Ray Client, ``"local"`` starts a new Ray instance on this machine for the run, and None does
    what ``ray.init()`` does: ``$RAY_ADDRESS``, else the cluster ``ray start`` runs here, else a new instance.
    An instance started for a run is stopped after it. If this process has already called ``ray.init``, that
    connection is used as it is.

    ``workers``: the most tasks running at once (None: every CPU of the cluster); ``max_retries``: how many
    times a task whose worker died is run again; ``num_cpus``: CPUs each task reserves; ``initializer()``
    (module-level, picklable) runs once in each worker process before its first job.
    """

    address: Optional[str] = None
    workers: Optional[int] = None
    max_retries: int = 3
    num_cpus: float = 1.0
    initializer: Optional[Callable[[], None]] = None
    _owned: bool = field(default=False, init=False, repr=False)

    def __post_init__(self):
        self.address = _check_address(self.address)
        if self.workers is not None and (isinstance(self.workers, bool) or not isinstance(self.workers, int)
                                         or self.workers < 1):
            raise ValueError(f"workers must be None (every CPU of the cluster) or an integer >= 1, "
                             f"got {self.workers!r}")
        if isinstance(self.max_retries, bool) or not isinstance(self.max_retries, int) or self.max_retries < 0:
            raise ValueError(f"max_retries must be an integer >= 0, got {self.max_retries!r}")
        if isinstance(self.num_cpus, bool) or not isinstance(self.num_cpus, (int, float)) or not self.num_cpus > 0:
            raise ValueError(f"num_cpus must be a number > 0, got {self.num_cpus!r}")
        if self.initializer is not None and not callable(self.initializer):
            raise ValueError(f"initializer must be callable or None, got {self.initializer!r}")
        _import_ray()      # fail here, before any work, when Ray is not installed

    # -------------------------------------------------------------- connection
    def connect(self) -> "RayBackend":
        """Connect to (or start) Ray now, unless this process is already connected; :meth:`close` undoes it.

        Raises ``ConnectionError`` naming the address when it cannot be reached.
        """
        ray = _import_ray()
        if ray.is_initialized():
            return self
        where = ("a new local Ray instance" if self.address == "local" else
                 "Ray ($RAY_ADDRESS, else the cluster `ray start` runs here, else a new instance)"
                 if self.address is None else
                 "the Ray cluster of this machine (address auto)" if self.address == "auto" else
                 f"the Ray cluster at {self.address}")
        if self.address not in (None, "local", "auto"):
            self._check_reachable()
        try:
            ray.init(address=self.address, log_to_driver=True)
        except Exception as e:
            hint = ("; is one running here? `ray start --head` starts one (or give the head node's HOST:PORT)"
                    if self.address == "auto" else "")
            raise ConnectionError(f"cannot connect to {where}: {type(e).__name__}: {e}{hint}") from e
        self._owned = True
        return self

    def _check_reachable(self) -> None:
        m = _HOST_PORT.match(self.address)
        host, port = m.group(2).strip("[]"), int(m.group(3))
        try:
            socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S).close()
        except OSError as e:
            raise ConnectionError(f"cannot reach the Ray cluster at {self.address}: {e.strerror or e} (a TCP "
                                  f"connection to {host}:{port}, {CONNECT_TIMEOUT_S:g} s allowed); check the address "
                                  "that `ray start --head` printed on the head node, and that it is running") from None

    def close(self) -> None:
        """Disconnect from Ray (and stop the local instance) if :meth:`connect` connected this process."""
        if self._owned:
            _import_ray().shutdown()
            self._owned = False

    def __enter__(self) -> "RayBackend":
        return self.connect()

    def __exit__(self, *exc) -> None:
        self.close()

    def slots(self) -> int:
        """How many tasks may run at once now: ``workers``, or the cluster's CPUs over ``num_cpus`` (at least 1)."""
        if self.workers is not None:
            return self.workers
        cpus = _import_ray().cluster_resources().get("CPU", 0.0)
        return max(1, int(cpus // self.num_cpus))

    # -------------------------------------------------------------- running
    def run(self, jobs: Sequence[Any], fn: Callable[[Any], Any], on_result: Callable[[int, Any], None]) -> None:
        jobs = list(jobs)
        if not jobs:
            return
        ray = _import_ray()
        connected_here = not ray.is_initialized()
        if connected_here:
            self.connect()
        try:
            self._run(ray, jobs, fn, on_result)
        finally:
            if connected_here:
                self.close()

    def _run(self, ray, jobs, fn, on_result) -> None:
        task = _remote(ray).options(num_cpus=self.num_cpus, max_retries=self.max_retries, retry_exceptions=False)
        fn_ref = ray.put(fn)                # sent once, not with every task
        running: dict = {}                  # ObjectRef -> job position
        submitted = finished = 0
        try:
            while finished < len(jobs):
                room = self.slots() - len(running)
                while room > 0 and submitted < len(jobs):
                    running[task.remote(fn_ref, jobs[submitted], self.initializer)] = submitted
                    submitted += 1
                    room -= 1
                done, _ = ray.wait(list(running), num_returns=1, timeout=_POLL_S)
                for ref in done:
                    i = running.pop(ref)
                    on_result(i, self._result(ray, ref, i, jobs, finished))
                    finished += 1
        except BaseException:
            _cancel(ray, list(running))
            raise

    def _result(self, ray, ref, i: int, jobs, finished: int):
        try:
            return ray.get(ref)
        except ray.exceptions.RayTaskError as e:    # fn raised: raise that exception itself
            cause = getattr(e, "cause", None)
            if not isinstance(cause, Exception):
                raise
            _name_job(cause, i, jobs, "in a Ray worker (its traceback there is the cause above)")
            raise cause from e
        except ray.exceptions.RayError as e:        # the task itself was lost, after its retries
            first = str(e).strip().splitlines()[0] if str(e).strip() else ""
            raise WorkerDied(f"the Ray task running the job {_short(jobs[i])} (number {i} of {len(jobs)}) ended "
                             f"without a result after {self.max_retries} retr{'y' if self.max_retries == 1 else 'ies'}"
                             f" ({type(e).__name__}: {first}); {finished} of {len(jobs)} job(s) had finished and "
                             "were handed over") from e


def _cancel(ray, refs: list) -> None:
    """Cancel the unfinished tasks (their workers are killed) and give them a moment to end."""
    for ref in refs:
        try:
            ray.cancel(ref, force=True)
        except Exception:   # already finished, or the connection is gone: nothing left to stop
            pass
    if refs:
        try:
            ray.wait(refs, num_returns=len(refs), timeout=_CANCEL_GRACE_S)
        except Exception:
            pass
