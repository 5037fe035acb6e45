"""Checks that synthetic audio carries the physics: onset alignment, failure-vs-twin loudness.

Used by ``bench/check_audio.py`` (the 20-seed figures) and by the test suite (a few seeds).
"""
from __future__ import annotations

import numpy as np

#: (task, mode) pairs whose failure makes an abrupt sound, for the twin comparison.
TWIN_MODES = {"drop": "place", "collapse": "put_on", "spill": "pour", "topple": "push"}


def window_db(audio: np.ndarray, sr: int, t0: float, length: float = 0.3) -> float:
    """Energy (dBFS, mean square) of ``audio`` in [t0, t0 + length)."""
    a, b = int(round(t0 * sr)), int(round((t0 + length) * sr))
    seg = np.asarray(audio[max(a, 0):max(b, a + 1)], np.float64)
    return float(10 * np.log10(np.mean(seg ** 2) + 1e-20))


def onset_error(audio: np.ndarray, sr: int, t_event: float, search: float = 0.1) -> float | None:
    """Seconds from ``t_event`` to the nearest audio onset within ±``search`` (None if there is none)."""
    import librosa

    a = int(max(0.0, t_event - search) * sr)
    seg = np.asarray(audio[a:int((t_event + search) * sr)], np.float32)
    if seg.size < 512:
        return None
    env = librosa.onset.onset_strength(y=seg, sr=sr, hop_length=64, n_fft=256, n_mels=32)
    onsets = librosa.onset.onset_detect(onset_envelope=env, sr=sr, hop_length=64, units="time")
    if len(onsets) == 0:
        return None
    times = a / sr + np.asarray(onsets)
    return float(times[np.argmin(np.abs(times - t_event))] - t_event)


def first_landing(episode) -> float | None:
    """Physics time (contact log, 2 ms resolution) at which a dropped object first hit something that is
    not the robot after losing the grip; the drop event itself is only resolved to the 50 ms control step."""
    drops = [e for e in episode.events if e["type"] == "drop"]
    if not drops:
        return None
    body, t_lost = drops[0]["body"], float(drops[0]["time"])
    for e in episode.audio_events:
        if (e.get("kind") in ("impact", "bead") and e["time"] > t_lost + 0.02
                and body in (e.get("body1"), e.get("body2"))):
            other = e["body2"] if e.get("body1") == body else e["body1"]
            if not other.startswith(("gripper", "robot")) and not other.startswith(body):
                return float(e["time"])
    return float(drops[0]["landed_at"])


def placement_contact(episode, body: str = "pick") -> float | None:
    """Time of the carried object's first impact with the table after it was grasped (a placement);
    a placement too gentle to log an impact (set down, not dropped) is timed by its release stage."""
    stages = episode.config["stages"]
    grasp = [t for t, stage, _ in stages if stage == "grasp"]
    t_grasp = grasp[0] if grasp else 0.0
    for e in episode.audio_events:
        if (e.get("kind") == "impact" and e["time"] > t_grasp + 0.5
                and {e.get("body1"), e.get("body2")} >= {body, "table"}):
            return float(e["time"])
    release = [t for t, stage, _ in stages if stage == "release" and t > t_grasp]
    return float(release[0]) if release else None


def mfcc_ok(audio: np.ndarray, sr: int) -> bool:
    """FINO-Net's front end (int16 samples as float, 20 MFCCs, hop 512) gives finite values."""
    import librosa

    from .dsp import to_int16

    m = librosa.feature.mfcc(y=to_int16(audio).astype(np.float32), sr=sr, n_mfcc=20, hop_length=512)
    return bool(np.all(np.isfinite(m)))


def clip_fraction(audio: np.ndarray) -> float:
    return float(np.mean(np.abs(audio) >= 0.999))
