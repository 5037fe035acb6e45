"""Pick & place (FAILURE action folder ``place``)."""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .base import WORKSPACE, FinoTaskEnv
from .physics import DisplacementMonitor, DropMonitor, SettleTracker, tilt_deg
from .scene import TABLE_TOP_Z, box, marker

CUBE_COLOURS = {"pick": (0.8, 0.12, 0.1), "row0": (0.15, 0.6, 0.2), "row1": (0.15, 0.3, 0.75)}


class PickPlaceEnv(FinoTaskEnv):
    """Pick a cube and place it on a target mark beside the other cubes.

    **Task.** Three cubes stand on a white table: the red one is picked, carried over the
    green cube (which stands between it and the target) and set down on a blue target mark next
    to the blue cube.

    **Randomization (per seed).** Workspace offset (±2 cm), each cube's position (±1 cm) and yaw
    (±15°), cube size (2.8–3.2 cm; Baxter's parallel gripper opens to ~3.7 cm), mass (40–90 g), friction
    (0.7–1.1), colour jitter; expert
    speeds, approach and carry heights; lighting, table tint and a small camera jitter.

    **Success.** The cube rests upright within 3 cm of the target and the other cubes moved less
    than 2 cm.

    **Failures (detected from physics).** ``drop`` — the cube left the fingers and fell more than
    5 cm; ``collision`` — another cube was pushed more than 2 cm (or tipped over 20°);
    ``mislocalization`` — the cube came to rest more than 3 cm from the target.
    Injectable modes: ``drop`` (grip released in transport at a height), ``collision`` (carry
    height below the green cube's top), ``mislocalize`` (placement offset from the target).
    """

    task_name = "place"

    def _bodies(self):
        return [box(n, (0.015,) * 3, 0.06, rgba=(*c, 1), material="wood", pos=(0.3 + 0.1 * i, 0.6, 0.9))
                for i, (n, c) in enumerate(CUBE_COLOURS.items())]

    def _markers(self):
        return [marker("target_mark", (0.03, 0.03), (0.0, 0.0, TABLE_TOP_Z + 0.0006))]

    def _initialize(self, rng):
        c = WORKSPACE + rng.uniform(-0.02, 0.02, 2)
        halves = {}
        rand = {}
        for n, col in CUBE_COLOURS.items():
            half = rng.uniform(0.014, 0.016)
            halves[n] = half
            rgba = np.r_[np.clip(np.array(col) + rng.uniform(-0.08, 0.08, 3), 0, 1), 1.0]
            mass, fr = rng.uniform(0.04, 0.09), rng.uniform(0.7, 1.1)
            self._set_box(n, (half,) * 3, mass, rgba, fr)
            rand[n] = {"half_m": round(half, 4), "mass_kg": round(mass, 4), "friction": round(fr, 3)}
        spots = {"pick": c + [-0.10, -0.05], "row0": c + [0.0, -0.05], "row1": c + [0.10, 0.04]}
        yaws = {}
        for n, xy in spots.items():
            xy = xy + rng.uniform(-0.01, 0.01, 2)
            yaws[n] = rng.uniform(-0.26, 0.26)
            quat = Rotation.from_rotvec([0, 0, yaws[n]]).as_quat(scalar_first=True)
            self.scene.set_pose(n, np.r_[xy, TABLE_TOP_Z + halves[n]], quat)
            rand[n]["xy"] = [round(float(v), 4) for v in xy]
            rand[n]["yaw"] = round(float(yaws[n]), 4)
        target = np.r_[c + [0.10, -0.05] + rng.uniform(-0.01, 0.01, 2), TABLE_TOP_Z]
        m = self.scene.sim.model._model
        m.body_pos[m.body("target_mark").id] = target + [0, 0, 0.0006]
        self.layout = {
            "target": target, "half": halves["pick"], "yaw": yaws["pick"],
            "obstacle_top": TABLE_TOP_Z + 2 * halves["row0"], "away": np.array([0.0, -1.0]),
        }
        rand["target_xy"] = [round(float(v), 4) for v in target[:2]]
        return rand

    def _expert(self, rng):
        self.params = self.policy.sample_params(rng)
        self.layout["pick"] = self.scene.body_pos("pick")
        wps = self.policy.plan(self.layout, self.params, self.to_inject)
        self._drop = DropMonitor(self.scene.body_ids["pick"])
        self._others = [DisplacementMonitor(n, self.scene.body_pos(n)) for n in ("row0", "row1")]
        self._settle = SettleTracker()
        return self._play(wps)

    def _monitor(self, t):
        self._drop_update(self._drop, "pick", t)
        for mon in self._others:
            mon.update(t, self.scene.body_pos(mon.name), self.scene.body_xmat(mon.name))
        self._settle.update(t, self.scene.body_pos("pick"), self.dt)

    def _evaluate(self):
        pos = self.scene.body_pos("pick")
        off = float(np.linalg.norm(pos[:2] - self.layout["target"][:2]))
        on_table = abs(pos[2] - (TABLE_TOP_Z + self.layout["half"])) < 0.01
        upright = tilt_deg(self.scene.body_xmat("pick")) < 20 or tilt_deg(self.scene.body_xmat("pick")) > 70
        held, _ = self._finger_contact(self.scene.body_ids["pick"])
        events = []
        disturbed = [m for m in self._others if m.max_disp > 0.02 or m.max_tilt > 20]
        for m in disturbed:
            events.append({"time": m.first_move, "type": "collision", "body": m.name,
                           "displacement_m": round(m.max_disp, 4)})
        if off > 0.03 or not on_table:
            events.append({"time": self._rest_time(self._settle), "type": "mislocalization", "offset_m": round(off, 4)})
        goal = {"on_target": off <= 0.03, "on_table": on_table, "upright": bool(upright), "released": not held,
                "others_undisturbed": not disturbed}
        return goal, events
