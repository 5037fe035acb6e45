"""Failure specifications: which mode, how severe, and the physical magnitude that severity maps to."""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from .config import MODES, check_mode

_ALL_MODES = sorted({m for modes in MODES.values() for m in modes})

#: (task, mode) -> (parameter, unit, value at severity 0, value at severity 1).
#: Severity maps linearly between the two; the numbers are chosen so that 1.0 fails reliably
#: and small severities are near misses (see README, validation table).
MAGNITUDES: dict[tuple[str, str], tuple[str, str, float, float]] = {
    ("push", "mislocalize"): ("target overshoot", "cm", 1.0, 9.0),
    ("push", "collision"): ("obstacle offset from push path", "cm", 9.0, 0.0),
    ("push", "topple"): ("contact height above table", "cm", 4.0, 11.0),
    ("place", "drop"): ("height at which the grip fails", "cm", 3.0, 12.0),
    ("place", "collision"): ("carry height above cube tops", "cm", 4.0, -2.0),
    ("place", "mislocalize"): ("placement offset", "cm", 1.0, 8.0),
    ("pour", "spill"): ("pour offset from target cup", "cm", 2.0, 12.0),
    ("pour", "drop"): ("height at which the grip fails", "cm", 3.0, 12.0),
    ("pour", "collision"): ("carry height above target cup rim", "cm", 4.0, -4.0),
    ("put_in", "mislocalize"): ("placement offset from container", "cm", 1.0, 9.0),
    ("put_in", "drop"): ("height at which the grip fails", "cm", 3.0, 12.0),
    ("put_in", "collision"): ("carry height above container rim", "cm", 4.0, -3.0),
    ("put_on", "collapse"): ("placement offset from tower axis", "cm", 0.5, 2.4),
    ("put_on", "drop"): ("height at which the grip fails", "cm", 3.0, 12.0),
    ("put_on", "collision"): ("carry height above tower top", "cm", 4.0, -3.0),
}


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
