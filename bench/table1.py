"""The paper's Table I on a generated dataset: modality ablation, audio on pour, learning curve (run by hand).

    python bench/table1.py run --data data/sim --out runs/table1                 # the three experiments, FINO-Net rows
    python bench/table1.py run --data data/sim --out runs/table1 --workers 2     # two runs at a time (one per core)
    python bench/table1.py run --data data/sim --out runs/table1 --rows finonet,pretrained,vgg [--vgg-weights F]
    python bench/table1.py report --out runs/table1                               # table1.md + table1.png from the log
    python bench/table1.py wrong --out runs/table1 --model FINO-Net-RGB-D-A       # the test episodes it gets wrong
    python bench/table1.py steptime --config small                                # ms per training step per variant

Experiments (``--experiments``, default all three):

1. ``ablation``: every row of ``--rows`` (``finonet``: FINO-Net-RGB, -D, -A, -RGB-D, -RGB-D-A; ``pretrained``: the
   FINO-Net-F rows; ``vgg``: the VGG16 + LSTM baselines) trained once per ``--seeds`` seed; weighted precision,
   recall and F1 on the test split, overall and per task, mean and sample standard deviation over the seeds,
   beside the majority class and the audio-energy reference detector (``fino_sim.eval.reference``) on the same
   test episodes;
2. ``pour``: the ``audio`` model's F1 on pour, and on pour's spill and success episodes alone (the other pour
   failures left out), beside the same for the audio-energy detector and the other tasks;
3. ``curve``: FINO-Net-RGB-D-A trained on ``--n-train`` episodes (e.g. 100, 250, 500, all) of the train split,
   each a subset drawn with the run's seed (nested: a smaller subset lies in a larger one); val and test are whole.

Beside them the report gives each row's best epoch scored on its own training split in eval mode (does it fit?)
and its best epochs, and FINO-Net-RGB-D-A's and audio-energy's recall per task and failure type (which failures
are hard, and which a trivial cue gives away).

Every run is ``fino_sim.detector.train.run``: the epoch is chosen on the validation split only (best val F1),
and the test split is scored once with that epoch's model. Each finished (variant, modalities, seed, n_train)
run appends one JSON line to ``<out>/table1.jsonl``; a rerun skips the runs it finds there and resumes a run
that was stopped (its ``last.pt`` under ``<out>/runs/``). The log's first line holds the settings that change
results (data, config, epochs, ...); a rerun with other settings is refused, naming them. Without
``--vgg-weights`` the pretrained and vgg rows start from random VGG16 weights, and the table says so.
"""
from __future__ import annotations

import argparse
import functools
import json
import math
import os
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np

from fino_sim.data.reader import _bag_key
from fino_sim.jobs import LocalBackend

TASK_ORDER = ("push", "place", "pour", "put_in", "put_on")
EXPERIMENTS = ("ablation", "pour", "curve")
#: FINO-Net's Table I rows (the other variants' rows are fino_sim.detector.model.VARIANT_MODALITIES)
FINONET_MODALITIES = (("rgb",), ("depth",), ("audio",), ("rgb", "depth"), ("rgb", "depth", "audio"))
CURVE_MODALITIES = ("rgb", "depth", "audio")
POUR_MODALITIES = ("audio",)
LOG = "table1.jsonl"
#: settings that change what a run computes: a log written with others is not resumed
RESULT_SETTINGS = ("data", "config", "epochs", "patience", "tasks", "batch_size", "lr", "vgg_weights")
METRIC_KEYS = ("n", "precision", "recall", "f1", "accuracy", "auroc")
#: the model whose recall per failure type the report lists beside audio-energy's
BY_TYPE_MODEL = "FINO-Net-RGB-D-A"


