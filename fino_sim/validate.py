"""``fino-sim validate``: do the injections fail, do clean runs succeed, and how fast is it?

Per task: seeds ``0..seeds-1`` without injection and with every mode of the task (``MODES``) at
every severity, physics only (no rendering, no audio). One row per (task, mode or "none",
severity): rates are shares of all ``n`` episodes (success + failure + invalid = 1), the
dominant type is the most frequent *primary* failure type (``failure_types[0]``) among the
failure episodes, "s/ep" is the wall time of one episode in a worker with the env already built
(building costs seconds once per process and is reported separately). Every episode logs its robot
contacts (link, body, ∫ normal force dt; no sound is synthesized); a clean episode where a robot link
other than the fingers touches the table, or the robot touches a body other than the manipulated one,
is a violation (:func:`robot_contact_violations`), reported per task (:func:`contact_report`) and
failing the acceptance.

Memory: a worker keeps one built env (:data:`ENVS_PER_WORKER`; a Baxter env holds ~150-300 MB, one per
task took a worker past 1.5 GB) and the jobs run in blocks of :data:`SEEDS_PER_WORKER` seeds per worker
of one task, tasks in turn (:func:`plan_jobs`), so that a worker rebuilds an env about once per block.
"""
from __future__ import annotations

import math
import time
from collections import Counter
from typing import Iterable, Optional, Sequence, Union

from ._logging import quiet_robosuite_logs
from .config import DEFAULT_ROBOT, MODES, ROBOTS, TASKS, check_choice, check_task
from .jobs import Backend, LocalBackend, RecordLog, run_jobs
from .jobs import default_workers as default_workers  # the CLI's default --workers

#: Acceptance thresholds: clean runs must mostly succeed, full-severity injections must mostly fail.
MIN_CLEAN_SUCCESS = 0.90      # without injection, per task
MIN_FAILURE_AT_FULL = 0.90    # at severity 1.0, per (task, mode)
MAX_INVALID = 0.01            # over every episode run
FULL_SEVERITY = 1.0
#: Built envs a worker keeps (the least recently used is dropped when it builds another).
ENVS_PER_WORKER = 1
#: Consecutive seeds of one task per worker, each with every condition, before the next task's turn: a
#: Baxter env build (5-20 s) then costs a worker a few % of its block (4-7 episodes of 2-15 s per seed).
SEEDS_PER_WORKER = 5


#: The body each task's expert manipulates (pour: the cup and the beads it carries); a clean episode's robot
#: touches no other body, and no robot link but the fingers touches the table.
MANIPULATED = {"push": ("box",), "place": ("pick",), "pour": ("src", "bead"), "put_in": ("pick",), "put_on": ("pick",)}
#: ∫ normal force dt (N s) below which a robot contact is not counted (a graze inside the contact margin).
MIN_CONTACT_IMPULSE = 1e-3


def robot_contact_violations(task: str, entries: Optional[list[dict]]) -> Optional[list[dict]]:
    """The robot contacts a clean episode of ``task`` should not have (None: not recorded).

    A violation is a robot link other than a finger touching the table, or any robot link touching a
    body other than the manipulated one (:data:`MANIPULATED`), with ∫ F_n dt >= :data:`MIN_CONTACT_IMPULSE`.
    """
    if entries is None:
        return None
    keep = MANIPULATED[task]
    bad = []
    for e in entries:
        if e["impulse_ns"] < MIN_CONTACT_IMPULSE:
            continue
        body, finger = e["body"], "finger" in e["link"]
        if body == "table":
            if not finger:
                bad.append(e)
        elif not any(body == k or (k == "bead" and body.startswith("bead")) for k in keep):
            bad.append(e)
    return bad


