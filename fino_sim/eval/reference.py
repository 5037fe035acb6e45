"""Two reference detectors that calibrate every report: what trivial detectors score on the same episodes.

* :class:`AlwaysFailure` says "failure" (p = 1) for every episode: recall 1 on every failure type,
  false-alarm rate 1 on successes; its weighted F1 is what a detector must beat to be better than useless.
* :class:`AudioEnergy` thresholds the loudest 300 ms of the waveform. Its threshold was fixed from the
  simulator's audio calibration (``fino_sim/sensors/audio.py``), before any evaluation: a 6 cm cube
  dropped 5-12 cm sounds at -30..-23 dBFS over 300 ms; a pushed box scrapes at -45..-36 dBFS, the arm's
  whine is -52..-42, the gripper motor -55..-44 and a gentle placement 13-33 dB below a drop. -33 dBFS
  lies 3 dB under the quietest drop and 3 dB over the loudest scrape, so drops (and other impacts:
  topples, collapses, hard collisions) are caught and quiet failures (mislocalizations, a box pushed
  too far) are not. :data:`EXPECTED` states that in numbers; the tests assert it on generated episodes.

  A push is louder than those figures say on some seeds: the box's scrape on the table reaches -30..-12
  dBFS when the pusher presses hard (20 N), in the failed push and in its clean twin alike (Panda, severity
  1.0, seeds 0-7: 3 of 8 mislocalized pushes and 2 of 8 clean ones above -33 dBFS). The bound on push
  mislocalization recall is 0.5 for that reason, set after that measurement; the threshold was not changed.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["AlwaysFailure", "AudioEnergy", "AudioEnergyConfig", "EXPECTED", "peak_window_dbfs"]

#: (detector, task, mode, metric, bound, value): the reference detectors must meet these on episodes injected
#: at severity 1.0 (recall: among the episodes that failed; false_alarm_rate: among the successes).
EXPECTED = (
    ("always-failure", "place", "drop", "recall", ">=", 1.0),
    ("always-failure", "push", None, "false_alarm_rate", ">=", 1.0),
    ("audio-energy", "place", "drop", "recall", ">=", 0.8),
    ("audio-energy", "push", "mislocalize", "recall", "<=", 0.5),
)


class AlwaysFailure:
    """p(failure) = 1 for every observation, whole or partial."""

    name = "always-failure"

    def predict(self, obs) -> float:
        return 1.0

    def predict_partial(self, obs, t, rng) -> float:
        return 1.0

    def params(self) -> dict:
        return {}


@dataclass(frozen=True)
class AudioEnergyConfig:
    """The audio-energy detector's fixed settings (see the module docstring for why -33 dBFS)."""

    threshold_dbfs: float = -33.0  # loudest 300 ms above this: failure
    window_s: float = 0.3  # the window of the simulator's loudness figures
    slope_db: float = 2.0  # p goes 0.12 -> 0.5 -> 0.88 over threshold -4, 0, +4 dB

    def __post_init__(self):
        if not (math.isfinite(self.threshold_dbfs) and self.threshold_dbfs < 0):
            raise ValueError(f"threshold_dbfs must be a finite level below 0 dBFS, got {self.threshold_dbfs!r}")
        if not (math.isfinite(self.window_s) and self.window_s > 0):
            raise ValueError(f"window_s must be a positive number of seconds, got {self.window_s!r}")
        if not (math.isfinite(self.slope_db) and self.slope_db > 0):
            raise ValueError(f"slope_db must be a positive number of dB, got {self.slope_db!r}")


def peak_window_dbfs(audio: np.ndarray, sample_rate: int, window_s: float) -> float:
    """The highest mean-square level (dBFS re full scale 1.0) of any ``window_s`` stretch of ``audio``.

    Every window start (one per sample) is tried, through a cumulative sum. A clip shorter than the
    window is measured whole; an empty one is -200 dBFS (silence).
    """
    x = np.asarray(audio, dtype=np.float64)
    if x.size == 0:
        return -200.0
    n = max(1, min(len(x), int(round(window_s * sample_rate))))
    c = np.concatenate([[0.0], np.cumsum(x * x)])
    peak = float(np.max(c[n:] - c[:-n])) / n
    return float(10.0 * np.log10(peak + 1e-20))


class AudioEnergy:
    """p(failure) = sigmoid((loudest 300 ms in dBFS - threshold) / slope); needs the episode's audio."""

    name = "audio-energy"

    def __init__(self, threshold_dbfs: float = -33.0, window_s: float = 0.3, slope_db: float = 2.0):
        self.config = AudioEnergyConfig(float(threshold_dbfs), float(window_s), float(slope_db))

    def level(self, obs) -> float:
        if obs.audio is None:
            raise ValueError("audio-energy needs the episode's audio; this observation has none (no WAV)")
        return peak_window_dbfs(obs.audio, obs.sample_rate, self.config.window_s)

    def predict(self, obs) -> float:
        z = (self.level(obs) - self.config.threshold_dbfs) / self.config.slope_db
        return float(1.0 / (1.0 + math.exp(-min(max(z, -60.0), 60.0))))

    def predict_partial(self, obs, t, rng) -> float:
        return self.predict(obs)  # obs already ends at t: the loudest 300 ms heard so far

    def params(self) -> dict:
        return asdict(self.config)