@dataclass
class Table1Config:
    """What :func:`run_table1` trains. ``config``: a FinoNetConfig or its name; ``image_size`` / ``frames``
    (n_first, n_last) override its sizes (the VGG rows cost ~ image_size^2 x frames on a CPU). ``n_train``: training
    subset sizes for the curve, None = the whole train split."""

    data: str
    out: str
    config: Any = "small"
    image_size: Optional[int] = None
    frames: Optional[tuple[int, int]] = None
    seeds: tuple[int, ...] = (0, 1, 2)
    epochs: int = 60                    # the recipe sweep's cap and patience (docs/detector.md)
    patience: int = 15
    rows: tuple[str, ...] = ("finonet",)
    experiments: tuple[str, ...] = EXPERIMENTS
    finonet_modalities: tuple[tuple[str, ...], ...] = FINONET_MODALITIES
    n_train: tuple[Optional[int], ...] = (100, 250, 500, None)
    curve_modalities: tuple[str, ...] = CURVE_MODALITIES
    pour_modalities: tuple[str, ...] = POUR_MODALITIES
    vgg_weights: Optional[str] = None
    tasks: Any = "all"
    batch_size: Optional[int] = None
    lr: Optional[float] = None
    threads: int = 1
    workers: int = 1
    progress: bool = False

    def __post_init__(self):
        from fino_sim.detector.model import VARIANTS, canonical_modalities

        self.seeds = tuple(self.seeds)
        self.rows = tuple(self.rows)
        self.experiments = tuple(self.experiments)
        self.n_train = tuple(self.n_train)
        if not self.seeds or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in self.seeds):
            raise ValueError(f"seeds must be non-negative integers, got {self.seeds!r}")
        for name, value, valid in (("rows", self.rows, VARIANTS), ("experiments", self.experiments, EXPERIMENTS)):
            bad = [v for v in value if v not in valid]
            if bad or not value:
                raise ValueError(f"{name} must be a non-empty list of {', '.join(valid)}, got {value!r}")
        for n in self.n_train:
            if n is not None and (isinstance(n, bool) or not isinstance(n, int) or n < 1):
                raise ValueError(f"n_train entries must be positive integers or None (all), got {n!r}")
        for name in ("epochs", "patience", "threads", "workers"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        self.finonet_modalities = tuple(canonical_modalities(m) for m in self.finonet_modalities)
        self.curve_modalities = canonical_modalities(self.curve_modalities)
        self.pour_modalities = canonical_modalities(self.pour_modalities)
        if self.vgg_weights is not None:
            self.vgg_weights = str(self.vgg_weights)
        self.model_config()                     # raises on a bad config name or size

    def model_config(self):
        """The FinoNetConfig every run uses (variant finonet; each run sets its own)."""
        from fino_sim.detector import FinoNetConfig

        cfg = self.config if isinstance(self.config, FinoNetConfig) else FinoNetConfig.named(self.config)
        if self.image_size is not None:
            cfg = replace(cfg, image_size=int(self.image_size))
        if self.frames is not None:
            first, last = self.frames
            cfg = replace(cfg, n_first=int(first), n_last=int(last))
        return replace(cfg, variant="finonet")

    def settings(self) -> dict:
        """The result-changing settings recorded on the log's first line (as JSON reads them back)."""
        d = {"kind": "settings", "data": str(Path(self.data).resolve()), "config": self.model_config().to_dict(),
             "epochs": self.epochs, "patience": self.patience,
             "tasks": self.tasks if isinstance(self.tasks, str) else list(self.tasks),
             "batch_size": self.batch_size, "lr": self.lr, "vgg_weights": self.vgg_weights}
        return json.loads(json.dumps(d))


@dataclass(frozen=True)
class RunKey:
    """One training run: the log skips a key it already holds."""

    variant: str
    modalities: tuple[str, ...]
    seed: int
    n_train: Optional[int] = None

    def as_dict(self) -> dict:
        return {"variant": self.variant, "modalities": list(self.modalities), "seed": self.seed,
                "n_train": self.n_train}

    @classmethod
    def from_dict(cls, d: dict) -> "RunKey":
        return cls(d["variant"], tuple(d["modalities"]), int(d["seed"]), d.get("n_train"))

    @property
    def dirname(self) -> str:
        return f"{self.variant}-{'+'.join(self.modalities)}-s{self.seed}-n{self.n_train or 'all'}"


# ---- the plan ------------------------------------------------------------------------------------

def _row_modalities(variant: str, finonet=FINONET_MODALITIES) -> tuple[tuple[str, ...], ...]:
    """The modality sets of a variant's Table I rows (``finonet``: the given ones)."""
    from fino_sim.detector.model import VARIANT_MODALITIES

    return tuple(finonet) if variant == "finonet" else VARIANT_MODALITIES[variant]


def plan(cfg: Table1Config, train_size: int) -> list[RunKey]:
    """Every run the experiments need, in order, without repeats. A subset size at or above the train split's
    ``train_size`` is the whole split (n_train None): the same run as the ablation's."""
    keys: list[RunKey] = []
    if "ablation" in cfg.experiments:
        keys += [RunKey(v, m, s) for v in cfg.rows for m in _row_modalities(v, cfg.finonet_modalities)
                 for s in cfg.seeds]
    if "pour" in cfg.experiments:
        keys += [RunKey("finonet", cfg.pour_modalities, s) for s in cfg.seeds]
    if "curve" in cfg.experiments:
        sizes = sorted({n if n is not None and n < train_size else None for n in cfg.n_train},
                       key=lambda n: math.inf if n is None else n)
        keys += [RunKey("finonet", cfg.curve_modalities, s, n) for n in sizes for s in cfg.seeds]
    return list(dict.fromkeys(keys))


# ---- the log -------------------------------------------------------------------------------------

def read_log(path: Path) -> list[dict]:
    """The log's lines; a last line cut short by a crash (no newline) is dropped from the file."""
    if not path.exists():
        return []
    text = path.read_text()
    if text and not text.endswith("\n"):
        text = text[:text.rfind("\n") + 1]
        path.write_text(text)
    out = []
    for n, line in enumerate(text.splitlines(), 1):
        if line.strip():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError as e:
                raise ValueError(f"{path} line {n} is not JSON ({e}); expected one JSON object per line") from None
    return out


def append_log(path: Path, entry: dict) -> None:
    """One JSON line, written in one call and fsynced, so a crash leaves whole lines only (see :func:`read_log`)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        f.write(json.dumps(entry) + "\n")
        f.flush()
        os.fsync(f.fileno())


def _check_settings(path: Path, lines: list[dict], settings: dict) -> None:
    old = next((e for e in lines if e.get("kind") == "settings"), None)
    if old is None:
        return
    diffs = [f"{k}: {old.get(k)!r} in the log, {settings.get(k)!r} now" for k in RESULT_SETTINGS
             if old.get(k) != settings.get(k)]
    if diffs:
        raise ValueError(f"{path} was written with other settings ({'; '.join(diffs)}); use another --out or the "
                         f"same settings")


# ---- scoring -------------------------------------------------------------------------------------

def _pick(m: dict) -> dict:
    return {k: m.get(k) for k in METRIC_KEYS}


def test_types(data, tasks="all") -> dict[tuple[str, str], tuple[str, ...]]:
    """(task, bag) -> failure types of each test-split episode (empty for successes and real data)."""
    from fino_sim.data.episodes import index_episodes

    index = index_episodes(data, tasks=tasks, split="test")
    return {(r.task, str(r.bag)): tuple((r.meta or {}).get("failure_types") or ()) for r in index.records}


def pour_subsets(preds: Sequence[dict], types: dict, threshold: float = 0.5) -> Optional[dict]:
    """Metrics on pour's test episodes, and on its spill and success episodes alone (other pour failures left
    out): weighted F1 there, the share of spills caught and of successes called failures."""
    from fino_sim.metrics import classification_metrics

    pour = [p for p in preds if p["task"] == "pour"]
    if not pour:
        return None
    def metrics(items):
        return _pick(classification_metrics([p["label"] for p in items], [p["score"] for p in items], threshold))
    spill = [p for p in pour if p["label"] == 1 and "spill" in types.get(("pour", str(p["bag"])), ())]
    success = [p for p in pour if p["label"] == 0]
    out = {"pour": metrics(pour), "n_spill": len(spill), "n_success": len(success),
           "n_other_failure": len(pour) - len(spill) - len(success)}
    out["spill_vs_success"] = metrics(spill + success) if spill and success else None
    out["spill_recall"] = float(np.mean([p["score"] >= threshold for p in spill])) if spill else None
    out["success_false_alarm"] = float(np.mean([p["score"] >= threshold for p in success])) if success else None
    return out


def type_recall(preds: Sequence[dict], types: dict, threshold: float = 0.5) -> dict:
    """Per task: for each failure type, how many test failures carry it and the share called failures
    (``recall``); for ``success``, how many successes and the share called failures (``false_alarm``). A failure
    with two types counts for both; one without a recorded type counts as ``unknown``."""
    out: dict[str, dict[str, dict]] = {}
    for p in preds:
        hit = float(p["score"] >= threshold)
        names = ("success",) if not p["label"] else (types.get((p["task"], str(p["bag"]))) or ("unknown",))
        for name in names:
            d = out.setdefault(p["task"], {}).setdefault(name, {"n": 0, "called": 0.0})
            d["n"] += 1
            d["called"] += hit
    for task in out.values():
        for name, d in task.items():
            d["false_alarm" if name == "success" else "recall"] = d.pop("called") / d["n"]
    return out


def summarize(res: dict, types: dict) -> dict:
    """The figures the tables need from one run's metrics.json: test metrics beside the majority class, the
    best epoch's eval-mode training-split F1 (``train``: does it fit?), pour's subsets and recall per failure
    type."""
    t = res["test"]
    fit = (res.get("train") or {}).get("overall")
    return {"overall": _pick(t["overall"]), "per_task": {k: _pick(v) for k, v in t["per_task"].items()},
            "majority": {"overall": _pick(t["overall"]["majority"]),
                         "per_task": {k: _pick(v["majority"]) for k, v in t["per_task"].items()}},
            "train": _pick(fit) if fit else None, "best_at_cap": res.get("best_at_cap"),
            "pour": pour_subsets(res["test_predictions"], types),
            "by_type": type_recall(res["test_predictions"], types)}


def step_times(run_dir: Path, train_n: int, batch_size: int) -> dict:
    """ms per optimizer step over a run's epochs, from its train_log.jsonl: ``compute`` (forward, backward, step)
    and ``wall`` (with the data loading)."""
    path = run_dir / "train_log.jsonl"
    log = [json.loads(x) for x in path.read_text().splitlines() if x.strip()] if path.exists() else []
    steps = len(log) * math.ceil(train_n / batch_size)
    if not steps:
        return {"compute_ms": None, "wall_ms": None}
    return {"compute_ms": round(1000 * sum(e["compute_s"] for e in log) / steps, 2),
            "wall_ms": round(1000 * sum(e["train_s"] for e in log) / steps, 2)}


def reference_entry(data, tasks, types: dict) -> dict:
    """The audio-energy reference detector on the test split's episodes (those with a WAV), as a log line."""
    from types import SimpleNamespace

    from fino_sim.data import layout as L
    from fino_sim.data.episodes import INT16_SCALE, index_episodes
    from fino_sim.data.preprocess import PreprocessConfig
    from fino_sim.data.reader import read_audio
    from fino_sim.eval.reference import AudioEnergy
    from fino_sim.metrics import metrics_report

    det, pre = AudioEnergy(), PreprocessConfig()
    preds = []
    for rec in index_episodes(data, tasks=tasks, split="test").records:
        wav = Path(rec.audio) if rec.audio is not None else L.audio_path(data, rec.task, rec.bag)
        if not wav.exists():
            continue
        # the waveform as the eval harness hands it to a detector (fino_sim.data.episodes.load_record)
        obs = SimpleNamespace(audio=read_audio(wav, pre).astype(np.float32) / np.float32(INT16_SCALE),
                              sample_rate=pre.sample_rate)
        preds.append({"task": rec.task, "bag": str(rec.bag), "label": int(rec.label), "score": det.predict(obs)})
    if not preds:
        return {"kind": "reference", "detector": det.name, "params": det.params(), "n": 0, "test": None}
    rep = metrics_report([p["label"] for p in preds], [p["score"] for p in preds], [p["task"] for p in preds])
    test = {"overall": _pick(rep["overall"]), "per_task": {k: _pick(v) for k, v in rep["per_task"].items()},
            "pour": pour_subsets(preds, types), "by_type": type_recall(preds, types)}
    return {"kind": "reference", "detector": det.name, "params": det.params(), "n": len(preds), "test": test}


