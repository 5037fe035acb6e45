"""Scripted pour: grip the cup, lift, move beside the target cup, tilt it, untilt, put it back.

Two grips: ``plan`` grips a tab from above and tilts the cup about its lip (Panda); ``plan_side``
grips a side lug with the gripper pointing forward and 15 deg down, and turns the cup with the wrist
roll alone (Baxter, whose wrist cannot reach a 120 deg tilt from above; found by an inverse-kinematics
search).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from .base import Waypoint, down

if TYPE_CHECKING:
    from fino_sim.failures import Injection

#: Top grip: height of the pivoting lip above the target cup's rim during the pour, high enough that
#: Panda's wrist (link6) clears the table at full tilt (lower, it strikes the table: the loudest sound
#: of the episode).
LIP_ABOVE_RIM = 0.095
#: Top grip: the cup tilts about world x, perpendicular to the fingers (which close along world y).
TILT_AXIS = np.array([1.0, 0.0, 0.0])


def sample_params(rng: np.random.Generator) -> dict:
    return {
        "speed": float(rng.uniform(0.16, 0.24)),
        "slow": float(rng.uniform(0.08, 0.11)),
        "above": float(rng.uniform(0.05, 0.08)),
        "clear": float(rng.uniform(0.04, 0.06)),
        "tilt": float(rng.uniform(2.1, 2.4)),          # rad, final pour angle
        "tilt_time": float(rng.uniform(1.6, 2.2)),     # s
        "pour_hold": float(rng.uniform(0.8, 1.2)),
        "grip_time": float(rng.uniform(0.45, 0.6)),
        "release_time": float(rng.uniform(0.3, 0.45)),
    }


def _lift(at: np.ndarray, lift_z: float, r, p: dict, injection: Injection | None) -> list[Waypoint]:
    """Lift the gripped cup to ``lift_z``; with a drop injection, lift by its value and slip there."""
    if injection and injection.mode == "drop":
        lift = at + [0, 0, injection.value_m]
        return [Waypoint("lift", "manipulate", lift, r, 1.0, p["slow"]),
                Waypoint("slip", "manipulate", lift + [0.01, 0, 0], r, 1.0, p["slow"], hold=0.3, event="inject")]
    return [Waypoint("lift", "manipulate", np.r_[at[:2], lift_z], r, 1.0, p["slow"])]


def plan(layout: dict, p: dict, injection: Injection | None) -> list[Waypoint]:
    tab, home, lip_vec = layout["tab"], layout["home"], layout["lip_vec"]
    mode = injection.mode if injection else None
    axis = TILT_AXIS
    r = down()
    # The pour pivots about the cup's lip, held still above the target cup's mouth.
    lip = np.r_[layout["target"][:2] + [0.0, 0.02], layout["target_rim"] + LIP_ABOVE_RIM]
    if mode == "spill":
        lip[:2] += layout["away"] * injection.value_m
    angles = np.linspace(0.7, p["tilt"], 7)
    grip_at = [lip - Rotation.from_rotvec(axis * a).apply(lip_vec) for a in angles]
    clear_z = grip_at[0][2] + 0.03      # the cup's bottom well above the target's rim
    carry_z = clear_z
    if mode == "collision":
        # Carried level at the injected height from the lift on, the cup strikes the target's wall
        # side-on and pushes it over the table. A carry descending from the clean height would come
        # down on the target's rim and press it into the table with the arm's stiffness (hundreds of N
        # of normal force). After the pour the cup rises to the clean height and returns there.
        carry_z = layout["target_rim"] + layout["grip_to_bottom"] + injection.value_m
    above_start = np.r_[grip_at[0][:2], carry_z]
    wps = [
        Waypoint("reach", "approach", tab + [0, 0, p["above"]], r, -1.0, p["speed"]),
        Waypoint("descend", "approach", tab, r, -1.0, p["slow"], hold=0.1),
        Waypoint("grasp", "manipulate", tab, r, 1.0, p["slow"], hold=p["grip_time"]),
    ]
    wps += _lift(tab, carry_z if mode == "collision" else clear_z, r, p, injection)
    wps.append(Waypoint("carry", "manipulate", above_start, r, 1.0, p["speed"] * 0.7,
                        event="inject" if mode in ("spill", "collision") else None))
    dt_tilt = p["tilt_time"] / (len(angles) - 1)
    for k, (a, g) in enumerate(zip(angles, grip_at, strict=True)):
        wps.append(Waypoint("tilt", "manipulate", g, down(tilt=a, tilt_axis=axis), 1.0, p["slow"],
                            min_time=dt_tilt if k else 0.8, hold=p["pour_hold"] if k == len(angles) - 1 else 0.0))
    for a, g in zip(angles[-2::-2], grip_at[-2::-2], strict=True):
        wps.append(Waypoint("untilt", "manipulate", g, down(tilt=a, tilt_axis=axis), 1.0, p["slow"], min_time=0.25))
    wps += [
        Waypoint("raise", "manipulate", np.r_[grip_at[0][:2], clear_z], r, 1.0, p["slow"]),
        Waypoint("return", "manipulate", np.r_[tab[:2], clear_z], r, 1.0, p["speed"] * 0.7),
        Waypoint("lower", "manipulate", tab + [0, 0, 0.004], r, 1.0, p["slow"], hold=0.1),
        Waypoint("release", "manipulate", tab + [0, 0, 0.004], r, -1.0, p["slow"], hold=p["release_time"]),
        Waypoint("withdraw", "retreat", tab + [0, 0, p["above"]], r, -1.0, p["slow"]),
        Waypoint("home", "retreat", home, r, -1.0, p["speed"]),
    ]
    return wps


def plan_side(layout: dict, p: dict, injection: Injection | None) -> list[Waypoint]:
    """Side grip: the roll axis is the gripper's approach axis ``app`` (``envs.pour.APP_SIDE``), through the lug."""
    grip, app, r, home = layout["grip"], layout["app"], layout["side_rot"], layout["home"]
    mode = injection.mode if injection else None
    lip_rel = layout["lip_rel"]          # source lip relative to the grip point, cup upright
    # Grip point such that, turned by 105 deg (when the beads run), the lip is 2.5 cm above the
    # target cup's centre.
    lip_goal = np.r_[layout["target"][:2], layout["target_rim"] + 0.025]
    sign = layout["roll_sign"]
    pour_at = lip_goal - Rotation.from_rotvec(app * sign * np.deg2rad(105)).apply(lip_rel)
    if mode == "spill":
        pour_at[:2] += app[:2] * injection.value_m
    safe_z = max(pour_at[2], layout["target_rim"] + layout["grip_to_bottom"] + 0.03)
    carry_z = safe_z
    if mode == "collision":
        carry_z = layout["target_rim"] + layout["grip_to_bottom"] + injection.value_m
    back = grip - app * 0.08
    wps = [
        Waypoint("reach", "approach", back + [0, 0, p["above"]], r, -1.0, p["speed"]),
        Waypoint("align", "approach", back, r, -1.0, p["slow"]),
        Waypoint("insert", "approach", grip, r, -1.0, p["slow"], hold=0.1),
        Waypoint("grasp", "manipulate", grip, r, 1.0, p["slow"], hold=p["grip_time"]),
    ]
    wps += _lift(grip, max(carry_z, safe_z), r, p, injection)
    wps.append(Waypoint("carry", "manipulate", np.r_[pour_at[:2], carry_z], r, 1.0, p["speed"] * 0.7,
                        event="inject" if mode in ("spill", "collision") else None))
    if carry_z != pour_at[2]:
        wps.append(Waypoint("descend", "manipulate", pour_at, r, 1.0, p["slow"]))
    angles = np.linspace(0.5, p["tilt"], 7)
    dt_tilt = 1.5 * p["tilt_time"] / (len(angles) - 1)  # Baxter's wrist roll lags ~30 deg at the top grip's pace
    turned = [Rotation.from_rotvec(app * sign * a) * r for a in angles]
    for k, rk in enumerate(turned):
        wps.append(Waypoint("tilt", "manipulate", pour_at, rk, 1.0, p["slow"], min_time=dt_tilt if k else 0.5,
                            hold=p["pour_hold"] if k == len(angles) - 1 else 0.0))
    for rk in turned[-2::-2]:
        wps.append(Waypoint("untilt", "manipulate", pour_at, rk, 1.0, p["slow"], min_time=0.25))
    wps += [
        Waypoint("raise", "manipulate", np.r_[pour_at[:2], safe_z], r, 1.0, p["slow"]),
        Waypoint("return", "manipulate", np.r_[grip[:2], safe_z], r, 1.0, p["speed"] * 0.7),
        Waypoint("lower", "manipulate", grip + [0, 0, 0.004], r, 1.0, p["slow"], hold=0.1),
        Waypoint("release", "manipulate", grip + [0, 0, 0.004], r, -1.0, p["slow"], hold=p["release_time"]),
        Waypoint("withdraw", "retreat", back + [0, 0, 0.004], r, -1.0, p["slow"]),
        Waypoint("home", "retreat", home, r, -1.0, p["speed"]),
    ]
    return wps
