"""Outcome checks computed from simulation state: who touches whom, drops, displacement, tilt.

Every detector turns a physical observation into a timed event; labels are built from these
events only (never from what was injected).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def tilt_deg(xmat: np.ndarray) -> float:
    """Angle between a body's z axis and world up, degrees."""
    return float(np.degrees(np.arccos(np.clip(xmat[2, 2], -1.0, 1.0))))


def touching(model, data, body_ids: np.ndarray) -> np.ndarray:
    """Bodies in contact with any of ``body_ids`` right now (vectorised over data.contact)."""
    n = data.ncon
    if n == 0:
        return np.empty(0, int)
    b1 = model.geom_bodyid[data.contact.geom1[:n]]
    b2 = model.geom_bodyid[data.contact.geom2[:n]]
    m1 = np.isin(b1, body_ids)
    m2 = np.isin(b2, body_ids)
    return np.unique(np.concatenate([b2[m1], b1[m2]]))


@dataclass
class DropMonitor:
    """An object leaves the fingers while the gripper is still commanded closed, and falls more
    than ``min_fall`` before it lands: a drop (a commanded release that misses is not a drop).

    The onset is the moment the fingers last touched it (the grip was lost).
    """

    body: int
    min_fall: float = 0.05
    held: bool = False
    release: tuple | None = None     # (t, z) at the last loss of grip
    events: list = field(default_factory=list)

    def update(self, t, z, finger_contact: bool, other_contact: bool, grip_closed: bool) -> None:
        if finger_contact:
            self.held = True
            self.release = None
            return
        if self.held:
            self.held = False
            self.release = (t, z) if grip_closed else None
        if self.release is not None and other_contact:
            t0, z0 = self.release
            if z0 - z > self.min_fall:
                self.events.append({"time": t0, "type": "drop", "fall_m": round(z0 - z, 4), "landed_at": round(t, 4)})
            self.release = None


@dataclass
class DisplacementMonitor:
    """A body that should stay put moved: onset is the first time it moved more than ``onset_m``."""

    name: str
    home: np.ndarray
    onset_m: float = 0.005
    onset_deg: float = 5.0
    first_move: float | None = None
    max_disp: float = 0.0
    max_tilt: float = 0.0

    def update(self, t, pos, xmat) -> None:
        d = float(np.linalg.norm(pos[:2] - self.home[:2]))
        tilt = tilt_deg(xmat)
        self.max_disp = max(self.max_disp, d)
        self.max_tilt = max(self.max_tilt, tilt)
        if self.first_move is None and (d > self.onset_m or tilt > self.onset_deg):
            self.first_move = t


@dataclass
class SettleTracker:
    """The last time a body moved faster than ``speed`` (m/s): when its final pose was reached."""

    speed: float = 0.02
    last_motion: float = 0.0
    prev: np.ndarray | None = None

    def update(self, t, pos, dt) -> None:
        if self.prev is not None and np.linalg.norm(pos - self.prev) / dt > self.speed:
            self.last_motion = t
        self.prev = pos.copy()


def runaway(data, speed_limit: float = 10.0) -> str | None:
    """Why the physics state is unusable (NaN, or a body faster than ``speed_limit`` m/s), or None.

    10 m/s is far above anything a tabletop scene produces (a 1 m fall reaches 4.4 m/s).
    """
    if not (np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))):
        return "NaN in simulation state"
    v = float(np.max(np.linalg.norm(data.cvel[:, 3:], axis=1))) if data.cvel.size else 0.0
    if v > speed_limit:
        return f"body speed {v:.1f} m/s exceeds bound {speed_limit} m/s"
    return None