# ---- running -------------------------------------------------------------------------------------

def _train_size(cfg: Table1Config) -> int:
    from fino_sim.data.reader import FailureDataset

    return len(FailureDataset(cfg.data, tasks=cfg.tasks, modalities=("rgb", "depth", "audio"), split="train"))


def train_one(cfg: Table1Config, key: RunKey, types: dict, log=None) -> dict:
    """Train (or resume, or read back) one run; returns its log line (``types``: :func:`test_types`)."""
    from fino_sim.detector.train import TrainOptions, run

    run_dir = Path(cfg.out) / "runs" / key.dirname
    opts = TrainOptions(data=cfg.data, out=str(run_dir), modalities=key.modalities, config=cfg.model_config(),
                        variant=key.variant, vgg_weights=cfg.vgg_weights if key.variant != "finonet" else None,
                        tasks=cfg.tasks, epochs=cfg.epochs, patience=cfg.patience, batch_size=cfg.batch_size,
                        lr=cfg.lr, seed=key.seed, resume=True, progress=cfg.progress, threads=cfg.threads,
                        train_episodes=key.n_train)
    t0 = time.perf_counter()
    res = run(opts, log=log)
    return {"kind": "run", "key": key.as_dict(), "model_name": res["model_name"], "vgg_weights": res["vgg_weights"],
            "train_n": res["splits"]["train"]["n"], "val_f1": res["val"]["overall"]["f1"],
            "best_epoch": res["best_epoch"], "epochs_run": res["epochs_run"],
            "step": step_times(run_dir, res["splits"]["train"]["n"], res["batch_size"]),
            "wall_s": round(time.perf_counter() - t0, 2), "run_dir": str(run_dir), **summarize(res, types)}


