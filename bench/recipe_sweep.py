"""The training-recipe sweep: named recipes x modality sets x seeds on one generated dataset (run by hand).

    python bench/recipe_sweep.py run --data data/recipe200 --out runs/recipe --recipes published,norm --mods A,RGB-D-A
    python bench/recipe_sweep.py run --data data/recipe200 --recipes cosine-fb --mods all --seeds 0,1,2
    python bench/recipe_sweep.py report --out runs/recipe                     # sweep.md from sweep.jsonl

A recipe (:data:`RECIPES`) is a FinoNetConfig built from ``FinoNetConfig.small()`` plus the training options that
go with it (input normalisation, frame choice, epoch cap, patience). Every run is ``fino_sim.detector.train.run``:
the epoch is chosen on the validation split, the test split is scored once with that epoch's model, and the
training split is scored in eval mode (no dropout, no augmentation) with the same model, to say whether the recipe
fits. Each finished run appends one line to ``<out>/sweep.jsonl``; a rerun skips the runs it finds there and resumes
an interrupted one from its ``last.pt``. The report puts the audio-energy detector and the majority class on the
same test split beside the runs.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from fino_sim.detector.model import FinoNetConfig  # noqa: E402

MODS = {"RGB": ("rgb",), "D": ("depth",), "A": ("audio",), "RGB-D": ("rgb", "depth"),
        "RGB-D-A": ("rgb", "depth", "audio")}
LOG = "sweep.jsonl"


#: the recipe fields every recipe starts from (the published recipe's, with 1024 MFCC windows)
BASE = dict(lr_schedule="constant", warmup_epochs=0, forget_bias=0.0, class_balance=False, n_windows=1024,
            feature_norm=False, visual_feature="pool")
#: the sweep's training options (Table I's epoch cap and patience were 10 and 4)
OPTIONS = dict(epochs=30, patience=8)
#: name -> (FinoNetConfig fields over ``FinoNetConfig.small()``'s widths and BASE, TrainOptions fields).
#: "published": the small config as it was (raw inputs, recorded phases, 3500 windows, Table I's cap and
#: patience); each later recipe changes one thing from the one before it.
RECIPES = {
    "published": (dict(n_windows=3500), dict(normalize=False, recorded_phases=True, epochs=10, patience=4)),
    "norm": (dict(n_windows=3500), OPTIONS),
    "norm-w1024": ({}, OPTIONS),
    "norm-w1024-flat": (dict(visual_feature="flatten"), OPTIONS),
    "norm-w1024-long": ({}, dict(epochs=50, patience=15)),
    "fnorm": (dict(feature_norm=True), OPTIONS),
    "fnorm-flat": (dict(feature_norm=True, visual_feature="flatten"), OPTIONS),
    "fnorm-flat-long": (dict(feature_norm=True, visual_feature="flatten"), dict(epochs=60, patience=15)),
    "fnorm-flat-long-half": (dict(feature_norm=True, visual_feature="flatten"),
                             dict(epochs=60, patience=15, train_episodes=59)),
    "cosine": (dict(lr_schedule="cosine", warmup_epochs=2), OPTIONS),
    "cosine-fb": (dict(lr_schedule="cosine", warmup_epochs=2, forget_bias=1.0), OPTIONS),
    "cosine-fb-bal": (dict(lr_schedule="cosine", warmup_epochs=2, forget_bias=1.0, class_balance=True), OPTIONS),
    "cosine-fb-lr1e-3": (dict(lr_schedule="cosine", warmup_epochs=2, forget_bias=1.0, lr=1e-3), OPTIONS),
    "cosine-fb-do3": (dict(lr_schedule="cosine", warmup_epochs=2, forget_bias=1.0, dropout=0.3), OPTIONS),
}


def recipe_config(name: str) -> FinoNetConfig:
    """The FinoNetConfig of recipe ``name``: ``FinoNetConfig.small()``'s widths, BASE, then the recipe's fields."""
    return replace(FinoNetConfig.small(), **{**BASE, **RECIPES[name][0]})


def _names(text: str, valid: dict, what: str) -> list[str]:
    names = list(valid) if text == "all" else [t.strip() for t in text.split(",") if t.strip()]
    for n in names:
        if n not in valid:
            raise SystemExit(f"unknown {what} {n!r}; valid: {', '.join(valid)} or 'all'")
    return names


def read_log(out: Path) -> list[dict]:
    path = out / LOG
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.exists() else []


def _append(out: Path, entry: dict) -> None:
    with open(out / LOG, "a") as f:          # one write per line: concurrent sweeps append whole lines
        f.write(json.dumps(entry) + "\n")


def _pick(m: dict) -> dict:
    return {k: m[k] for k in ("n", "f1", "accuracy", "auroc") if k in m}


def run_one(data: str, out: Path, recipe: str, mods: str, seed: int, threads: int) -> dict:
    from fino_sim.detector.train import TrainOptions, run

    extra = RECIPES[recipe][1]
    run_dir = out / "runs" / f"{recipe}-{mods}-s{seed}"
    opts = TrainOptions(data=data, out=str(run_dir), modalities=MODS[mods], config=recipe_config(recipe), seed=seed,
                        resume=True, progress=False, threads=threads, **extra)
    t0 = time.perf_counter()
    with open(out / "runs" / f"{run_dir.name}.log", "a") as logf:
        res = run(opts, log=logf)
    log = [json.loads(line) for line in (run_dir / "train_log.jsonl").read_text().splitlines()]
    steps = max(1, -(-res["splits"]["train"]["n"] // res["batch_size"]))
    return {"recipe": recipe, "mods": mods, "seed": seed, "model_name": res["model_name"],
            "config": res["config"], "options": {k: v for k, v in extra.items()},
            "train": _pick(res["train"]["overall"]), "val": _pick(res["val"]["overall"]),
            "test": _pick(res["test"]["overall"]), "test_majority_f1": res["test"]["overall"]["majority"]["f1"],
            "test_per_task": {t: _pick(v) for t, v in res["test"]["per_task"].items()},
            "best_epoch": res["best_epoch"], "epochs_run": res["epochs_run"], "best_at_cap": res["best_at_cap"],
            "learning_check": res["learning_check"], "splits": {k: v["n"] for k, v in res["splits"].items()},
            "ms_per_step": round(1000 * float(np.median([e["compute_s"] for e in log])) / steps, 1),
            # a step with its data wait over the step alone, the first epoch (cold caches) left out
            "data_ratio": round(float(np.median([(e["compute_s"] + e["data_wait_s"]) / e["compute_s"]
                                                 for e in (log[1:] or log)])), 3),
            "curve": [{k: e.get(k) for k in ("epoch", "train_loss", "train_acc", "val_f1", "val_loss")} for e in log],
            "wall_s": round(time.perf_counter() - t0, 1), "run_dir": str(run_dir)}


def reference(data: str) -> dict:
    """audio-energy (fino_sim.eval.reference) on the test split, and the test split's size and majority F1."""
    from table1 import reference_entry, test_types

    ref = reference_entry(data, "all", test_types(data))
    return {"kind": "reference", "detector": ref["detector"], "n": ref["n"], "test": ref["test"]["overall"],
            "test_per_task": ref["test"]["per_task"]}


