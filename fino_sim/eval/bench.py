"""The test bench: put a detector through a dataset's episodes and measure where it fails.

:func:`evaluate` reads every episode from disk (:func:`fino_sim.data.episodes.load_record`), calls the
detector on the whole observation, on partial observations (online detection) and on faulty ones
(sensor faults), scores the reference detectors on the same episodes, and returns the report as a
dict of plain JSON values: episode-level metrics (:mod:`fino_sim.metrics`), recall per failure type,
false alarms, online accuracy and detection delay, stress curves, fault deltas, twin ranking, latency.
A section that the data cannot support (no onsets, no injections, no twins) says why instead.

A detector that raises or returns something other than a probability on an episode gets that episode
listed under ``failed`` (with the error, naming the episode); the other episodes are still scored.
"""

from __future__ import annotations

import hashlib
import json
import time
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np

from ..data.writer import dumps
from .faults import FAULTS, FaultConfig, apply_fault, parse_faults
from .online import detection_delay, fractions, observed_times
from .protocol import DetectorError, check_score, detector_name, has_partial, load_detector

__all__ = ["EvalConfig", "evaluate", "score_episode", "REPORT_SCHEMA"]

REPORT_SCHEMA = "fino-sim-eval/1"
REFERENCE_NAMES = ("always-failure", "audio-energy")
#: Report keys that hold wall-clock measurements: they differ between two runs of the same evaluation.
TIMING_KEYS = ("latency", "timing")