def run_table1(cfg: Table1Config, log=None) -> dict:
    """Run every missing run of the plan, then write the table and the plot; returns :func:`build_report`'s dict."""
    log = log or sys.stderr
    out = Path(cfg.out)
    path = out / LOG
    lines = read_log(path)
    settings = cfg.settings()
    _check_settings(path, lines, settings)
    if not any(e.get("kind") == "settings" for e in lines):
        append_log(path, settings)
    types = test_types(cfg.data, cfg.tasks)
    if not any(e.get("kind") == "reference" for e in read_log(path)):
        append_log(path, reference_entry(cfg.data, cfg.tasks, types))
    done = {RunKey.from_dict(e["key"]) for e in read_log(path) if e.get("kind") == "run"}
    train_n = _train_size(cfg)
    keys = plan(cfg, train_n)
    todo = [k for k in keys if k not in done]
    print(f"table1: {len(keys)} runs, {len(keys) - len(todo)} already in {path}, {len(todo)} to train"
          + (f" on {cfg.workers} workers" if cfg.workers > 1 and len(todo) > 1 else ""), file=log)
    if cfg.workers > 1:
        # the costliest runs first, so that the cheap ones (audio only, small subsets) fill the last gaps
        todo.sort(key=lambda k: -(k.n_train or train_n) * (0.2 if k.modalities == ("audio",) else 1.0))
    finished = []

    def on_result(_i: int, entry: dict) -> None:
        append_log(path, entry)
        finished.append(entry)
        print(f"[{len(finished)}/{len(todo)}] {entry['model_name']} seed {entry['key']['seed']} n_train "
              f"{entry['train_n']}: test F1 {entry['overall']['f1']:.3f} (val {entry['val_f1']:.3f}), "
              f"{entry['wall_s']:.0f} s", file=log, flush=True)

    # each worker keeps its process-wide MFCC cache (fino_sim.data.cache) for all the runs it trains
    LocalBackend(workers=cfg.workers).run(todo, functools.partial(_train_job, cfg, types), on_result)
    return write_report(out, keys)


def _train_job(cfg: Table1Config, types: dict, key: RunKey) -> dict:
    """One run as a job of fino_sim.jobs (module-level, so that a spawned worker can unpickle it)."""
    return train_one(cfg, key, types, log=sys.stderr)


# ---- the report ----------------------------------------------------------------------------------

def _ms(values: Sequence[Optional[float]]) -> tuple[Optional[float], Optional[float], int]:
    v = [x for x in values if x is not None]
    if not v:
        return None, None, 0
    return float(np.mean(v)), float(np.std(v, ddof=1)) if len(v) > 1 else None, len(v)


def _fmt(values: Sequence[Optional[float]]) -> str:
    """Percent, mean ± sample std (ddof 1) over the values; '-' when there are none."""
    m, s, _n = _ms(values)
    if m is None:
        return "-"
    return f"{100 * m:.1f}" + ("" if s is None else f" ± {100 * s:.1f}")


