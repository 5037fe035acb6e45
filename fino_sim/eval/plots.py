"""The report's PNG plots, drawn with matplotlib's Agg backend from the report dict alone.

Each function returns the figure, or None when its section is not available (the report says why).
:func:`write_plots` saves them atomically (temporary file, then rename) and returns {name: path}.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Optional

import numpy as np

__all__ = ["PLOTS", "write_plots"]

#: Plot names, in the order report.md shows them.
PLOTS = ("confusion", "f1_per_task", "online", "delay", "stress", "faults")
_DPI = 110


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def confusion(report: dict):
    m = report.get("metrics")
    if not m:
        return None
    plt = _plt()
    c = np.asarray(m["overall"]["confusion"])
    fig, ax = plt.subplots(figsize=(3.8, 3.4))
    ax.imshow(c, cmap="Blues", vmin=0)
    for i in range(2):
        for j in range(2):
            ax.text(
                j,
                i,
                str(int(c[i, j])),
                ha="center",
                va="center",
                fontsize=14,
                color="white" if c[i, j] > c.max() / 2 else "black",
            )
    ax.set_xticks([0, 1], ["success", "failure"])
    ax.set_yticks([0, 1], ["success", "failure"])
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    ax.set_title(
        f"{report['detector']['name']}\n{m['overall']['n']} episodes, threshold {report['config']['threshold']}",
        fontsize=9,
    )
    fig.tight_layout()
    return fig


def f1_per_task(report: dict):
    m = report.get("metrics")
    if not m:
        return None
    plt = _plt()
    tasks = list(m["per_task"]) + ["all"]
    series = [(report["detector"]["name"], m)]
    series += [(name, r["metrics"]) for name, r in report.get("references", {}).items() if r.get("metrics")]
    series.append(("majority class", None))
    fig, ax = plt.subplots(figsize=(3.2 + 1.3 * len(tasks), 3.4))
    width = 0.8 / len(series)
    x = np.arange(len(tasks))
    for i, (name, mm) in enumerate(series):
        if mm is None:
            vals = [m["per_task"][t]["majority"]["f1"] for t in tasks[:-1]] + [m["overall"]["majority"]["f1"]]
        else:
            vals = [mm["per_task"][t]["f1"] if t in mm["per_task"] else np.nan for t in tasks[:-1]] + [
                mm["overall"]["f1"]
            ]
        ax.bar(x + (i - (len(series) - 1) / 2) * width, vals, width, label=name)
    ax.set_xticks(x, tasks)
    ax.set_ylim(0, 1)
    ax.set_ylabel("weighted F1")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    ax.set_title("weighted F1 per task (same episodes)", fontsize=9)
    fig.tight_layout()
    return fig


def online(report: dict):
    o = report.get("online") or {}
    if not o.get("available"):
        return None
    plt = _plt()
    fr = 100 * np.asarray(o["fractions"])
    acc, std = np.asarray(o["accuracy"]), np.asarray(o["accuracy_std"])
    fig, ax = plt.subplots(figsize=(4.6, 3.4))
    ax.plot(fr, acc, "o-", label="vs episode label")
    ax.fill_between(fr, acc - std, acc + std, alpha=0.2, label=f"+-1 sd over {o['samplings']} samplings")
    if o.get("accuracy_so_far") is not None:
        ax.plot(fr, o["accuracy_so_far"], "s--", label="vs failure happened by then")
    ax.set_xlabel("episode observed (%)")
    ax.set_ylabel("accuracy")
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=7, loc="lower right")
    ax.set_title(f"online detection: {report['detector']['name']}", fontsize=9)
    fig.tight_layout()
    return fig


def delay(report: dict):
    d = report.get("delay") or {}
    if not d.get("available"):
        return None
    plt = _plt()
    delays = [r["delay"] for r in d["episodes"] if r["detected"]]
    fig, ax = plt.subplots(figsize=(4.6, 3.4))
    if delays:
        ax.hist(delays, bins=max(5, min(20, len(delays))), color="tab:orange", edgecolor="black")
    ax.set_xlabel("detection delay after onset (s)")
    ax.set_ylabel("failure episodes")
    ax.set_title(
        f"delay: {d['detected']}/{d['n_with_onset']} detected, {d['missed']} missed, "
        f"{d['early_alarms']} early alarms (grid {d['resolution_s']:.2f} s)",
        fontsize=8,
    )
    fig.tight_layout()
    return fig


def stress(report: dict):
    s = report.get("stress") or {}
    if not s.get("available"):
        return None
    plt = _plt()
    groups = s["groups"]
    cols = min(3, len(groups))
    rows = (len(groups) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(3.3 * cols, 2.8 * rows), squeeze=False)
    for ax, g in zip(axes.ravel(), groups, strict=False):
        mids = [(b["lo"] + b["hi"]) / 2 for b in g["bins"]]
        rec = [np.nan if b["recall"] is None else b["recall"] for b in g["bins"]]
        share = [np.nan if b["failure_share"] is None else b["failure_share"] for b in g["bins"]]
        ax.plot(mids, rec, "o-", label="recall (of failed)")
        ax.plot(mids, share, "x:", color="gray", label="failed (of injected)")
        for xm, b in zip(mids, g["bins"], strict=True):
            ax.annotate(f"{b['failed']}/{b['n']}", (xm, 0.02), ha="center", fontsize=6, color="gray")
        ax.set_ylim(0, 1.05)
        ax.set_title(f"{g['task']} / {g['mode']}", fontsize=8)
        ax.set_xlabel(f"{g['param']} ({g['unit']})" if g["unit"] else g["param"], fontsize=7)
        ax.tick_params(labelsize=7)
    for ax in axes.ravel()[len(groups) :]:
        ax.axis("off")
    axes[0, 0].legend(fontsize=6, loc="center left")
    fig.suptitle(f"stress: recall vs injected magnitude ({report['detector']['name']})", fontsize=9)
    fig.tight_layout()
    return fig


def faults(report: dict):
    f = report.get("faults") or {}
    if not f.get("available"):
        return None
    plt = _plt()
    names = list(f["per_fault"])
    deltas = [f["per_fault"][n]["delta_f1"] or 0.0 for n in names]
    fig, ax = plt.subplots(figsize=(1.8 + 0.9 * len(names), 3.2))
    ax.bar(names, deltas, color=["tab:red" if d < 0 else "tab:green" for d in deltas])
    ax.axhline(0, color="black", lw=0.8)
    for i, d in enumerate(deltas):
        ax.text(i, d, f"{d:+.2f}", ha="center", va="bottom" if d >= 0 else "top", fontsize=8)
    lim = max(0.1, max(abs(d) for d in deltas) * 1.3)
    ax.set_ylim(-lim, lim)
    ax.set_ylabel("change in weighted F1")
    ax.set_title(f"sensor faults (clean F1 {f['clean_f1']:.2f})", fontsize=9)
    fig.tight_layout()
    return fig


_DRAW = {
    "confusion": confusion,
    "f1_per_task": f1_per_task,
    "online": online,
    "delay": delay,
    "stress": stress,
    "faults": faults,
}


def write_plots(report: dict, out) -> dict[str, Optional[Path]]:
    """Draw every plot whose section is available into ``out/<name>.png``; {name: path or None}."""
    plt = _plt()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written: dict[str, Optional[Path]] = {}
    for name in PLOTS:
        fig = _DRAW[name](report)
        if fig is None:
            written[name] = None
            continue
        path = out / f"{name}.png"
        tmp = out / f".{name}.png.tmp"
        fig.savefig(tmp, dpi=_DPI, format="png")
        plt.close(fig)
        os.replace(tmp, path)
        written[name] = path
    return written
