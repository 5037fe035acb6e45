"""Online detection: predictions from partial observations, and the detection delay after a failure's onset.

The paper's incomplete-observation experiment: the detector sees the episode up to 10 %, 20 %, ...
100 % of its duration (``fractions``), several random frame samplings at each (``samplings``). The
time of fraction ``f`` is ``start + f * (end - start)`` on the episode's clock (frames and audio).

The detection delay of a failure is measured on the same time grid with the mean score of the
samplings: the first grid time at or after the recorded onset whose score is at or above the threshold,
minus the onset. A score at or above the threshold at a grid time before the onset is an early alarm
(a false alarm, counted apart). Its resolution is the grid step, ``(end - start) / steps``.
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

__all__ = ["fractions", "observed_times", "detection_delay"]


def fractions(steps: int) -> np.ndarray:
    """``steps`` observed fractions 1/steps, 2/steps, ... 1 (10 steps: 0.1 ... 1.0)."""
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"online steps must be a positive integer, got {steps!r}")
    return np.arange(1, steps + 1, dtype=np.float64) / steps


def observed_times(start: float, end: float, fracs: Sequence[float]) -> np.ndarray:
    """The episode-clock time at which each fraction of [start, end] has been observed."""
    return float(start) + np.asarray(fracs, dtype=np.float64) * (float(end) - float(start))


def detection_delay(times: Sequence[float], scores: Sequence[float], onset: Optional[float], threshold: float) -> dict:
    """Delay of the first alarm at or after ``onset`` on a time grid, and whether an alarm came before it.

    Returns ``{"detected": bool, "delay": seconds or None, "alarm_time": grid time or None,
    "early_alarm": bool, "first_early_alarm": grid time or None}``. An alarm is ``score >= threshold``.
    ``onset`` None (unknown) raises ValueError: there is nothing to measure the delay from.
    """
    if onset is None:
        raise ValueError("detection delay needs the failure's onset time; this episode has none")
    t = np.asarray(times, dtype=np.float64)
    s = np.asarray(scores, dtype=np.float64)
    if t.shape != s.shape or t.ndim != 1 or len(t) == 0:
        raise ValueError(f"times and scores must be two equal 1-D sequences, got shapes {t.shape} and {s.shape}")
    if np.any(np.diff(t) < 0):
        raise ValueError("times must be in increasing order")
    alarm = s >= threshold
    before = np.flatnonzero(alarm & (t < onset))
    after = np.flatnonzero(alarm & (t >= onset))
    out = {
        "detected": bool(len(after)),
        "delay": None,
        "alarm_time": None,
        "early_alarm": bool(len(before)),
        "first_early_alarm": float(t[before[0]]) if len(before) else None,
    }
    if len(after):
        out["alarm_time"] = float(t[after[0]])
        out["delay"] = float(t[after[0]] - onset)
    return out