def _tasks(entries: list[dict]) -> list[str]:
    found = {t for e in entries for t in e["per_task"]}
    return [t for t in TASK_ORDER if t in found] + sorted(found - set(TASK_ORDER))


def _run_order(entry: dict) -> tuple:
    """Variant, then the modality rows in Table I's order, then seed and training-set size."""
    from fino_sim.detector.model import VARIANTS

    k = entry["key"]
    mods = tuple(k["modalities"])
    row = FINONET_MODALITIES.index(mods) if mods in FINONET_MODALITIES else len(FINONET_MODALITIES)
    variant = VARIANTS.index(k["variant"]) if k["variant"] in VARIANTS else len(VARIANTS)
    return variant, row, mods, k["seed"], math.inf if k["n_train"] is None else k["n_train"]


def build_report(lines: list[dict], keys: Optional[Sequence[RunKey]] = None) -> dict:
    """Group the log's runs (those of ``keys``, or all) into the three experiments' rows."""
    runs = [e for e in lines if e.get("kind") == "run"]
    if keys is not None:
        wanted = set(keys)
        runs = [e for e in runs if RunKey.from_dict(e["key"]) in wanted]
    settings = next((e for e in lines if e.get("kind") == "settings"), {})
    reference = next((e for e in lines if e.get("kind") == "reference"), None)
    runs.sort(key=_run_order)                # the table's row order, whatever order the runs finished in
    full = [e for e in runs if e["key"]["n_train"] is None]
    rows: dict[str, list[dict]] = {}
    for e in full:
        rows.setdefault(e["model_name"], []).append(e)
    # the curve: the subset runs, and the whole-split runs of the same model
    subset_models = {(e["key"]["variant"], tuple(e["key"]["modalities"])) for e in runs if e["key"]["n_train"]}
    curve: dict[Optional[int], list[dict]] = {}
    for e in runs:
        if (e["key"]["variant"], tuple(e["key"]["modalities"])) in subset_models:
            curve.setdefault(e["key"]["n_train"], []).append(e)
    return {"settings": settings, "reference": reference, "rows": rows, "curve": curve, "tasks": _tasks(runs)}


def _row(name: str, entries: list[dict], tasks: list[str], n: Optional[str] = None) -> str:
    """A table row; ``n``: the seeds column (default: the number of runs; '-' for a reference detector). The
    training-split F1 and the best epochs are the runs' ('-' for a reference or a run logged without them)."""
    runs = n is None
    fit = _fmt([(e.get("train") or {}).get("f1") for e in entries]) if runs else "-"
    best = ", ".join(f"{e['best_epoch']}/{e['epochs_run']}" for e in entries) if runs else "-"
    cells = [fit] + [_fmt([e["overall"][k] for e in entries]) for k in ("precision", "recall", "f1")]
    cells += [_fmt([e["per_task"].get(t, {}).get("f1") for e in entries]) for t in tasks] + [best]
    return f"| {name} | {len(entries) if n is None else n} | " + " | ".join(cells) + " |"


def _type_rows(rep: dict, model: str) -> list[str]:
    """Section 4: recall per (task, failure type) of ``model``'s whole-split runs and of audio-energy, and the
    share of successes each calls failures."""
    es = [e for e in rep["rows"].get(model, []) if e.get("by_type")]
    ref = (rep["reference"] or {}).get("test") or {}
    sources = es + ([ref] if ref.get("by_type") else [])
    if not sources:
        return []
    lines = ["", f"## 4. Recall per task and failure type: {model} vs audio-energy (test split)", "",
             "Failures with two types count under both; `success` rows are the share of successes called "
             "failures (false alarms).", "",
             f"| task | type | n | {model} ({len(es)} seeds) | audio-energy |", "|---|---|---|---|---|"]
    for task in rep["tasks"]:
        names = sorted({t for src in sources for t in src["by_type"].get(task, {})},
                       key=lambda t: (t == "success", t))
        for t in names:
            d = next(src["by_type"][task][t] for src in sources if t in src["by_type"].get(task, {}))
            key = "false_alarm" if t == "success" else "recall"
            mine = _fmt([e["by_type"].get(task, {}).get(t, {}).get(key) for e in es]) if es else "-"
            theirs = _fmt([ref["by_type"].get(task, {}).get(t, {}).get(key)]) if ref.get("by_type") else "-"
            lines.append(f"| {task} | {t} | {d['n']} | {mine} | {theirs} |")
    return lines


def _weights_note(rows: dict) -> str:
    variant_rows = [e for es in rows.values() for e in es if e["key"]["variant"] != "finonet"]
    if not variant_rows:
        return ""
    files = sorted({e["vgg_weights"] or "random VGG weights" for e in variant_rows})
    return f"FINO-Net-F and VGG rows start from: {', '.join(files)}.\n\n"