@dataclass
class EvalConfig:
    """What the bench measures. ``faults``: names from :data:`fino_sim.eval.faults.FAULTS`, "all" or "none"."""

    threshold: float = 0.5  # p(failure) at or above this: the detector says failure
    online_steps: int = 10  # observed fractions 1/steps ... 1 (0 = no online section)
    samplings: int = 10  # predict_partial calls per fraction, each with its own seeded rng
    faults: Any = FAULTS
    fault_config: FaultConfig = field(default_factory=FaultConfig)
    stress_bins: int = 4  # equal-width bins over each (task, mode)'s recorded magnitudes
    seed: int = 0
    tasks: Any = "all"
    split: str = "all"  # the reference split, as FailureDataset draws it
    references: bool = True  # also score the reference detectors on the same episodes

    def __post_init__(self):
        if not (isinstance(self.threshold, (int, float)) and 0.0 < float(self.threshold) <= 1.0):
            raise ValueError(f"threshold must be in (0, 1], got {self.threshold!r}")
        self.threshold = float(self.threshold)
        for name, lo in (("online_steps", 0), ("samplings", 1), ("stress_bins", 1), ("seed", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
            setattr(self, name, int(v))
        self.faults = parse_faults(self.faults)
        if isinstance(self.tasks, str) and self.tasks != "all":
            self.tasks = tuple(t.strip() for t in self.tasks.split(",") if t.strip())
        elif not isinstance(self.tasks, str):
            self.tasks = tuple(self.tasks)
        if not isinstance(self.fault_config, FaultConfig):
            raise ValueError(f"fault_config must be a FaultConfig, got {type(self.fault_config).__name__}")
        if self.split not in ("train", "val", "test", "all"):
            raise ValueError(f"split must be train, val, test or all, got {self.split!r}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["faults"] = list(self.faults)
        return d


def _crc(key: str) -> int:
    return zlib.crc32(key.encode())


def _call(fn: Callable, where: str, *args) -> tuple[float, float]:
    """``(score, seconds)`` of one detector call; anything wrong is a DetectorError naming ``where``."""
    t0 = time.perf_counter()
    try:
        value = fn(*args)
    except DetectorError:
        raise
    except Exception as e:  # the detector is user code: any error it raises is reported, not propagated
        raise DetectorError(f"{where} raised {type(e).__name__}: {e}") from e
    dt = time.perf_counter() - t0
    return check_score(value, where), dt


def score_episode(detector, obs, truth, config: EvalConfig, name: Optional[str] = None) -> dict:
    """Every call the bench makes for one episode; returns its scores, or raises DetectorError.

    ``scores``: the whole episode. ``online``: ``online_steps`` x ``samplings`` scores at the observed
    fractions (one column without ``predict_partial``). ``faults``: one score per fault.
    """
    name = name or detector_name(detector)
    key = truth.key
    score, dt = _call(detector.predict, f"episode {key}: {name}.predict", obs)
    out: dict[str, Any] = {"score": score, "predict_s": dt}
    if config.online_steps:
        fr = fractions(config.online_steps)
        times = observed_times(obs.start_time, obs.end_time, fr)
        partial = has_partial(detector)
        rows, spent, calls = [], 0.0, 0
        for k, t in enumerate(times):
            seen = obs.until(t)
            row = []
            for j in range(config.samplings if partial else 1):
                call = "predict_partial" if partial else "predict"
                where = f"episode {key}: {name}.{call} at t={t:.3f} s ({fr[k]:.0%} observed)"
                if partial:
                    rng = np.random.default_rng([config.seed, _crc(key), 0, k, j])
                    s, dt = _call(detector.predict_partial, where, seen, float(t), rng)
                else:
                    s, dt = _call(detector.predict, where, seen)
                row.append(s)
                spent, calls = spent + dt, calls + 1
            rows.append(row)
        out.update(online_times=[float(t) for t in times], online=rows, partial_s=spent / max(calls, 1))
    faults = {}
    for i, fault in enumerate(config.faults):
        rng = np.random.default_rng([config.seed, _crc(key), 1, i])
        faulty = apply_fault(obs, fault, rng, config.fault_config)
        faults[fault], _ = _call(detector.predict, f"episode {key}: {name}.predict with fault {fault}", faulty)
    out["faults"] = faults
    return out


# ---- sections ----------------------------------------------------------------------------------


def _skipped(reason: str) -> dict:
    return {"available": False, "reason": reason}


def _rate(k: int, n: int) -> Optional[float]:
    return None if n == 0 else k / n


def _stats(values: Sequence[float]) -> Optional[dict]:
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0:
        return None
    return {
        "n": int(v.size),
        "mean": float(v.mean()),
        "median": float(np.median(v)),
        "p95": float(np.percentile(v, 95)),
        "min": float(v.min()),
        "max": float(v.max()),
    }


def _failure_types(eps: list[dict], thr: float) -> dict:
    fails = [e for e in eps if e["label"] == 1]
    if not fails:
        return _skipped("no failure episode was scored")
    if any(e["failure_types"] is None for e in fails):
        return _skipped("the data records no failure types (real FAILURE annotations hold only the label)")
    per: dict[str, dict] = {}
    for e in fails:
        for t in e["failure_types"] or ["(none recorded)"]:
            row = per.setdefault(t, {"n": 0, "detected": 0})
            row["n"] += 1
            row["detected"] += e["score"] >= thr
    for row in per.values():
        row["recall"] = _rate(row["detected"], row["n"])
    return {
        "available": True,
        "note": "an episode with several failure types counts for each",
        "per_type": dict(sorted(per.items())),
    }


def _false_alarms(eps: list[dict], thr: float) -> dict:
    def rate(group: list[dict]) -> dict:
        alarms = int(sum(e["score"] >= thr for e in group))
        return {"n": len(group), "alarms": alarms, "rate": _rate(alarms, len(group))}

    succ = [e for e in eps if e["label"] == 0]
    if not succ:
        return _skipped("no success episode was scored")
    out = {"available": True, "successes": rate(succ)}
    if any(e["near_miss"] is not None for e in succ):
        near = [e for e in succ if e["near_miss"]]
        out["near_misses"] = (
            rate(near) if near else _skipped("no near miss (injected but succeeded) among the successes")
        )
        out["clean_successes"] = rate([e for e in succ if not e["near_miss"]])
    else:
        out["near_misses"] = _skipped("the data does not record near misses (real FAILURE data has no injections)")
    return out


def _online(eps: list[dict], config: EvalConfig, partial: bool) -> dict:
    if not config.online_steps:
        return _skipped("online detection was not requested (online_steps = 0)")
    if not eps:
        return _skipped("no episode was scored")
    thr, fr = config.threshold, fractions(config.online_steps)
    labels = np.array([e["label"] for e in eps])
    scores = np.array([e["online"] for e in eps], dtype=np.float64)  # episodes x steps x samplings
    correct = (scores >= thr) == labels[:, None, None]
    per_sampling = correct.mean(axis=0)  # steps x samplings
    out = {
        "available": True,
        "fractions": fr.tolist(),
        "samplings": int(scores.shape[2]),
        "calls": "predict_partial" if partial else "predict on the truncated observation (no predict_partial)",
        "accuracy": correct.mean(axis=(0, 2)).tolist(),
        "accuracy_std": per_sampling.std(axis=1).tolist(),
        "mean_score_failures": scores[labels == 1].mean(axis=(0, 2)).tolist() if (labels == 1).any() else None,
        "mean_score_successes": scores[labels == 0].mean(axis=(0, 2)).tolist() if (labels == 0).any() else None,
    }
    known = [i for i, e in enumerate(eps) if e["label"] == 0 or e["onset"] is not None]
    if any(e["label"] == 1 and e["onset"] is not None for e in eps):
        times = np.array([eps[i]["online_times"] for i in known])
        so_far = np.array(
            [[eps[i]["label"] == 1 and eps[i]["onset"] <= t for t in row] for i, row in zip(known, times, strict=True)]
        )
        out["accuracy_so_far"] = ((scores[known] >= thr) == so_far[:, :, None]).mean(axis=(0, 2)).tolist()
        out["accuracy_so_far_note"] = (
            "target: the failure had happened by then (label 1 and onset <= t); "
            f"{len(known)} episodes with a known onset or a success"
        )
    else:
        out["accuracy_so_far"] = None
        out["accuracy_so_far_note"] = "no recorded onsets: only the episode label is a target"
    return out


def _delay(eps: list[dict], config: EvalConfig) -> dict:
    if not config.online_steps:
        return _skipped("online detection was not requested (online_steps = 0), and the delay is measured on it")
    fails = [e for e in eps if e["label"] == 1]
    if not fails:
        return _skipped("no failure episode was scored")
    timed = [e for e in fails if e["onset"] is not None]
    if not timed:
        return _skipped(
            f"none of the {len(fails)} failure episodes has a recorded onset time "
            "(real FAILURE annotations without a start column): there is nothing to measure a delay from"
        )
    rows = []
    for e in timed:
        mean = np.mean(np.asarray(e["online"], dtype=np.float64), axis=1)
        d = detection_delay(e["online_times"], mean, e["onset"], config.threshold)
        rows.append({"episode": e["episode"], "onset": e["onset"], **d})
    delays = [r["delay"] for r in rows if r["detected"]]
    steps = [np.diff(e["online_times"]).mean() if len(e["online_times"]) > 1 else 0.0 for e in timed]
    return {
        "available": True,
        "n_failures": len(fails),
        "n_with_onset": len(timed),
        "detected": len(delays),
        "missed": len(timed) - len(delays),
        "early_alarms": int(sum(r["early_alarm"] for r in rows)),
        "delay_s": _stats(delays),
        "resolution_s": float(np.mean(steps)),
        "note": "delay = first grid time at/after the onset with mean score >= threshold, minus the onset; "
        "early alarm = mean score >= threshold at a grid time before the onset",
        "episodes": rows,
    }


def _magnitude(injection: dict) -> Optional[dict]:
    """The recorded physical magnitude ``{"param", "unit", "value"}`` of an injection (flat or under "magnitude")."""
    m = injection.get("magnitude") if isinstance(injection.get("magnitude"), dict) else injection
    if not isinstance(m.get("value"), (int, float)) or isinstance(m.get("value"), bool):
        return None
    return {"param": str(m.get("param", "magnitude")), "unit": str(m.get("unit", "")), "value": float(m["value"])}


def _stress(eps: list[dict], config: EvalConfig) -> dict:
    injected = [e for e in eps if e["injection"]]
    if not injected:
        return _skipped("no episode records an injected failure (real data, or generated with failure rate 0)")
    thr, groups = config.threshold, []
    by: dict[tuple[str, str], list[dict]] = {}
    for e in injected:
        by.setdefault((e["task"], e["injection"]["mode"]), []).append(e)
    for (task, mode), group in sorted(by.items()):
        mags = [_magnitude(e["injection"]) for e in group]
        has_mag = all(m is not None for m in mags)
        values = np.array(
            [m["value"] if has_mag else e["injection"]["severity"] for m, e in zip(mags, group, strict=True)],
            dtype=np.float64,
        )
        lo, hi = float(values.min()), float(values.max())
        n_bins = 1 if hi == lo else config.stress_bins
        edges = np.linspace(lo, hi, n_bins + 1)
        which = np.clip(np.searchsorted(edges, values, side="right") - 1, 0, n_bins - 1)
        bins = []
        for b in range(n_bins):
            members = [e for e, w in zip(group, which, strict=True) if w == b]
            failed = [e for e in members if e["label"] == 1]
            detected = sum(e["score"] >= thr for e in failed)
            sev = [e["injection"]["severity"] for e in members]
            bins.append(
                {
                    "lo": float(edges[b]),
                    "hi": float(edges[b + 1]),
                    "n": len(members),
                    "failed": len(failed),
                    "detected": int(detected),
                    "recall": _rate(detected, len(failed)),
                    "failure_share": _rate(len(failed), len(members)),
                    "severity_min": min(sev) if sev else None,
                    "severity_max": max(sev) if sev else None,
                }
            )
        groups.append(
            {
                "task": task,
                "mode": mode,
                "param": mags[0]["param"] if has_mag else "severity",
                "unit": mags[0]["unit"] if has_mag else "",
                "n": len(group),
                "bins": bins,
            }
        )
    return {
        "available": True,
        "note": "recall = share of the bin's failed episodes detected; failure_share = share "
        "of the bin's injected episodes that failed (the rest are near misses)",
        "groups": groups,
    }


def _faults(eps: list[dict], config: EvalConfig, clean_f1: Optional[float]) -> dict:
    if not config.faults:
        return _skipped("no sensor fault was requested (--faults none)")
    if not eps:
        return _skipped("no episode was scored")
    from ..metrics import metrics_report

    y = [e["label"] for e in eps]
    tasks = [e["task"] for e in eps]
    per = {}
    for fault in config.faults:
        m = metrics_report(y, [e["faults"][fault] for e in eps], tasks=tasks, threshold=config.threshold)
        f1 = m["overall"]["f1"]
        per[fault] = {
            "f1": f1,
            "delta_f1": None if clean_f1 is None else f1 - clean_f1,
            "accuracy": m["overall"]["accuracy"],
            "auroc": m["overall"]["auroc"],
            "metrics": m,
        }
    return {"available": True, "clean_f1": clean_f1, "config": config.fault_config.to_dict(), "per_fault": per}


def _twins(eps: list[dict]) -> dict:
    by_key = {e["episode"]: e for e in eps}
    linked = [e for e in eps if e["twin"] is not None and e["injection"]]
    if not linked:
        return _skipped("no twin pairs in the scored episodes (generate with --twins)")
    pairs, excluded = [], {"injected_succeeded": 0, "twin_failed": 0, "twin_not_scored": 0}
    for e in linked:
        other = by_key.get(f"{e['task']}/{e['twin']}")
        if other is None:
            excluded["twin_not_scored"] += 1
        elif e["label"] != 1:
            excluded["injected_succeeded"] += 1
        elif other["label"] != 0:
            excluded["twin_failed"] += 1
        else:
            pairs.append(
                {
                    "injected": e["episode"],
                    "clean": other["episode"],
                    "injected_score": e["score"],
                    "clean_score": other["score"],
                    "correct": e["score"] > other["score"],
                    "tie": e["score"] == other["score"],
                }
            )
    if not pairs:
        return {
            **_skipped("no twin pair whose injected episode failed and whose clean twin succeeded"),
            "excluded": excluded,
        }
    correct = sum(p["correct"] for p in pairs)
    return {
        "available": True,
        "pairs": len(pairs),
        "correct": int(correct),
        "ties": int(sum(p["tie"] for p in pairs)),
        "share_correct": correct / len(pairs),
        "excluded": excluded,
        "pair_scores": pairs,
    }


def _data_identity(index, root: Path, annotations=None) -> dict:
    """Where the data is and a digest of its labels and episode list (not the frames: they are large)."""
    from ..data import layout as L
    from ..data.annotations import released_annotation_path

    h = hashlib.sha256()
    tasks = sorted({r.task for r in index.records})
    for task in tasks:
        p = L.annotation_path(root, task) if annotations is None else released_annotation_path(annotations, task)
        h.update(task.encode() + b"\0" + (p.read_bytes() if p.is_file() else b""))
    ep = root / L.EPISODES_FILE
    if ep.is_file():
        h.update(ep.read_bytes())
    info = index.info or {}
    return {
        "root": str(root.resolve()),
        "generated": index.generated,
        "generator_version": info.get("generator_version"),
        "generate_config": info.get("config"),
        "tasks": tasks,
        "digest": h.hexdigest(),
        "digest_covers": "annotation files and episodes.jsonl",
    }


# ---- the bench ---------------------------------------------------------------------------------


def evaluate(
    detector,
    data,
    config: Optional[EvalConfig] = None,
    device: str = "cpu",
    progress: bool = False,
    annotations=None,
    on_error: Optional[Callable[[str], None]] = None,
    identity: Optional[dict] = None,
) -> dict:
    """The report of ``detector`` on the dataset ``data`` (a FAILURE-layout folder), as a JSON-ready dict.

    ``detector``: a detector object or a spec for :func:`~fino_sim.eval.protocol.load_detector`
    (``identity`` then describes an already loaded object). ``on_error(message)`` is called for each
    episode that failed (a detector error or an unreadable bag); the report lists them under ``failed``.
    """
    from .. import __version__
    from ..data.episodes import index_episodes, load_record
    from ..data.reader import DatasetError
    from ..metrics import metrics_report

    config = config or EvalConfig()
    t_start = time.perf_counter()
    if identity is None:
        detector, identity = load_detector(detector, device=device)
    name = identity.get("name") or detector_name(detector)
    root = Path(data)
    index = index_episodes(root, tasks=config.tasks, split=config.split, annotations=annotations)
    if not index.records:
        raise ValueError(
            f"{root}: no episode to evaluate (split {config.split!r}, tasks {config.tasks!r}); "
            f"{len(index.skipped)} bag(s) skipped" + (f", e.g. {index.skipped[0][2]}" if index.skipped else "")
        )
    refs = []
    if config.references:
        from .reference import AlwaysFailure, AudioEnergy

        refs = [r for r in (AlwaysFailure(), AudioEnergy()) if r.name != name]
    episodes, failed, ref_scores = [], [], {r.name: {} for r in refs}
    ref_failed: dict[str, list] = {r.name: [] for r in refs}
    from tqdm import tqdm

    bar = tqdm(index.records, desc="eval", unit="ep", disable=not progress, dynamic_ncols=True)
    for rec in bar:
        key = f"{rec.task}/{rec.bag}"
        try:
            obs, truth = load_record(root, rec, index.generated)
        except DatasetError as e:
            failed.append({"episode": key, "stage": "load", "error": str(e)})
            if on_error:
                on_error(f"episode {key}: could not be read: {e}")
            continue
        try:
            scored = score_episode(detector, obs, truth, config, name)
        except DetectorError as e:
            failed.append({"episode": key, "stage": "detector", "error": str(e)})
            if on_error:
                on_error(str(e))
            continue
        for r in refs:
            try:
                ref_scores[r.name][key] = _call(r.predict, f"episode {key}: {r.name}.predict", obs)[0]
            except DetectorError as e:
                ref_failed[r.name].append({"episode": key, "error": str(e)})
        episodes.append(
            {
                "episode": key,
                "task": truth.task,
                "bag": truth.bag,
                "label": truth.label,
                "failure_types": None if truth.failure_types is None else list(truth.failure_types),
                "onset": truth.onset,
                "injection": truth.injection,
                "twin": truth.twin,
                "near_miss": truth.near_miss,
                "seed": truth.seed,
                "split": truth.split,
                **scored,
            }
        )
    bar.close()

    thr = config.threshold
    y = [e["label"] for e in episodes]
    tasks = [e["task"] for e in episodes]
    metrics = metrics_report(y, [e["score"] for e in episodes], tasks=tasks, threshold=thr) if episodes else None
    references = {}
    for r in refs:
        keys = [e for e in episodes if e["episode"] in ref_scores[r.name]]
        references[r.name] = {
            "params": r.params(),
            "n": len(keys),
            "failed": ref_failed[r.name],
            "metrics": metrics_report(
                [e["label"] for e in keys],
                [ref_scores[r.name][e["episode"]] for e in keys],
                tasks=[e["task"] for e in keys],
                threshold=thr,
            )
            if keys
            else None,
        }
    for e in episodes:
        e["reference_scores"] = {r: ref_scores[r].get(e["episode"]) for r in ref_scores}
    clean_f1 = None if metrics is None else metrics["overall"]["f1"]
    report = {
        "schema": REPORT_SCHEMA,
        "fino_sim_version": __version__,
        "detector": identity,
        "data": {
            **_data_identity(index, root, annotations),
            "episodes_indexed": len(index.records),
            "skipped": [{"episode": f"{t}/{b}", "reason": why} for t, b, why in index.skipped],
        },
        "config": config.to_dict(),
        "seeds": {
            "eval_seed": config.seed,
            "online_rng": "numpy default_rng([seed, crc32(task/bag), 0, step, sampling])",
            "fault_rng": "numpy default_rng([seed, crc32(task/bag), 1, fault index])",
        },
        "counts": _counts(episodes, failed),
        "failed": failed,
        "metrics": metrics,
        "references": references,
        "failure_types": _failure_types(episodes, thr) if episodes else _skipped("no episode was scored"),
        "false_alarms": _false_alarms(episodes, thr) if episodes else _skipped("no episode was scored"),
        "online": _online(episodes, config, has_partial(detector)),
        "delay": _delay(episodes, config) if episodes else _skipped("no episode was scored"),
        "stress": _stress(episodes, config) if episodes else _skipped("no episode was scored"),
        "faults": _faults(episodes, config, clean_f1),
        "twins": _twins(episodes) if episodes else _skipped("no episode was scored"),
        "latency": {
            "predict_ms": _stats([1000 * e["predict_s"] for e in episodes]),
            "partial_ms": _stats([1000 * e["partial_s"] for e in episodes if "partial_s" in e]),
            "device": str(getattr(detector, "device", device)),
        },
        "episodes": episodes,
    }
    report["timing"] = {"wall_s": time.perf_counter() - t_start}
    return json.loads(dumps(report))


def _counts(episodes: list[dict], failed: list[dict]) -> dict:
    per: dict[str, dict] = {}
    for e in episodes:
        row = per.setdefault(e["task"], {"n": 0, "success": 0, "failure": 0, "near_miss": 0})
        row["n"] += 1
        row["failure" if e["label"] else "success"] += 1
        row["near_miss"] += bool(e["near_miss"])
    total = {k: sum(r[k] for r in per.values()) for k in ("n", "success", "failure", "near_miss")}
    twins = sum(1 for e in episodes if e["twin"] is not None and not e["injection"])
    return {"scored": len(episodes), "failed": len(failed), "per_task": per, "total": total, "clean_twins": twins}


