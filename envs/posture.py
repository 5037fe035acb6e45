"""Inverse kinematics for the arm's ready pose.

robosuite's OSC keeps the arm near its reset joint configuration through null-space torques, so
the reset configuration decides which of the arm's many postures every motion of an episode
stays close to. Driving Baxter to the ready pose from robosuite's default configuration leaves a
forearm roll and an elbow at their limits (3-6 cm tracking error, measured); this module instead
picks a collision-free posture with the wrist joints near mid-range.
"""
from __future__ import annotations

import mujoco
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

#: Joint-limit margin (rad) kept by the solution.
MARGIN = 0.15
#: Random restarts after the two informed starts (fixed seed: the ready pose is part of the model).
RESTARTS = 40


def arm_joint_ranges(m, qpos_idx) -> tuple[np.ndarray, np.ndarray]:
    jids = [int(np.flatnonzero(m.jnt_qposadr == i)[0]) for i in qpos_idx]
    return m.jnt_range[jids, 0].copy(), m.jnt_range[jids, 1].copy()


def collides(m, d: mujoco.MjData, robot_bodies: set) -> bool:
    """Whether any robot geom penetrates anything (itself, the table, an object)."""
    mujoco.mj_forward(m, d)
    for c in d.contact[:d.ncon]:
        if c.dist < 0 and (m.geom_bodyid[c.geom1] in robot_bodies or m.geom_bodyid[c.geom2] in robot_bodies):
            return True
    return False


def ready_posture(m, d_now, qpos_idx, site: int, pos, rot: Rotation, ref, robot_bodies,
                  n_wrist: int = 3) -> np.ndarray:
    """Joint angles putting ``site`` at ``pos``/``rot``: collision-free, the last ``n_wrist``
    joints near mid-range, the rest near ``ref``. Raises if no start converges."""
    lo, hi = arm_joint_ranges(m, qpos_idx)
    span = hi - lo
    centre = (lo + hi) / 2
    d = mujoco.MjData(m)
    d.qpos[:] = d_now.qpos
    pos = np.asarray(pos, float)
    ref = np.clip(np.asarray(ref, float), lo + MARGIN + 1e-3, hi - MARGIN - 1e-3)
    wrist = np.zeros(len(lo))
    wrist[-n_wrist:] = 1.0

    def residual(q):
        d.qpos[qpos_idx] = q
        mujoco.mj_kinematics(m, d)
        r = Rotation.from_matrix(d.site_xmat[site].reshape(3, 3))
        # 1 cm ~ 0.1 rad ~ a tenth of a joint range off mid-range
        return np.r_[(d.site_xpos[site] - pos) * 100, (rot * r.inv()).as_rotvec() * 10,
                     (q - ref) / span * 0.5, (q - centre) / span * wrist]

    rng = np.random.default_rng(0)
    starts = [ref, np.clip(d_now.qpos[qpos_idx], lo + MARGIN + 1e-3, hi - MARGIN - 1e-3)]
    starts += [rng.uniform(lo + MARGIN, hi - MARGIN) for _ in range(RESTARTS)]
    best = None
    for q0 in starts:
        sol = least_squares(residual, q0, bounds=(lo + MARGIN, hi - MARGIN))
        r = residual(sol.x)
        if np.linalg.norm(r[:3]) > 0.2 or np.linalg.norm(r[3:6]) > 0.2:  # 2 mm, 1.1 deg
            continue
        d.qpos[qpos_idx] = sol.x
        if collides(m, d, robot_bodies):
            continue
        cost = float(np.sum(r[6:] ** 2))
        if best is None or cost < best[0]:
            best = (cost, sol.x.copy())
    if best is None:
        raise RuntimeError(f"no collision-free arm posture reaches the ready pose {np.round(pos, 3).tolist()}")
    return best[1]
