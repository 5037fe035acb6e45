"""Whole episodes from a FAILURE-layout dataset, split into what a detector may see and what is true.

:func:`load_episode` returns ``(observation, truth)``. The :class:`Observation` is label-free: the
task, the RGB and depth frames, their timestamps and the audio waveform with its sample rate, nothing
else (no label, onset, injected spec, phases or events), so a detector under test cannot peek at the
answer. The :class:`Truth` holds what the dataset records about the outcome: the label, the failure
types, the onset, the phases, the injection and the twin link (generated data), or only the label and,
when the annotation file has a ``start`` column, the onset (real FAILURE data).

Indexing and file checks go through :class:`fino_sim.data.FailureDataset` (the annotation files, bag
folders, frame/timestamp pairing and ``episodes.jsonl``), so this module reads exactly the bags that the
training reader reads, with the same error messages.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, Optional

import numpy as np

from . import layout as L

__all__ = [
    "Observation",
    "Truth",
    "EpisodeIndex",
    "load_episode",
    "index_episodes",
    "load_record",
    "OBSERVATION_FIELDS",
]

#: The only fields an observation has; the test bench checks nothing else reaches a detector.
OBSERVATION_FIELDS = ("task", "rgb", "depth", "timestamps", "audio", "sample_rate")
#: int16 full scale: WAV samples are divided by it, so the float waveform is exact and in [-1, 1).
INT16_SCALE = 32768.0


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a)
    if a.flags.writeable:
        a = a.view()
        a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class Observation:
    """What a detector sees of one episode (arrays are read-only views).

    ``rgb``: T x H x W x 3 uint8; ``depth``: T x H x W uint16 millimetres (0 = no reading);
    ``timestamps``: T float64 seconds, non-decreasing; ``audio``: N float32 samples in [-1, 1] (the
    16-bit WAV divided by 32768) or None when the bag has no WAV (some real FAILURE bags); sample ``i``
    was recorded at ``timestamps[0] + i / sample_rate`` (generated data: frames and audio both start at
    t = 0; real data: the recording is assumed to start with the first frame).
    """

    task: str
    rgb: np.ndarray
    depth: np.ndarray
    timestamps: np.ndarray
    audio: Optional[np.ndarray]
    sample_rate: int

    def __post_init__(self):
        rgb, depth, ts = np.asarray(self.rgb), np.asarray(self.depth), np.asarray(self.timestamps, dtype=np.float64)
        if rgb.ndim != 4 or rgb.shape[-1] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"observation rgb must be T x H x W x 3 uint8, got shape {rgb.shape} dtype {rgb.dtype}")
        if depth.shape != rgb.shape[:3] or depth.dtype != np.uint16:
            raise ValueError(
                f"observation depth must be {rgb.shape[:3]} uint16 mm (T x H x W like rgb), "
                f"got shape {depth.shape} dtype {depth.dtype}"
            )
        if ts.shape != (len(rgb),):
            raise ValueError(f"observation timestamps must be {len(rgb)} times (one per frame), got shape {ts.shape}")
        if len(ts) == 0:
            raise ValueError("observation has no frames")
        if not np.all(np.isfinite(ts)) or np.any(np.diff(ts) < 0):
            raise ValueError("observation timestamps must be finite and non-decreasing")
        if (
            isinstance(self.sample_rate, bool)
            or not isinstance(self.sample_rate, (int, np.integer))
            or self.sample_rate < 1
        ):
            raise ValueError(f"observation sample_rate must be a positive integer (Hz), got {self.sample_rate!r}")
        audio = None
        if self.audio is not None:
            audio = np.asarray(self.audio)
            if audio.ndim != 1 or audio.dtype != np.float32:
                raise ValueError(
                    f"observation audio must be N float32 samples, got shape {audio.shape} dtype {audio.dtype}"
                )
            audio = _readonly(audio)
        object.__setattr__(self, "rgb", _readonly(rgb))
        object.__setattr__(self, "depth", _readonly(depth))
        object.__setattr__(self, "timestamps", _readonly(ts))
        object.__setattr__(self, "audio", audio)
        object.__setattr__(self, "sample_rate", int(self.sample_rate))

    @property
    def start_time(self) -> float:
        """The first frame's time (and the first audio sample's)."""
        return float(self.timestamps[0])

    @property
    def end_time(self) -> float:
        """The last moment observed: the last frame or the last audio sample, whichever is later."""
        end = float(self.timestamps[-1])
        if self.audio is not None and len(self.audio):
            end = max(end, self.start_time + (len(self.audio) - 1) / self.sample_rate)
        return end

    def n_audio_until(self, t: float) -> int:
        """How many audio samples were recorded at or before time ``t`` (0 without audio)."""
        if self.audio is None:
            return 0
        n = math.floor((float(t) - self.start_time) * self.sample_rate) + 1  # sample i sits at t0 + i/sr
        return int(min(max(n, 0), len(self.audio)))

    def until(self, t: float) -> "Observation":
        """The observation as it stood at time ``t``: frames stamped at or before ``t``, audio up to ``t``.

        Raises ValueError when ``t`` is before the first frame (nothing had been seen).
        """
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"observation time must be finite, got {t!r}")
        n = int(np.searchsorted(self.timestamps, t, side="right"))
        if n == 0:
            raise ValueError(f"time {t} s is before the first frame ({self.start_time} s): nothing observed yet")
        audio = None if self.audio is None else self.audio[: self.n_audio_until(t)]
        return Observation(self.task, self.rgb[:n], self.depth[:n], self.timestamps[:n], audio, self.sample_rate)

    def replace(self, **changes) -> "Observation":
        """A copy with some fields replaced (e.g. a sensor fault's arrays); validated again."""
        bad = set(changes) - set(OBSERVATION_FIELDS)
        if bad:
            raise ValueError(
                f"an observation has no field(s) {', '.join(sorted(bad))}; its fields: {', '.join(OBSERVATION_FIELDS)}"
            )
        return replace(self, **changes)


@dataclass(frozen=True)
class Truth:
    """What the dataset records about one episode's outcome (never given to a detector).

    ``failure_types``, ``phases``, ``injection``, ``near_miss``, ``intent`` and ``seed`` are None where
    the data does not record them (real FAILURE data). ``onset``: the failure onset in seconds on the
    frame clock (failures only; None when unknown). ``twin``: the bag of the same-seed twin
    (``generate --twins``), on both sides of the pair; ``injection``: ``{"mode", "severity",
    "magnitude": {"param", "unit", "value"}, ...}`` as recorded.
    """

    task: str
    bag: str
    label: int
    onset: Optional[float]
    failure_types: Optional[tuple[str, ...]]
    phases: Optional[dict[str, tuple[float, float]]]
    injection: Optional[dict[str, Any]]
    twin: Optional[str]
    near_miss: Optional[bool]
    intent: Optional[str]
    seed: Optional[int]
    generated: bool
    split: str

    @property
    def key(self) -> str:
        return f"{self.task}/{self.bag}"

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["failure_types"] = None if self.failure_types is None else list(self.failure_types)
        d["phases"] = None if self.phases is None else {k: list(v) for k, v in self.phases.items()}
        return d


@dataclass
class EpisodeIndex:
    """The indexed bags of a dataset (reader records), the bags left out with why, and the dataset's identity."""

    root: Path
    records: list  # fino_sim.data.reader.EpisodeRecord, in task then bag order
    skipped: list[tuple[str, str, str]]
    generated: bool
    info: Optional[dict]


def index_episodes(root, tasks="all", split: str = "all", annotations=None) -> EpisodeIndex:
    """Index every bag of ``root`` (or of ``tasks``) with frames, timestamps and depth.

    Bags with a problem (no folder, unpaired frames, a bad annotation row, ...) are not raised but
    returned in ``skipped`` as (task, bag, reason). ``split`` selects the reference split as
    :class:`~fino_sim.data.FailureDataset` draws it ("all" by default).
    """
    from .reader import FailureDataset, SkippedBagsWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SkippedBagsWarning)
        ds = FailureDataset(
            root, tasks=tasks, modalities=("rgb", "depth"), split=split, on_error="skip", annotations=annotations
        )
    return EpisodeIndex(
        root=Path(root), records=list(ds.episodes), skipped=list(ds.skipped), generated=bool(ds.generated), info=ds.info
    )