def render_markdown(rep: dict) -> str:
    """The three experiments as markdown tables (percent, mean ± std over seeds)."""
    tasks, rows, ref = rep["tasks"], rep["rows"], rep["reference"]
    s = rep["settings"]
    cfg = s.get("config", {})
    lines = ["# Table I on generated data", "",
             f"Data `{s.get('data')}`; config {cfg.get('name')} ({cfg.get('image_size')} px, "
             f"{cfg.get('n_first', 0) + cfg.get('n_last', 0)} frames); at most {s.get('epochs')} epochs, patience "
             f"{s.get('patience')}; the epoch chosen on the validation split, the test split scored once. Weighted "
             f"precision / recall / F1 in percent, mean ± sample std (ddof 1) over the seeds (n).", ""]
    lines += ["## 1. Modality ablation (test split)", ""]
    note = _weights_note(rows)
    lines += [note.rstrip("\n"), ""] if note else []
    head = ("| model | n | train F1 | precision | recall | F1 | " + " | ".join(f"F1 {t}" for t in tasks)
            + " | best epoch / run |")
    lines += [head, "|" + "---|" * (6 + len(tasks))]
    lines += [_row(name, es, tasks) for name, es in rows.items()]
    if rows:
        first = next(iter(rows.values()))[0]
        lines.append(_row("majority class", [{"overall": first["majority"]["overall"],
                                              "per_task": first["majority"]["per_task"]}], tasks, "-"))
    if ref and ref.get("test"):
        lines.append(_row(f"audio-energy ({ref['params']['threshold_dbfs']:g} dBFS)", [ref["test"]], tasks, "-"))
    lines += ["", "## 2. Audio on pour (test split)", "",
              "| model | n | F1 pour | F1 spill vs success | spills caught | false alarms on successes | "
              "spill / success / other failures |", "|---|---|---|---|---|---|---|"]
    for name, es in list(rows.items()) + ([("audio-energy", [ref["test"]])] if ref and ref.get("test") else []):
        pours = [e["pour"] for e in es if e.get("pour")]
        if not pours:
            continue
        p0 = pours[0]
        seeds = "-" if name == "audio-energy" else len(pours)
        lines.append(f"| {name} | {seeds} | {_fmt([p['pour']['f1'] for p in pours])} | "
                     f"{_fmt([(p['spill_vs_success'] or {}).get('f1') for p in pours])} | "
                     f"{_fmt([p['spill_recall'] for p in pours])} | {_fmt([p['success_false_alarm'] for p in pours])}"
                     f" | {p0['n_spill']} / {p0['n_success']} / {p0['n_other_failure']} |")
    curve_name = next(iter(rep["curve"].values()))[0]["model_name"] if rep["curve"] else "-"
    lines += ["", f"## 3. Learning curve: {curve_name} vs training episodes (subsets of the train split)", "",
              "| train episodes | n | val F1 | test F1 | ms / step (compute) |", "|---|---|---|---|---|"]
    for n in sorted(rep["curve"], key=lambda v: math.inf if v is None else v):
        es = rep["curve"][n]
        label = f"{es[0]['train_n']}" + (" (all)" if n is None else "")
        m, _s, _k = _ms([e["step"]["compute_ms"] for e in es])
        lines.append(f"| {label} | {len(es)} | {_fmt([e['val_f1'] for e in es])} | "
                     f"{_fmt([e['overall']['f1'] for e in es])} | {'-' if m is None else f'{m:.0f}'} |")
    lines += _type_rows(rep, BY_TYPE_MODEL)
    lines += ["", "## Cost per training step (this machine, from the runs' train logs)", "",
              "| model | ms / step compute | ms / step with data | epochs run |", "|---|---|---|---|"]
    for name, es in rows.items():
        c, _, _ = _ms([e["step"]["compute_ms"] for e in es])
        w, _, _ = _ms([e["step"]["wall_ms"] for e in es])
        lines.append(f"| {name} | {'-' if c is None else f'{c:.0f}'} | {'-' if w is None else f'{w:.0f}'} | "
                     f"{', '.join(str(e['epochs_run']) for e in es)} |")
    return "\n".join(lines) + "\n"


