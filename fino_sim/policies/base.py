"""Scripted experts: a list of named-stage waypoints turned into absolute end-effector targets.

Action (7,) = [x, y, z, rotation vector (3), gripper]; gripper -1 opens, +1 closes.
Every waypoint belongs to one of the phases ``approach``, ``manipulate``, ``retreat``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

PHASES = ("approach", "manipulate", "retreat")

#: End effector pointing down, fingers closing along world y (both robots' grip-site frames).
R_DOWN = Rotation.from_matrix(np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]))


def down(yaw: float = 0.0, tilt: float = 0.0, tilt_axis=(0.0, 1.0, 0.0)) -> Rotation:
    """Gripper pointing down, turned by ``yaw`` about world z, then tilted about a world axis."""
    r = Rotation.from_rotvec([0.0, 0.0, yaw]) * R_DOWN
    if tilt:
        r = Rotation.from_rotvec(np.asarray(tilt_axis, float) * tilt) * r
    return r


@dataclass
class Waypoint:
    """Move to ``pos``/``rot`` at ``speed`` (m/s), then hold ``hold`` seconds; ``grip`` throughout."""

    stage: str                 # a name for people: "lift", "tilt", ...
    phase: str                 # approach | manipulate | retreat
    pos: np.ndarray
    rot: Rotation
    grip: float = -1.0
    speed: float = 0.25
    hold: float = 0.0
    min_time: float = 0.0      # lower bound on the move's duration (slow rotations)
    event: str | None = None   # marks an injected perturbation starting with this waypoint
    tol: float | None = None   # position tolerance before moving on (default: the expert's)

    def __post_init__(self):
        if self.phase not in PHASES:
            raise ValueError(f"phase must be one of {PHASES}, got {self.phase!r}")
        self.pos = np.asarray(self.pos, float)


class Expert:
    """Plays a waypoint list at the control rate, closed-loop on the end-effector position.

    Each move is interpolated (smoothstep) over its nominal duration; the next waypoint starts
    once the hold is over and the end effector is within ``tol`` of the target (or after
    ``max_wait`` seconds). Stage and phase start times are recorded as they happen.
    """

    settle_time = 1.0  # seconds of stillness after the plan, so outcomes are physically settled
    tol = 0.006
    max_wait = 1.0
    ki = 0.15
    settled_speed = 0.02  # m/s

    def __init__(self, waypoints: list[Waypoint], start_pos, start_rot: Rotation, dt: float):
        if not waypoints:
            raise ValueError("an expert needs at least one waypoint")
        self.waypoints = waypoints
        self.dt = dt
        self.t = 0.0
        self.stage_log: list[tuple[float, str, str]] = []
        self.marks: dict[str, float] = {}
        self._i = -1
        self._from = (np.asarray(start_pos, float), start_rot)
        self._done_at = None
        self._bias = np.zeros(3)
        #: vertical integral action on/off; a task turns it off while the held object rests on its
        #: support, where the height residual is the object's, not the arm's, and integrating it
        #: pushes the support down (the horizontal residual is still integrated: it centres the object)
        self.integrate_z = True
        self._last_eef = None
        self._next(0.0)

    def _next(self, t: float) -> None:
        if self._i >= 0:
            w = self.waypoints[self._i]
            self._from = (w.pos, w.rot)
        self._i += 1
        if self._i >= len(self.waypoints):
            self._done_at = t
            return
        w = self.waypoints[self._i]
        p0, r0 = self._from
        ang = (w.rot * r0.inv()).magnitude()
        self._move = max(np.linalg.norm(w.pos - p0) / w.speed, ang / 1.2, w.min_time, self.dt)
        self._t_start = t
        self._slerp = Slerp([0.0, 1.0], Rotation.concatenate([r0, w.rot]))
        self.stage_log.append((round(t, 4), w.stage, w.phase))
        if w.event and w.event not in self.marks:
            self.marks[w.event] = round(t, 4)

    @property
    def done(self) -> bool:
        return self._done_at is not None and self.t >= self._done_at + self.settle_time

    @property
    def phase(self) -> str:
        return self.stage_log[-1][2]

    def act(self, eef_pos=None) -> np.ndarray:
        t = self.t
        if self._done_at is None:
            w = self.waypoints[self._i]
            elapsed = t - self._t_start
            reached = eef_pos is None or np.linalg.norm(np.asarray(eef_pos) - w.pos) < (w.tol or self.tol)
            if elapsed >= self._move + w.hold and (reached or elapsed >= self._move + w.hold + self.max_wait):
                self._next(t)
        if self._done_at is None:
            w = self.waypoints[self._i]
            p0, _ = self._from
            a = min(1.0, (t - self._t_start) / self._move)
            a = a * a * (3 - 2 * a)  # smoothstep: no velocity jumps at waypoints
            pos, rot, grip = p0 + (w.pos - p0) * a, self._slerp(a), w.grip
            settled = (eef_pos is not None and t - self._t_start >= self._move
                       and self._speed(eef_pos) < self.settled_speed)
            if settled:
                # integral action on the steady residual (robosuite's OSC leaves Baxter short of its
                # targets), only once the arm has settled: integrating its lag makes it overshoot
                step = self.ki * (w.pos - np.asarray(eef_pos))
                step[2] *= self.integrate_z
                self._bias = np.clip(self._bias + step, -0.03, 0.03)
            pos = pos + self._bias
        else:
            w = self.waypoints[-1]
            pos, rot, grip = w.pos, w.rot, w.grip
        self.t = t + self.dt
        if eef_pos is not None:
            self._last_eef = np.asarray(eef_pos, float).copy()
        return np.concatenate([pos, rot.as_rotvec(), [grip]]).astype(np.float32)

    def _speed(self, eef_pos) -> float:
        if self._last_eef is None:
            return np.inf
        return float(np.linalg.norm(np.asarray(eef_pos) - self._last_eef)) / self.dt

    def phases(self, end: float) -> dict[str, tuple[float, float]]:
        """Phase name -> (start, end) seconds; retreat extends to the episode's end."""
        return phase_spans(self.stage_log, end)


def phase_spans(stage_log, end: float) -> dict[str, tuple[float, float]]:
    """Phase name -> (start, end) seconds from a stage log of (start, stage, phase); the last phase
    reached runs to ``end``."""
    starts = {}
    for t0, _, ph in stage_log:
        starts.setdefault(ph, t0)
    names = [p for p in PHASES if p in starts]
    out = {}
    for k, ph in enumerate(names):
        nxt = starts[names[k + 1]] if k + 1 < len(names) else end
        out[ph] = (round(starts[ph], 4), round(nxt, 4))
    return out
