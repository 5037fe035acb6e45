"""The detector protocol: what ``fino-sim eval`` calls, how a detector is named, and how its output is checked.

A detector is any object with

* ``predict(obs) -> float``: p(failure) in [0, 1] for a whole episode's
  :class:`~fino_sim.data.episodes.Observation` (task, rgb, depth, timestamps, audio, sample_rate);
* optionally ``predict_partial(obs, t, rng) -> float``: p(failure) from what was observed up to time
  ``t`` (seconds, the episode's clock). The bench passes ``obs.until(t)``, so the frames and audio it
  receives end at ``t``; ``rng`` is a seeded :class:`numpy.random.Generator` for any random choice
  (e.g. which frames to look at), so the same seed gives the same scores. Without it, the bench calls
  ``predict`` on the truncated observation once per time.

On the command line a detector is named by a FINO-Net checkpoint path (``runs/sim/best.pt``), by
``module:attr`` (a class or a factory called without arguments, or with ``device=`` when it takes
one; or an object that already has ``predict``), or by the name of a reference detector
(``always-failure``, ``audio-energy``).
"""

from __future__ import annotations

import hashlib
import importlib
import inspect
import math
from pathlib import Path
from typing import Any, Optional, Protocol, runtime_checkable

import numpy as np

__all__ = [
    "Detector",
    "DetectorError",
    "check_score",
    "load_detector",
    "detector_name",
    "has_partial",
    "REFERENCE_DETECTORS",
]

#: Short names of the reference detectors -> ``module:attr``.
REFERENCE_DETECTORS = {
    "always-failure": "fino_sim.eval.reference:AlwaysFailure",
    "audio-energy": "fino_sim.eval.reference:AudioEnergy",
}
CHECKPOINT_SUFFIXES = (".pt", ".pth", ".ckpt")


@runtime_checkable
class Detector(Protocol):
    def predict(self, obs) -> float:
        """p(failure) in [0, 1] for one whole episode."""


class DetectorError(RuntimeError):
    """A detector raised, or returned something that is not a probability, on one episode (named in the message)."""

    def __init__(self, message: str, episode: Optional[str] = None, call: Optional[str] = None):
        super().__init__(message)
        self.episode, self.call = episode, call


def check_score(value: Any, where: str) -> float:
    """``value`` as a float p(failure), or DetectorError naming ``where`` (episode and call) and what came back.

    Accepted: a real number (int, float, numpy scalar) or a one-element numpy array / torch tensor,
    finite and in [0, 1]. Rejected: bool, None, strings, sequences, arrays of another size, NaN, inf.
    """
    v = value
    if hasattr(v, "detach") and hasattr(v, "numel"):  # torch tensor, without importing torch
        if v.numel() != 1:
            raise DetectorError(
                f"{where} returned a tensor of shape {tuple(v.shape)}; expected one p(failure) in [0, 1]"
            )
        v = v.detach().cpu().reshape(-1)[0].item()
    elif isinstance(v, np.ndarray):
        if v.size != 1:
            raise DetectorError(f"{where} returned an array of shape {v.shape}; expected one p(failure) in [0, 1]")
        v = v.reshape(-1)[0].item()
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise DetectorError(
            f"{where} returned {type(value).__name__} {value!r:.80}; expected a float p(failure) in [0, 1]"
        )
    v = float(v)
    if not math.isfinite(v):
        raise DetectorError(f"{where} returned {v}; expected a finite p(failure) in [0, 1]")
    if not 0.0 <= v <= 1.0:
        raise DetectorError(f"{where} returned {v}, outside [0, 1]; expected a probability of failure")
    return v


def has_partial(detector) -> bool:
    return callable(getattr(detector, "predict_partial", None))


def detector_name(detector) -> str:
    name = getattr(detector, "name", None)
    return name if isinstance(name, str) and name else type(detector).__name__


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _resolve_attr(spec: str):
    module_name, _, attr = spec.partition(":")
    if not module_name or not attr:
        raise ValueError(
            f"detector {spec!r}: expected 'module:attr' (e.g. mypkg.detectors:MyDetector), "
            f"a checkpoint path, or one of {', '.join(REFERENCE_DETECTORS)}"
        )
    try:
        obj = importlib.import_module(module_name)
    except ImportError as e:
        raise ValueError(f"detector {spec!r}: cannot import module {module_name!r} ({e})") from e
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"detector {spec!r}: module {module_name!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    return obj


def _instantiate(obj, spec: str, device: str):
    if callable(getattr(obj, "predict", None)) and not inspect.isclass(obj):
        return obj
    if not callable(obj):
        raise ValueError(
            f"detector {spec!r} is a {type(obj).__name__}, neither a detector (with predict) nor a class or factory"
        )
    try:
        params = inspect.signature(obj).parameters
    except (TypeError, ValueError):
        params = {}
    kwargs = {"device": device} if "device" in params else {}
    det = obj(**kwargs)
    if not callable(getattr(det, "predict", None)):
        raise ValueError(
            f"detector {spec!r} made a {type(det).__name__} without a predict(obs) method; "
            "a detector needs predict(obs) -> p(failure)"
        )
    return det


def load_detector(spec, device: str = "cpu") -> tuple[Any, dict]:
    """``(detector, identity)`` for ``spec``: a detector object, a checkpoint path, ``module:attr`` or a reference name.

    ``identity`` is what a report records: the spec as given, the kind (``checkpoint``, ``python``,
    ``reference``, ``object``), the name, whether it has ``predict_partial`` and, for a checkpoint, its
    SHA-256 and training config.
    """
    if not isinstance(spec, (str, Path)):
        if not callable(getattr(spec, "predict", None)):
            raise ValueError(f"detector {spec!r} has no predict(obs) method")
        det, ident = spec, {"spec": repr(spec)[:200], "kind": "object"}
    else:
        text = str(spec)
        path = Path(text)
        if text in REFERENCE_DETECTORS:
            det = _instantiate(_resolve_attr(REFERENCE_DETECTORS[text]), text, device)
            ident = {"spec": text, "kind": "reference"}
        elif path.suffix in CHECKPOINT_SUFFIXES or (path.is_file() and ":" not in text):
            if not path.is_file():
                raise FileNotFoundError(f"detector checkpoint {path} does not exist")
            from .finonet import FinoNetDetector

            det = FinoNetDetector(path, device=device)
            ident = {
                "spec": text,
                "kind": "checkpoint",
                "path": str(path.resolve()),
                "sha256": _sha256(path),
                "modalities": list(det.modalities),
                "config": det.config_dict(),
                "fino_sim_version": det.ckpt.get("fino_sim_version"),
            }
        else:
            det = _instantiate(_resolve_attr(text), text, device)
            ident = {"spec": text, "kind": "reference" if text in REFERENCE_DETECTORS.values() else "python"}
    ident["name"] = detector_name(det)
    ident["predict_partial"] = has_partial(det)
    params = getattr(det, "params", None)
    if callable(params):
        ident["params"] = params()
    return det, ident
