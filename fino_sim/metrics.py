"""Binary failure-detection metrics: the paper's class-weighted precision / recall / F1, and the rest.

Labels are 1 = failure, 0 = success; scores are the predicted probability of failure, and a score at or
above ``threshold`` predicts failure. Precision, recall and F1 are computed per class and averaged with
the classes' supports (numbers of true instances) as weights, as scikit-learn's ``average="weighted"``
does (a class with no predictions has precision 0 there too). Weighted recall therefore equals accuracy.

Pure numpy, so the evaluation harness can reuse it without scikit-learn.
"""
from __future__ import annotations

from typing import Any, Optional, Sequence

import numpy as np

__all__ = ["classification_metrics", "majority_baseline", "metrics_report", "auroc"]


def _labels(y_true) -> np.ndarray:
    y = np.asarray(y_true)
    if y.ndim != 1:
        raise ValueError(f"y_true must be one-dimensional, got shape {y.shape}")
    if y.size == 0:
        raise ValueError("y_true is empty; metrics need at least one episode")
    if y.dtype == bool:
        return y.astype(np.int64)
    if y.dtype.kind not in "iuf" or not np.all(np.isin(y, (0, 1))):
        bad = [v for v in np.unique(y) if v not in (0, 1)] if y.dtype.kind in "iuf" else [y.dtype]
        raise ValueError(f"y_true must hold labels 0 (success) and 1 (failure), got {bad[:5]}")
    return y.astype(np.int64)


def _scores(y_score, n: int) -> np.ndarray:
    s = np.asarray(y_score, dtype=np.float64)
    if s.shape != (n,):
        raise ValueError(f"y_score has shape {s.shape}; expected ({n},), one failure probability per label")
    if not np.all(np.isfinite(s)):
        raise ValueError("y_score holds NaN or infinite values; expected finite failure probabilities")
    return s


def auroc(y_true, y_score) -> Optional[float]:
    """Area under the ROC curve (Mann-Whitney U with ties counted half); None when only one class is present."""
    y = _labels(y_true)
    s = _scores(y_score, len(y))
    n_pos, n_neg = int(y.sum()), int(len(y) - y.sum())
    if n_pos == 0 or n_neg == 0:
        return None
    order = np.argsort(s, kind="mergesort")
    sorted_s = s[order]
    ranks = np.empty(len(s), dtype=np.float64)
    # average ranks over runs of tied scores
    starts = np.flatnonzero(np.r_[True, sorted_s[1:] != sorted_s[:-1]])
    ends = np.r_[starts[1:], len(s)]
    for a, b in zip(starts, ends, strict=True):
        ranks[order[a:b]] = (a + b + 1) / 2.0          # mean of 1-based ranks a+1 .. b
    u = ranks[y == 1].sum() - n_pos * (n_pos + 1) / 2.0
    return float(u / (n_pos * n_neg))


def _from_predictions(y: np.ndarray, pred: np.ndarray, auc: Optional[float]) -> dict[str, Any]:
    n = len(y)
    tp = int(np.sum((y == 1) & (pred == 1)))
    tn = int(np.sum((y == 0) & (pred == 0)))
    fp = int(np.sum((y == 0) & (pred == 1)))
    fn = int(np.sum((y == 1) & (pred == 0)))
    precision = recall = f1 = 0.0
    for support, true_pos, predicted in ((tn + fp, tn, tn + fn), (tp + fn, tp, tp + fp)):   # class 0, class 1
        if support == 0:
            continue
        p = true_pos / predicted if predicted else 0.0
        r = true_pos / support
        f = 2 * p * r / (p + r) if p + r else 0.0
        w = support / n
        precision += w * p
        recall += w * r
        f1 += w * f
    return {"n": n, "precision": float(precision), "recall": float(recall), "f1": float(f1),
            "accuracy": float((tp + tn) / n), "auroc": auc, "confusion": [[tn, fp], [fn, tp]]}


def classification_metrics(y_true, y_score, threshold: float = 0.5) -> dict[str, Any]:
    """n, weighted precision / recall / f1, accuracy, auroc (None with one class), confusion [[tn, fp], [fn, tp]]."""
    if not (isinstance(threshold, (int, float)) and np.isfinite(threshold)):
        raise ValueError(f"threshold must be a finite number, got {threshold!r}")
    y = _labels(y_true)
    s = _scores(y_score, len(y))
    pred = (s >= threshold).astype(np.int64)
    return _from_predictions(y, pred, auroc(y, s))


def majority_baseline(y_true) -> dict[str, Any]:
    """The metrics of always predicting the most frequent class (a tie predicts 0, success).

    Its constant score ranks no episode above another, so its AUROC is 0.5 when both classes are present.
    """
    y = _labels(y_true)
    majority = 1 if y.sum() * 2 > len(y) else 0
    pred = np.full(len(y), majority, dtype=np.int64)
    return _from_predictions(y, pred, auroc(y, pred.astype(np.float64)))


def metrics_report(y_true, y_score, tasks: Optional[Sequence[str]] = None, threshold: float = 0.5) -> dict[str, Any]:
    """Overall and per-task metrics, each with its majority-class baseline under ``"majority"``.

    A task's baseline predicts that task's own majority class (a detector that knows the task could do as
    much). ``tasks`` gives each episode's task; without it ``per_task`` is empty.
    """
    y = _labels(y_true)
    s = _scores(y_score, len(y))
    overall = classification_metrics(y, s, threshold)
    overall["majority"] = majority_baseline(y)
    per_task: dict[str, dict[str, Any]] = {}
    if tasks is not None:
        t = np.asarray([str(v) for v in tasks])
        if t.shape != y.shape:
            raise ValueError(f"tasks has {t.size} entries; expected {len(y)}, one per label")
        for name in sorted(set(t.tolist())):
            m = t == name
            per_task[name] = classification_metrics(y[m], s[m], threshold)
            per_task[name]["majority"] = majority_baseline(y[m])
    return {"overall": overall, "per_task": per_task}
