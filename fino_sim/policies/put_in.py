"""Scripted put-in: pick a cube and release it over a container already heaped with cubes."""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .place import carry_plan, sample_params  # noqa: F401  (same stage structure and parameters)

if TYPE_CHECKING:
    from fino_sim.failures import Injection


def plan(layout: dict, p: dict, injection: Injection | None) -> list:
    pick, half = layout["pick"], layout["half"]
    rim = layout["rim_z"]
    drop_z = max(rim, layout["heap_top"]) + half + 0.02
    place = np.r_[layout["container_xy"], drop_z]
    carry_z = rim + half + p["clear"]
    if injection and injection.mode == "collision":
        carry_z = rim + half + injection.value_m
    if injection and injection.mode == "mislocalize":
        place = place + np.r_[layout["away"] * injection.value_m, 0.0]
    return carry_plan(pick, place, half, layout["yaw"], p, injection, carry_z, layout["home"], release_z=place[2])