# ----------------------------------------------------------------------------- argument parsing
def parse_tasks(value: Union[str, Sequence[str]]) -> list[str]:
    """``"all"``, one task, a comma list or a sequence -> tasks in canonical (TASKS) order."""
    names = [v.strip() for v in value.split(",")] if isinstance(value, str) else [str(v).strip() for v in value]
    names = [v for v in names if v]
    if names == ["all"]:
        return list(TASKS)
    if not names:
        raise ValueError(f"--task must name at least one task or 'all'; valid tasks: {', '.join(TASKS)}")
    for t in names:
        check_task(t)
    return [t for t in TASKS if t in names]


def parse_severities(value: Union[str, float, Sequence[float]]) -> list[float]:
    """``"1.0,0.5"`` (or a number, or a sequence) -> distinct severities in [0, 1], in the given order."""
    parts = value.split(",") if isinstance(value, str) else [value] if isinstance(value, (int, float)) else list(value)
    out = []
    for p in parts:
        if isinstance(p, str) and not p.strip():
            continue
        try:
            s = float(p)
        except (TypeError, ValueError):
            raise ValueError(f"severities must be numbers in [0, 1] separated by commas (e.g. '1.0,0.5'), "
                             f"got {value!r}") from None
        if not (0.0 <= s <= 1.0) or math.isnan(s):
            raise ValueError(f"severity must be in [0, 1], got {p!r} in {value!r}")
        if s not in out:
            out.append(s)
    if not out:
        raise ValueError(f"severities must list at least one number in [0, 1] (e.g. '1.0,0.5'), got {value!r}")
    return out