def _bag_matches(name: str, bag: str) -> bool:
    return name == bag or name.split("_", 1)[0] == bag


def load_episode(root, task: str, bag, annotations=None) -> tuple[Observation, Truth]:
    """``(observation, truth)`` of bag ``bag`` of ``task`` in the FAILURE-layout dataset ``root``.

    ``annotations``: a folder of released ``<action>_annotation.txt`` label files to use instead of
    ``imgs_awb/<action>/annotation.txt``. A bag that is not annotated, or whose files are bad, raises
    :class:`fino_sim.data.DatasetError` naming the file.
    """
    from .reader import DatasetError

    if task not in L.ACTIONS:
        raise ValueError(f"unknown task {task!r}; valid tasks: {', '.join(L.ACTIONS)}")
    bag = str(bag)
    idx = index_episodes(root, tasks=(task,), annotations=annotations)
    for rec in idx.records:
        if _bag_matches(rec.bag, bag):
            return load_record(idx.root, rec, generated=idx.generated)
    for _task, b, reason in idx.skipped:
        if _bag_matches(b, bag):
            raise DatasetError(reason)
    known = ", ".join(r.bag for r in idx.records[:20]) + (" ..." if len(idx.records) > 20 else "")
    raise DatasetError(f"{root}: {task} has no annotated bag {bag!r}; bags: {known or 'none'}")


