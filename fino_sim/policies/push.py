"""Scripted push: close the gripper, drop behind the box, push it along +x onto the target zone."""
from __future__ import annotations

import numpy as np

from .base import Waypoint, down


def sample_params(rng: np.random.Generator) -> dict:
    return {
        "speed": float(rng.uniform(0.18, 0.28)),
        "push_speed": float(rng.uniform(0.05, 0.08)),
        # Contact height above the table. Below ~3 cm the box tipped over: seeds 24, 28, 34 and 44 of
        # the Baxter validation toppled at 2.55-2.8 cm (the range was 2.5-3.5) and pushed cleanly at a
        # fixed 3.2 and 3.8; the topple injection starts at 4 cm.
        "height": float(rng.uniform(0.031, 0.037)),
        "standoff": float(rng.uniform(0.03, 0.05)),
        "above": float(rng.uniform(0.05, 0.08)),
    }


def plan(layout: dict, p: dict, injection: dict | None) -> list[Waypoint]:
    box, target, depth = layout["box"], layout["target"], layout["half_depth"]
    table = layout["table_z"]
    mode = injection["mode"] if injection else None
    h = p["height"]
    speed = p["push_speed"]
    goal_x = target[0]
    if mode == "topple":
        h = injection["value"] / 100.0
        speed = 0.12
    if mode == "mislocalize":
        goal_x += injection["value"] / 100.0
    r = down(layout["yaw0"])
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
