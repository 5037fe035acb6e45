"""Scripted pick-and-place: grasp a cube, carry it over the others' row, set it on the target."""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .base import Waypoint, down

if TYPE_CHECKING:
    from fino_sim.failures import Injection


def carry_plan(pick: np.ndarray, place: np.ndarray, half: float, yaw: float, p: dict, injection: Injection | None,
               carry_z: float, home: np.ndarray, release_z: float | None = None,
               place_yaw: float | None = None) -> list[Waypoint]:
    """Shared pick -> carry -> release -> retreat stages for cube tasks (place, put_in, put_on).

    ``pick``/``place`` are cube-centre positions; ``yaw``/``place_yaw`` the cube's yaw at the pick and
    at the place point (the gripper turns with it); ``carry_z`` the height of the cube centre in
    transit; ``release_z`` the cube-centre height at release (default: resting on the place point).
    """
    r = down(yaw)
    r_place = down(place_yaw if place_yaw is not None else yaw)
    mode = injection.mode if injection else None
    above = p["above"]
    wps = [
        Waypoint("reach", "approach", pick + [0, 0, half + above], r, -1.0, p["speed"]),
        Waypoint("descend", "approach", pick + [0, 0, 0.004], r, -1.0, p["slow"], hold=0.1),
        Waypoint("grasp", "manipulate", pick + [0, 0, 0.004], r, 1.0, p["slow"], hold=p["grip_time"]),
    ]
    if mode == "drop":
        h = injection.value_m
        lift = pick.copy()
        lift[2] = pick[2] - half + h + half
        wps += [
            Waypoint("lift", "manipulate", lift, r, 1.0, p["slow"]),
            Waypoint("slip", "manipulate", lift + [0.01, 0, 0], r, 1.0, p["slow"], hold=0.3, event="inject"),
        ]
    else:
        wps.append(Waypoint("lift", "manipulate", np.r_[pick[:2], carry_z], r, 1.0, p["slow"]))
    grip = 1.0
    rz = place[2] + 0.003 if release_z is None else release_z
    # 2 mm before lowering and before letting go: a cube set 5 mm off a 3 cm tower's axis can fall
    wps += [
        Waypoint("carry", "manipulate", np.r_[place[:2], carry_z], r_place, grip, p["speed"],
                 event="inject" if mode in ("collision", "mislocalize", "collapse", "spill") else None, tol=0.002),
        Waypoint("lower", "manipulate", np.r_[place[:2], rz], r_place, grip, p["slow"], hold=0.1, tol=0.002),
        Waypoint("release", "manipulate", np.r_[place[:2], rz], r_place, -1.0, p["slow"], hold=p["release_time"]),
        Waypoint("withdraw", "retreat", np.r_[place[:2], rz + above + half], r_place, -1.0, p["slow"]),
        Waypoint("home", "retreat", home, down(), -1.0, p["speed"]),
    ]
    return wps


def sample_params(rng: np.random.Generator) -> dict:
    """Trajectory speeds and heights (randomized so that two successes differ)."""
    return {
        "speed": float(rng.uniform(0.18, 0.28)),
        "slow": float(rng.uniform(0.08, 0.12)),
        "above": float(rng.uniform(0.06, 0.09)),
        "clear": float(rng.uniform(0.05, 0.08)),
        "grip_time": float(rng.uniform(0.45, 0.6)),
        "release_time": float(rng.uniform(0.3, 0.45)),
    }


def plan(layout: dict, p: dict, injection: Injection | None) -> list[Waypoint]:
    pick, target, half = layout["pick"], layout["target"], layout["half"]
    place = np.r_[target[:2], target[2] + half]
    carry_z = layout["obstacle_top"] + half + p["clear"]
    if injection and injection.mode == "collision":
        carry_z = layout["obstacle_top"] + half + injection.value_m
    if injection and injection.mode == "mislocalize":
        place = place + np.r_[layout["away"] * injection.value_m, 0.0]
    return carry_plan(pick, place, half, layout["yaw"], p, injection, carry_z, layout["home"], place_yaw=layout["yaw"])
