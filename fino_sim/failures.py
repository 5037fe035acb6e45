"""Failure specifications: which mode, how severe, and the physical magnitude that severity maps to."""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from .config import MODES, check_mode
from .tasks import REGISTRY

_ALL_MODES = sorted({m for modes in MODES.values() for m in modes})

#: (task, mode) -> (parameter, unit, value at severity 0, value at severity 1), from the task registry.
#: Severity maps linearly between the two.
MAGNITUDES: dict[tuple[str, str], tuple[str, str, float, float]] = {
    (name, m): (mode.param, mode.unit, mode.at_0, mode.at_1)
    for name, task in REGISTRY.items() for m, mode in task.modes.items()
}

#: Centimetres per metre: magnitudes are stated and recorded in cm, the experts work in metres.
CM_PER_M = 100.0


@dataclass(frozen=True)
class FailureSpec:
    """A failure to inject: ``mode`` (e.g. ``"drop"``) and ``severity`` in [0, 1]."""

    mode: str
    severity: float = 1.0

    def __post_init__(self):
        if not isinstance(self.mode, str) or self.mode not in _ALL_MODES:
            raise ValueError(f"unknown failure mode {self.mode!r}; valid modes: {', '.join(_ALL_MODES)}")
        sev = float(self.severity)
        if not (0.0 <= sev <= 1.0) or math.isnan(sev):
            raise ValueError(f"severity must be in [0, 1], got {self.severity!r}")
        object.__setattr__(self, "severity", sev)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict | None) -> "FailureSpec | None":
        return None if d is None else cls(d["mode"], d["severity"])

    def magnitude(self, task: str) -> dict:
        """The physical value this spec means for ``task``: {"param", "unit", "value"}."""
        check_mode(task, self.mode)
        param, unit, lo, hi = MAGNITUDES[(task, self.mode)]
        return {"param": param, "unit": unit, "value": round(lo + (hi - lo) * self.severity, 4)}

    def magnitude_m(self, task: str) -> float:
        """The recorded magnitude (:meth:`magnitude`, rounded to 1e-4 cm) in metres: what the experts use."""
        return self.magnitude(task)["value"] / CM_PER_M


@dataclass(frozen=True)
class Injection:
    """What an expert is told to do wrong: the failure ``mode`` and its magnitude ``value_m`` in metres."""

    mode: str
    value_m: float

    @classmethod
    def of(cls, spec: FailureSpec | None, task: str) -> Injection | None:
        return None if spec is None else cls(spec.mode, spec.magnitude_m(task))