def plot(rep: dict, path: Path) -> None:
    """One PNG: F1 per model per task (left) and the learning curve (right), mean ± std over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = rep["tasks"] + ["overall"]
    fig, (a, b) = plt.subplots(1, 2, figsize=(13, 4.5), gridspec_kw={"width_ratios": [2.2, 1]})
    names = list(rep["rows"])
    width = 0.8 / max(len(names), 1)
    for i, name in enumerate(names):
        es = rep["rows"][name]
        stats = [_ms([(e["overall"] if t == "overall" else e["per_task"].get(t, {})).get("f1") for e in es])
                 for t in tasks]
        x = np.arange(len(tasks)) + (i - (len(names) - 1) / 2) * width
        a.bar(x, [m or 0 for m, _, _ in stats], width, yerr=[s or 0 for _, s, _ in stats], label=name, capsize=2)
    a.set_xticks(np.arange(len(tasks)), tasks)
    a.set_ylim(0, 1.05)
    a.set_ylabel("weighted F1 (test)")
    a.set_title("modality ablation")
    if names:
        a.legend(fontsize=7, ncol=2)
    curve = sorted(rep["curve"].items(), key=lambda kv: math.inf if kv[0] is None else kv[0])
    if curve:
        xs = [es[0]["train_n"] for _, es in curve]
        st = [_ms([e["overall"]["f1"] for e in es]) for _, es in curve]
        b.errorbar(xs, [m for m, _, _ in st], yerr=[s or 0 for _, s, _ in st], marker="o", capsize=3)
        b.set_xscale("log")
        b.set_xticks(xs, [str(x) for x in xs])
        b.minorticks_off()
    else:
        b.text(0.5, 0.5, "no learning-curve runs", ha="center", transform=b.transAxes)
    b.set_ylim(0, 1.05)
    b.set_xlabel("training episodes")
    b.set_ylabel("weighted F1 (test)")
    b.set_title(f"{curve[0][1][0]['model_name'] if curve else ''} learning curve")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(out, keys: Optional[Sequence[RunKey]] = None) -> dict:
    """table1.md and table1.png from the log in ``out`` (the runs of ``keys``, or all); returns the report dict."""
    out = Path(out)
    path = out / LOG
    lines = read_log(path)
    if not lines:
        raise ValueError(f"{path} does not exist or is empty; run `python bench/table1.py run` first")
    rep = build_report(lines, keys)
    (out / "table1.md").write_text(render_markdown(rep))
    plot(rep, out / "table1.png")
    return rep


# ---- the episodes a model gets wrong -------------------------------------------------------------

def wrong_episodes(lines: list[dict], model_name: str, types: dict, threshold: float = 0.5) -> list[dict]:
    """The test episodes that ``model_name``'s whole-split runs misclassify, most often wrong first: for each,
    how many of the runs got it wrong, its label, failure types and mean failure score. ``types``:
    :func:`test_types`. Reads each run's ``metrics.json`` (its test predictions)."""
    runs = [e for e in lines if e.get("kind") == "run" and e["model_name"] == model_name
            and e["key"]["n_train"] is None]
    if not runs:
        names = sorted({e["model_name"] for e in lines if e.get("kind") == "run"})
        raise ValueError(f"no whole-split run of {model_name!r} in the log; models there: {', '.join(names)}")
    found: dict[tuple[str, str], dict] = {}
    for e in runs:
        path = Path(e["run_dir"]) / "metrics.json"
        if not path.exists():
            raise ValueError(f"{path} does not exist: the log's run {e['key']} has no metrics.json")
        for pred in json.loads(path.read_text())["test_predictions"]:
            k = (pred["task"], str(pred["bag"]))
            d = found.setdefault(k, {"task": k[0], "bag": k[1], "label": int(pred["label"]), "scores": [],
                                     "types": list(types.get(k, ()))})
            d["scores"].append(float(pred["score"]))
    out = []
    for d in found.values():
        wrong = sum((sc >= threshold) != bool(d["label"]) for sc in d["scores"])
        if wrong:
            out.append({"task": d["task"], "bag": d["bag"], "label": d["label"], "types": d["types"],
                        "wrong": wrong, "runs": len(d["scores"]), "mean_score": float(np.mean(d["scores"]))})
    out.sort(key=lambda d: (-d["wrong"] / d["runs"], TASK_ORDER.index(d["task"]) if d["task"] in TASK_ORDER
                            else len(TASK_ORDER), d["task"], _bag_key(d["bag"])))
    return out


# ---- ms per training step, without data --------------------------------------------------------

def step_time_table(config="small", rows: Sequence[str] = ("finonet", "pretrained", "vgg"), steps: int = 3,
                    threads: int = 1, image_size: Optional[int] = None, frames=None) -> list[dict]:
    """Forward + backward + Adam step of every Table I row on random inputs of the config's batch, after one
    warm-up step: ms per step (mean of ``steps``), trainable and total parameters."""
    import torch

    from fino_sim.detector import FinoNet
    from fino_sim.detector.train import apply_freeze
    from fino_sim.detector.vgg import init_from_vgg, random_vgg16_state

    base = Table1Config(data=".", out=".", config=config, image_size=image_size, frames=frames).model_config()
    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    out = []
    vgg = random_vgg16_state(0) if set(rows) - {"finonet"} else None
    try:
        for variant in rows:
            for mods in _row_modalities(variant):
                cfg = replace(base, variant=variant)
                torch.manual_seed(0)
                model = FinoNet(cfg, mods)
                if variant != "finonet":
                    init_from_vgg(model, vgg)
                params = apply_freeze(model, "none")
                opt = torch.optim.Adam(params, lr=cfg.lr)
                g = torch.Generator().manual_seed(0)
                b, t, s = cfg.batch_size, cfg.n_frames, cfg.image_size
                x = {"rgb": torch.rand(b, t, 3, s, s, generator=g), "depth": torch.rand(b, t, 1, s, s, generator=g),
                     "audio": 100 * torch.randn(b, cfg.n_mfcc, cfg.n_windows, generator=g)}
                x = {m: x[m] for m in model.modalities}
                y = torch.arange(b) % 2
                model.train()
                times = []
                for i in range(steps + 1):
                    t0 = time.perf_counter()
                    opt.zero_grad(set_to_none=True)
                    torch.nn.functional.cross_entropy(model(**x), y).backward()
                    opt.step()
                    if i:
                        times.append(time.perf_counter() - t0)
                out.append({"model": model.variant_name, "ms_per_step": round(1000 * float(np.mean(times)), 1),
                            "trainable": sum(p.numel() for p in params),
                            "total": sum(p.numel() for p in model.parameters()), "batch": b, "frames": t,
                            "image_size": s, "threads": threads})
    finally:
        torch.set_num_threads(old)
    return out


