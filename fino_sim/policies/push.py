"""Scripted push: close the gripper, drop behind the box, push it along +x onto the target zone."""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .base import Waypoint, down

if TYPE_CHECKING:
    from fino_sim.failures import Injection

#: Speed of a topple push (m/s): with the contact high on the box, this fast tips it over.
TOPPLE_SPEED = 0.12


def sample_params(rng: np.random.Generator) -> dict:
    return {
        "speed": float(rng.uniform(0.18, 0.28)),
        "push_speed": float(rng.uniform(0.05, 0.08)),
        # Contact height above the table: pushed lower than ~3 cm a light tall box tips over (Baxter
        # seed 24, tests/test_labels.py); the topple injection starts at 4 cm.
        "height": float(rng.uniform(0.031, 0.037)),
        "standoff": float(rng.uniform(0.03, 0.05)),
        "above": float(rng.uniform(0.05, 0.08)),
    }


def plan(layout: dict, p: dict, injection: Injection | None) -> list[Waypoint]:
    box, target, depth = layout["box"], layout["target"], layout["half_depth"]
    table = layout["table_z"]
    mode = injection.mode if injection else None
    h = p["height"]
    speed = p["push_speed"]
    goal_x = target[0]
    if mode == "topple":
        h = injection.value_m
        speed = TOPPLE_SPEED
    if mode == "mislocalize":
        goal_x += injection.value_m
    r = down()
    behind = np.r_[box[0] - depth - p["standoff"] - 0.01, box[1], table + h]
    contact = np.r_[box[0] - depth - 0.012, box[1], table + h]
    end = np.r_[goal_x - depth - 0.012, box[1], table + h]
    ev = "inject" if mode else None
    return [
        Waypoint("close", "approach", layout["home"], r, 1.0, p["speed"], hold=0.3),
        Waypoint("reach", "approach", behind + [0, 0, layout["box_height"] + p["above"] - h], r, 1.0, p["speed"]),
        Waypoint("descend", "approach", behind, r, 1.0, p["speed"] * 0.5),
        Waypoint("contact", "manipulate", contact, r, 1.0, speed, event=ev),
        Waypoint("push", "manipulate", end, r, 1.0, speed),
        Waypoint("back_off", "retreat", end - [0.06, 0, 0], r, 1.0, p["speed"] * 0.5),
        Waypoint("lift", "retreat", end - [0.06, 0, -layout["box_height"] - p["above"]], r, 1.0, p["speed"]),
        Waypoint("home", "retreat", layout["home"], r, -1.0, p["speed"]),
    ]