def _truth(rec, generated: bool) -> Truth:
    meta = rec.meta or {}
    label = int(rec.label)
    if meta:
        onset = meta.get("onset")
        types = meta.get("failure_types")
        twin = meta.get("twin_of")
        seed = meta.get("seed")
        near = meta.get("near_miss")
        truth = dict(
            onset=None if onset is None or label == 0 else float(onset),
            failure_types=None if types is None else tuple(str(t) for t in types),
            injection=meta.get("injection"),
            twin=None if twin is None else str(twin),
            near_miss=None if near is None else bool(near),
            intent=meta.get("intent"),
            seed=None if seed is None else int(seed),
        )
    else:  # real data: the annotation row is all there is (start -1 marks a success)
        onset = rec.start if (label == 1 and rec.start is not None and rec.start >= 0) else None
        truth = dict(onset=onset, failure_types=None, injection=None, twin=None, near_miss=None, intent=None, seed=None)
    if truth["onset"] is None and label == 1 and rec.start is not None and rec.start >= 0:
        truth["onset"] = float(rec.start)
    return Truth(
        task=rec.task, bag=str(rec.bag), label=label, phases=rec.phases, generated=generated, split=rec.split, **truth
    )


def load_record(root, rec, generated: bool) -> tuple[Observation, Truth]:
    """Read one indexed bag (a reader ``EpisodeRecord``) into ``(observation, truth)``."""
    from .preprocess import PreprocessConfig
    from .reader import DatasetError, read_audio, read_depth, read_rgb

    cfg = PreprocessConfig()
    rgb = [read_rgb(p) for p in rec.rgb]
    depth_files = (
        rec.depth
        if rec.depth is not None
        else [L.depth_dir(root, rec.task, rec.bag) / (p.stem + L.DEPTH_EXT) for p in rec.rgb]
    )
    depth = [read_depth(p, cfg) for p in depth_files]
    for frames, files, what in ((rgb, rec.rgb, "RGB frame"), (depth, depth_files, "depth frame")):
        for a, p in zip(frames, files, strict=True):
            if a.shape[:2] != rgb[0].shape[:2]:
                raise DatasetError(
                    f"{what} {p} is {a.shape[1]}x{a.shape[0]}; expected {rgb[0].shape[1]}x{rgb[0].shape[0]} "
                    f"like {rec.rgb[0]}"
                )
    audio = None
    wav = L.audio_path(root, rec.task, rec.bag)
    if wav.exists():
        audio = (read_audio(wav, cfg).astype(np.float32) / np.float32(INT16_SCALE)).astype(np.float32)
    obs = Observation(
        task=rec.task,
        rgb=np.stack(rgb),
        depth=np.stack(depth).astype(np.uint16, copy=False),
        timestamps=np.asarray(rec.timestamps, dtype=np.float64),
        audio=audio,
        sample_rate=cfg.sample_rate,
    )
    return obs, _truth(rec, generated)