# ---- command line -------------------------------------------------------------------------------

def _ints(text: str) -> tuple[int, ...]:
    return tuple(int(v) for v in text.split(",") if v.strip())


def _sizes(text: str) -> tuple[Optional[int], ...]:
    return tuple(None if v.strip() == "all" else int(v) for v in text.split(",") if v.strip())


def _names(text: str) -> tuple[str, ...]:
    return tuple(v.strip() for v in text.split(",") if v.strip())


def _frames(text: Optional[str]):
    if text is None:
        return None
    parts = _ints(text)
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"--frames takes N_FIRST,N_LAST, got {text!r}")
    return parts


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="train what the log lacks, then write table1.md and table1.png")
    r.add_argument("--data", required=True, help="dataset folder (fino-sim generate output)")
    r.add_argument("--out", required=True, help="folder for table1.jsonl, runs/, table1.md, table1.png")
    r.add_argument("--experiments", type=_names, default=EXPERIMENTS, help="comma list of ablation, pour, curve")
    r.add_argument("--rows", type=_names, default=("finonet",), help="comma list of finonet, pretrained, vgg")
    r.add_argument("--seeds", type=_ints, default=(0, 1, 2), help="training seeds, e.g. 0,1,2")
    r.add_argument("--n-train", type=_sizes, default=(100, 250, 500, None), help="curve sizes, e.g. 100,250,500,all")
    r.add_argument("--vgg-weights", default=None, help="torchvision vgg16 state dict (default: random VGG weights)")
    for q in (r, sub.add_parser("steptime", help="ms per training step of every Table I row, random inputs")):
        q.add_argument("--config", default="small", choices=("small", "paper"))
        q.add_argument("--image-size", type=int, default=None, help="override the config's image size")
        q.add_argument("--frames", type=_frames, default=None, help="N_FIRST,N_LAST frames (default: the config's)")
        q.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    r.add_argument("--epochs", type=int, default=Table1Config.epochs)
    r.add_argument("--patience", type=int, default=Table1Config.patience)
    r.add_argument("--tasks", default="all")
    r.add_argument("--progress", action="store_true", help="a progress bar per run")
    r.add_argument("--workers", type=int, default=1,
                   help="runs trained at once, each in its own process with --threads threads (default 1)")
    st = sub.choices["steptime"]
    st.add_argument("--rows", type=_names, default=("finonet", "pretrained", "vgg"))
    st.add_argument("--steps", type=int, default=3)
    rp = sub.add_parser("report", help="table1.md and table1.png from the log only")
    rp.add_argument("--out", required=True)
    wr = sub.add_parser("wrong", help="the test episodes a model's runs get wrong, with a `fino-sim show` line each")
    wr.add_argument("--out", required=True)
    wr.add_argument("--model", default="FINO-Net-RGB-D-A", help="a model name of the table (default FINO-Net-RGB-D-A)")
    a = p.parse_args(argv)
    try:
        if a.cmd == "run":
            cfg = Table1Config(data=a.data, out=a.out, config=a.config, image_size=a.image_size, frames=a.frames,
                               seeds=a.seeds, epochs=a.epochs, patience=a.patience, rows=a.rows,
                               experiments=a.experiments, n_train=a.n_train, vgg_weights=a.vgg_weights,
                               tasks=a.tasks, threads=a.threads, workers=a.workers, progress=a.progress)
            run_table1(cfg)
            print(f"wrote {Path(a.out) / 'table1.md'} and {Path(a.out) / 'table1.png'}")
        elif a.cmd == "report":
            write_report(a.out)
            print(f"wrote {Path(a.out) / 'table1.md'} and {Path(a.out) / 'table1.png'}")
        elif a.cmd == "wrong":
            lines = read_log(Path(a.out) / LOG)
            settings = next((e for e in lines if e.get("kind") == "settings"), None)
            if settings is None:
                raise ValueError(f"{Path(a.out) / LOG} has no settings line; run `python bench/table1.py run` first")
            rows = wrong_episodes(lines, a.model, test_types(settings["data"], settings["tasks"]))
            print(f"{a.model}: {len(rows)} test episodes wrong in at least one run\n")
            print("| episode | label | failure types | wrong runs | mean failure score |\n|---|---|---|---|---|")
            for r in rows:
                print(f"| {r['task']}/{r['bag']} | {'failure' if r['label'] else 'success'} | "
                      f"{', '.join(r['types']) or '-'} | {r['wrong']}/{r['runs']} | {r['mean_score']:.2f} |")
            if rows:
                print(f"\nfino-sim show {settings['data']} --bag {rows[0]['task']}/{rows[0]['bag']} --out show/")
        else:
            rows = step_time_table(a.config, a.rows, a.steps, a.threads, a.image_size, a.frames)
            r0 = rows[0]
            print(f"config {a.config}: batch {r0['batch']}, {r0['frames']} frames of {r0['image_size']} px, "
                  f"{a.threads} thread(s), mean of {a.steps} steps after one warm-up")
            print("| model | ms / step | trainable | total parameters |\n|---|---|---|---|")
            for row in rows:
                print(f"| {row['model']} | {row['ms_per_step']:.0f} | {row['trainable']:,} | {row['total']:,} |")
    except ValueError as e:
        print(f"table1: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