def cmd_run(args) -> int:
    out = Path(args.out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    done = {(e["recipe"], e["mods"], e["seed"]) for e in read_log(out) if e.get("kind") != "reference"}
    if not any(e.get("kind") == "reference" for e in read_log(out)):
        _append(out, {**reference(args.data), "data": args.data})
    for recipe in _names(args.recipes, RECIPES, "recipe"):
        for mods in _names(args.mods, MODS, "modality set"):
            for seed in [int(s) for s in args.seeds.split(",")]:
                if (recipe, mods, seed) in done:
                    continue
                print(f"{recipe} {mods} seed {seed} ...", file=sys.stderr, flush=True)
                e = run_one(args.data, out, recipe, mods, seed, args.threads)
                _append(out, {**e, "data": args.data})
                print(f"  train F1 {e['train']['f1']:.3f}, val {e['val']['f1']:.3f}, test {e['test']['f1']:.3f} "
                      f"(best epoch {e['best_epoch']} of {e['epochs_run']}, {e['wall_s']:.0f} s)", file=sys.stderr)
    write_report(out)
    return 0


def _ms(values) -> str:
    v = [x for x in values if x is not None]
    if not v:
        return "-"
    return f"{100 * np.mean(v):.1f}" if len(v) == 1 else f"{100 * np.mean(v):.1f} ± {100 * np.std(v, ddof=1):.1f}"


def write_report(out: Path) -> str:
    lines = read_log(out)
    ref = next((e for e in lines if e.get("kind") == "reference"), None)
    runs = [e for e in lines if e.get("kind") != "reference"]
    groups: dict = {}
    for e in runs:
        groups.setdefault((e["recipe"], e["mods"]), []).append(e)
    md = ["# Training-recipe sweep", "",
          f"Data `{runs[0]['data'] if runs else ref.get('data')}`; splits "
          f"{runs[0]['splits'] if runs else '-'}. Weighted F1 in percent, mean ± sample std over seeds. "
          "train: the best-validation epoch's model on its own training split in eval mode (no dropout, no "
          "augmentation). Command: `python bench/recipe_sweep.py run --data DATA --out runs/recipe --recipes R "
          "--mods M --seeds S`.", "",
          "| recipe | model | seeds | train F1 | val F1 | test F1 | best epoch / run | ms / step | with data |",
          "|---|---|---|---|---|---|---|---|---|"]
    for (recipe, mods), es in groups.items():
        md.append(f"| {recipe} | FINO-Net-{mods} | {len(es)} | {_ms([e['train']['f1'] for e in es])} | "
                  f"{_ms([e['val']['f1'] for e in es])} | {_ms([e['test']['f1'] for e in es])} | "
                  f"{', '.join(str(e['best_epoch']) + '/' + str(e['epochs_run']) for e in es)} | "
                  f"{np.median([e['ms_per_step'] for e in es]):.0f} | "
                  f"{np.median([e.get('data_ratio', np.nan) for e in es]):.2f}x |")
    if runs:
        md.append(f"| majority class | - | - | - | - | {100 * runs[0]['test_majority_f1']:.1f} | - | - | - |")
    if ref is not None:
        md.append(f"| {ref['detector']} | - | - | - | - | {100 * ref['test']['f1']:.1f} | - | - | - |")
    text = "\n".join(md) + "\n"
    (out / "sweep.md").write_text(text)
    return text


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="train the missing runs, then write sweep.md")
    r.add_argument("--data", required=True)
    r.add_argument("--out", default="runs/recipe")
    r.add_argument("--recipes", default="cosine-fb", help=f"comma list of {', '.join(RECIPES)} or 'all'")
    r.add_argument("--mods", default="all", help=f"comma list of {', '.join(MODS)} or 'all'")
    r.add_argument("--seeds", default="0")
    r.add_argument("--threads", type=int, default=1)
    r.set_defaults(fn=cmd_run)
    p = sub.add_parser("report", help="write sweep.md from sweep.jsonl")
    p.add_argument("--out", default="runs/recipe")
    p.set_defaults(fn=lambda a: print(write_report(Path(a.out))) or 0)
    args = ap.parse_args(argv)
    return args.fn(args)


if __name__ == "__main__":
    sys.exit(main())