def _check_int(name: str, value, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return value


# ----------------------------------------------------------------------------- jobs (run in workers)
def _options(robot: str, domain: Optional[dict] = None) -> dict:
    opts = {"robot": robot, "render": False, "audio": False}
    if domain is not None:
        from .domains import Domain

        opts["domain"] = Domain.from_dict(domain, source=f"domain {domain['name']!r}")
    return opts


def domain_key(domain) -> str:
    """How a validation record names its domain: the preset's name, or for any other domain its name and
    the first 8 hex digits of the sha256 of its fields (two user files of one name stay apart in a log)."""
    import hashlib
    import json

    from .domains import PRESETS, load_domain

    d = load_domain(domain)
    if d.name in PRESETS and PRESETS[d.name] == d:
        return d.name
    return f"{d.name}-{hashlib.sha256(json.dumps(d.to_dict(), sort_keys=True).encode()).hexdigest()[:8]}"


def run_job(job: tuple) -> dict:
    """One validation episode: ``(task, mode or None, severity or None, seed, robot[, domain key, domain
    fields])`` -> outcome record (without a domain: the ``failure`` preset).

    The process keeps at most :data:`ENVS_PER_WORKER` envs, and hands the episode's freed memory back to
    the OS after it.
    """
    from . import rollout

    with rollout.env_cache_limit(ENVS_PER_WORKER):
        record = _run_episode(job)
    rollout.release_memory(collect=False)   # no full collection: 0.2-0.6 s with an env built
    return record


def _run_episode(job: tuple) -> dict:
    from .failures import FailureSpec
    from .rollout import make_env, run_episode

    task, mode, severity, seed, robot = job[:5]
    dkey, domain = (job[5], job[6]) if len(job) > 5 else ("failure", None)
    t0 = time.perf_counter()
    make_env(task, **_options(robot, domain))     # cached per process: only the first job of a task pays
    t1 = time.perf_counter()
    failure = None if mode is None else FailureSpec(mode, severity)
    ep = run_episode(task, seed, failure=failure, **_options(robot, domain))
    t2 = time.perf_counter()
    return {"task": task, "mode": mode, "severity": severity, "seed": seed, "robot": robot, "domain": dkey,
            "label": ep.label, "failure_types": list(ep.failure_types), "onset": ep.onset,
            "near_miss": bool(ep.near_miss), "invalid": bool(ep.invalid), "invalid_reason": ep.invalid_reason,
            "robot_contacts": robot_contact_violations(task, ep.robot_contacts),
            "build_s": t1 - t0, "wall_s": t2 - t1}


def plan_jobs(tasks: Iterable[str], seeds: int, robot: str, severities: Sequence[float],
              workers: int = 1, domain=None) -> list[tuple]:
    """Every episode of a validation run, in blocks of ``SEEDS_PER_WORKER * workers`` consecutive seeds of
    one task, the tasks in turn (one block of each, then the next block of each); within a block seed by
    seed, each seed with every condition of the task.

    A worker holding one env then rebuilds it about once per block, and a run stopped early has logged
    every mode of a task about equally often and every task to within a block.
    """
    tasks = list(tasks)
    workers = _check_int("workers", workers)
    conditions = {task: [(None, None)] + [(m, s) for m in MODES[task] for s in severities] for task in tasks}
    block = SEEDS_PER_WORKER * workers
    extra = ()
    if domain is not None:
        from .domains import FAILURE, load_domain

        d = load_domain(domain)
        extra = () if d == FAILURE else (domain_key(d), d.to_dict())
    return [(task, mode, sev, seed, robot, *extra)
            for start in range(0, seeds, block) for task in tasks
            for seed in range(start, min(start + block, seeds)) for mode, sev in conditions[task]]


_KEY = ("task", "mode", "severity", "seed", "robot")


def job_key(job_or_record) -> tuple:
    """``(task, mode, severity, seed, robot, domain key)`` of a job tuple or an outcome record (records and
    jobs without a domain are the ``failure`` preset's)."""
    if isinstance(job_or_record, dict):
        return tuple(job_or_record[k] for k in _KEY) + (job_or_record.get("domain", "failure"),)
    job = tuple(job_or_record)
    return job[:5] + (job[5] if len(job) > 5 else "failure",)


#: Fields every outcome record of a ``--log`` file has.
RECORD_FIELDS = _KEY + ("label", "failure_types", "onset", "near_miss", "invalid", "build_s", "wall_s")


def record_log(path: str) -> RecordLog:
    """The ``--log`` file at ``path``: outcome records keyed by :func:`job_key`."""
    return RecordLog(path, key=job_key, fields=RECORD_FIELDS, written_by="'fino-sim validate --log'")


def load_log(path: str) -> dict[tuple, dict]:
    """The outcome records already in a ``--log`` file, by job key.

    A last line cut short (the run was killed while writing it) is dropped with a warning and cut from
    the file, so that new records start on a line of their own; any other line that is not a complete
    record is an error naming the file and the line.
    """
    return record_log(path).load()


def _postfix(results: list[dict]) -> dict:
    return {"task": results[-1]["task"], "failure": sum(r["label"] == 1 for r in results),
            "success": sum(r["label"] == 0 for r in results)}


def _run_all(jobs: list[tuple], backend: Backend, progress: bool, log: Optional[str] = None) -> list[dict]:
    return run_jobs(jobs, run_job, backend=backend, log=record_log(log) if log else None, key=job_key,
                    desc="validate", progress=progress, postfix=_postfix)


# ----------------------------------------------------------------------------- aggregation
def _dominant(primaries: list[str]) -> tuple[Optional[str], int]:
    """Most frequent primary type; ties broken alphabetically (deterministic, favours no mode)."""
    if not primaries:
        return None, 0
    counts = Counter(primaries)
    best = min(counts, key=lambda k: (-counts[k], k))
    return best, counts[best]


def summarize(task: str, mode: Optional[str], severity: Optional[float], results: list[dict]) -> dict:
    """The table row of one (task, mode, severity) from its episode records."""
    results = sorted(results, key=lambda r: r["seed"])
    n = len(results)
    fails = [r for r in results if r["label"] == 1 and not r["invalid"]]
    n_success = sum(r["label"] == 0 and not r["invalid"] for r in results)
    n_invalid = sum(r["invalid"] for r in results)
    dominant, dominant_n = _dominant([r["failure_types"][0] for r in fails if r["failure_types"]])
    aimed = None if mode is None else MODES[task][mode]
    onsets = [float(r["onset"]) for r in fails if r["onset"] is not None]
    walls = [r["wall_s"] for r in results]
    return {
        "task": task, "mode": mode or "none", "severity": severity, "aimed": aimed, "n": n,
        "n_success": n_success, "n_failure": len(fails), "n_invalid": n_invalid,
        "n_near_miss": sum(r["near_miss"] for r in results),
        "success": n_success / n, "failure": len(fails) / n, "invalid": n_invalid / n,
        "near_miss": None if mode is None else sum(r["near_miss"] for r in results) / n,
        "dominant": dominant, "dominant_n": dominant_n,
        "dominant_is_aimed": None if aimed is None else dominant == aimed,
        "onset_mean_s": sum(onsets) / len(onsets) if onsets else None,
        "s_per_episode": sum(walls) / n,
        "build_s": sum(r["build_s"] for r in results),
        "invalid_reasons": sorted({r["invalid_reason"] for r in results if r["invalid"] and r["invalid_reason"]}),
        # robot-contact violations of the episodes (records of older runs did not log contacts: None)
        "contacts_logged": sum(r.get("robot_contacts") is not None for r in results),
        "contact_violations": [{"seed": r["seed"], **{k: e[k] for k in ("link", "body", "impulse_ns", "first_s")}}
                               for r in results for e in (r.get("robot_contacts") or [])],
    }


def validate(tasks: Union[str, Sequence[str]], seeds: int, robot: str = DEFAULT_ROBOT,
             severities: Union[str, Sequence[float]] = (1.0, 0.5), workers: int = 1, progress: bool = True,
             log: Optional[str] = None, backend: Optional[Backend] = None, domain=None) -> list[dict]:
    """Run the validation episodes and return one row per (task, mode or "none", severity).

    ``domain``: what the episodes are drawn from (a preset name, a .toml/.json file or a Domain; default
    ``failure``); a ``log`` keeps each domain's records apart.

    ``tasks``: "all", a comma list or a sequence; ``seeds``: episodes per row (seeds 0..seeds-1);
    ``workers`` > 1 runs a 'spawn' process pool, each process building its own envs; ``log``: a JSON-lines
    file that gets every outcome record as it finishes, and whose records are reused (a stopped run resumes).
    ``backend``: where the episodes run instead (a :class:`fino_sim.jobs.Backend`; ``workers`` is then unused).
    """
    tasks = parse_tasks(tasks)
    seeds = _check_int("seeds", seeds)
    check_choice("robot", robot, ROBOTS)
    severities = parse_severities(severities)
    workers = _check_int("workers", workers)
    if backend is None:
        backend = LocalBackend(workers, initializer=quiet_robosuite_logs)
    jobs = plan_jobs(tasks, seeds, robot, severities, workers, **({} if domain is None else {"domain": domain}))
    results = _run_all(jobs, backend, progress, log)
    groups: dict[tuple, list[dict]] = {}
    for r in results:
        groups.setdefault((r["task"], r["mode"], r["severity"]), []).append(r)
    rows = []
    for task in tasks:
        for mode, sev in [(None, None)] + [(m, s) for m in MODES[task] for s in severities]:
            rows.append(summarize(task, mode, sev, groups[(task, mode, sev)]))
    return rows


# ----------------------------------------------------------------------------- report
def _pct(x: Optional[float]) -> str:
    return "-" if x is None else f"{100 * x:.0f}%"


def format_table(rows: list[dict]) -> str:
    """A markdown table of the rows (paste-able into the README)."""
    head = ["task", "mode", "severity", "n", "success", "failure", "dominant type (of failures)", "aimed type",
            "dominant = aimed", "mean onset s", "near miss", "invalid", "s/episode"]
    align = ["---"] * 4 + ["---:"] * 2 + ["---"] * 3 + ["---:"] * 4
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(align) + "|"]
    for r in rows:
        dom = "-" if r["dominant"] is None else f"{r['dominant']} ({r['dominant_n']}/{r['n_failure']})"
        match = "-" if r["dominant_is_aimed"] is None else ("yes" if r["dominant_is_aimed"] else "**no**")
        cells = [r["task"], r["mode"], "-" if r["severity"] is None else f"{r['severity']:g}", str(r["n"]),
                 _pct(r["success"]), _pct(r["failure"]), dom, r["aimed"] or "-", match,
                 "-" if r["onset_mean_s"] is None else f"{r['onset_mean_s']:.2f}",
                 _pct(r["near_miss"]), _pct(r["invalid"]), f"{r['s_per_episode']:.2f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def contact_report(rows: list[dict]) -> list[str]:
    """One line per task: its clean episodes' robot-contact violations (seeds, link -> body, N s)."""
    lines = []
    for r in rows:
        if r["mode"] != "none":
            continue
        if not r.get("contacts_logged"):
            lines.append(f"robot contacts, {r['task']} clean: not logged in these records")
            continue
        v = r["contact_violations"]
        seeds = sorted({e["seed"] for e in v})
        head = (f"robot contacts, {r['task']} clean: {len(seeds)} of {r['contacts_logged']} episodes with a "
                f"violation (a non-finger link on the table, or the robot on a body other than "
                f"{'/'.join(MANIPULATED[r['task']])})")
        lines.append(head + ("" if not v else ": " + "; ".join(
            f"seed {e['seed']} {e['link']} -> {e['body']} {e['impulse_ns']:.3f} N s at {e['first_s']:.2f} s"
            for e in v[:12]) + (" ..." if len(v) > 12 else "")))
    return lines


def check_acceptance(rows: list[dict]) -> list[str]:
    """The violated acceptance criteria (empty when all hold).

    Without injection success >= 90% per task; at severity 1.0 failure >= 90% per (task, mode)
    and the dominant failure type is the aimed one; invalid episodes <= 1% over all rows.
    """
    bad = []
    for r in rows:
        label = f"{r['task']}/{r['mode']}"
        if r["mode"] == "none" and r.get("contact_violations"):
            bad.append(f"{r['task']}: {len({e['seed'] for e in r['contact_violations']})} clean episodes with "
                       "robot-contact violations")
        if r["mode"] == "none" and r["n_success"] < MIN_CLEAN_SUCCESS * r["n"] - 1e-9:
            bad.append(f"{r['task']}: success without injection {_pct(r['success'])} ({r['n_success']}/{r['n']}) "
                       f"< {_pct(MIN_CLEAN_SUCCESS)}")
        if r["mode"] != "none" and r["severity"] == FULL_SEVERITY:
            if r["n_failure"] < MIN_FAILURE_AT_FULL * r["n"] - 1e-9:
                bad.append(f"{label} at severity 1.0: failure {_pct(r['failure'])} ({r['n_failure']}/{r['n']}) "
                           f"< {_pct(MIN_FAILURE_AT_FULL)}")
            if not r["dominant_is_aimed"]:
                bad.append(f"{label} at severity 1.0: dominant failure type {r['dominant']!r} "
                           f"is not the aimed {r['aimed']!r}")
    total = sum(r["n"] for r in rows)
    invalid = sum(r["n_invalid"] for r in rows)
    if total and invalid > MAX_INVALID * total + 1e-9:
        bad.append(f"invalid episodes {invalid}/{total} = {100 * invalid / total:.1f}% > {100 * MAX_INVALID:.0f}%")
    return bad


def unchecked_criteria(rows: list[dict]) -> list[str]:
    """Acceptance criteria the rows cannot decide (e.g. no severity-1.0 rows were run)."""
    notes = []
    for task in dict.fromkeys(r["task"] for r in rows):
        if not any(r["task"] == task and r["mode"] != "none" and r["severity"] == FULL_SEVERITY for r in rows):
            notes.append(f"{task}: no severity-1.0 rows, so the failure-rate and dominant-type criteria "
                         "were not checked")
    return notes

