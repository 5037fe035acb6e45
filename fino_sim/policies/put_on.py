"""Scripted put-on-top: pick a cube and set it on top of a cube or a small tower."""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .place import carry_plan, sample_params  # noqa: F401  (same stage structure and parameters)

if TYPE_CHECKING:
    from fino_sim.failures import Injection


def plan(layout: dict, p: dict, injection: Injection | None) -> list:
    pick, half = layout["pick"], layout["half"]
    top = layout["tower_top"]
    place = np.r_[layout["tower_xy"], top + half]
    carry_z = top + half + p["clear"]
    if injection and injection.mode == "collision":
        carry_z = top + half + injection.value_m
    if injection and injection.mode == "collapse":
        place = place + np.r_[layout["away"] * injection.value_m, 0.0]
    return carry_plan(pick, place, half, layout["yaw"], p, injection, carry_z, layout["home"],
                      release_z=place[2] + 0.004, place_yaw=layout["tower_yaw"])
