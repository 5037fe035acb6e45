"""Push (FAILURE action folder ``push``)."""
from __future__ import annotations

import numpy as np

from .base import WORKSPACE, FinoTaskEnv
from .physics import DisplacementMonitor, SettleTracker, tilt_deg
from .scene import TABLE_TOP_Z, box, marker

TARGET_RADIUS = 0.035
TOPPLE_DEG = 45.0  # tipped past this, the box falls over; the topple onset is when it passes it


class PushEnv(FinoTaskEnv):
    """Push a tall printed box standing on the table into a target zone.

    **Task.** A cereal-box-like box (about 6 x 10 x 12 cm) stands on the table; the closed gripper
    comes down behind it and pushes it 10–14 cm along +x onto a square target mark. A second,
    small object (a block) stands beside the path.

    **Randomization (per seed).** Workspace offset, box size (±8%), mass (0.12–0.25 kg), friction
    (0.35–0.5), print colour, push distance, the block's side and distance; expert speeds, contact
    height and stand-off; lighting, table tint, camera jitter.

    **Success.** The box ends upright with its centre within 3.5 cm of the target centre, and the
    block moved less than 2 cm.

    **Failures (detected from physics).** ``topple`` — the box tipped past 45° (onset: when it did);
    ``collision`` — the block was displaced more than 2 cm; ``mislocalization`` — the box
    came to rest upright but more than 3.5 cm from the target.
    Injectable modes: ``mislocalize`` (the target estimate overshoots), ``collision`` (the
    block stands in the push path), ``topple`` (contact too high and too fast).
    """

    task_name = "push"

    def _bodies(self):
        return [
            box("box", (0.03, 0.05, 0.06), 0.18, rgba=(0.9, 0.7, 0.1, 1), material="cardboard", friction=0.4,
                pos=(0.3, 0.6, 0.9)),
            box("block", (0.022, 0.022, 0.03), 0.12, rgba=(0.2, 0.4, 0.8, 1), material="wood", friction=0.6,
                pos=(0.5, 0.6, 0.9)),
        ]

    def _markers(self):
        return [marker("target_mark", (TARGET_RADIUS, TARGET_RADIUS), (0.0, 0.0, TABLE_TOP_Z + 0.0006),
                       rgba=(0.2, 0.7, 0.3, 1))]

    def _initialize(self, rng):
        c = WORKSPACE + rng.uniform(-0.015, 0.015, 2)
        half = np.array([0.03, 0.05, 0.06]) * rng.uniform(0.92, 1.08, 3)
        mass, fr = rng.uniform(0.12, 0.25), rng.uniform(0.35, 0.5)
        rgba = np.r_[rng.uniform(0.3, 1.0, 3), 1.0]
        self._set_box("box", half, mass, rgba, fr)
        self._set_box("block", (0.022, 0.022, 0.03), rng.uniform(0.1, 0.15), (0.2, 0.4, 0.8, 1), 0.6)
        dist = rng.uniform(0.10, 0.14)
        start = np.r_[c + [-0.07, 0.0], TABLE_TOP_Z + half[2]]
        target = np.r_[start[0] + dist, start[1], TABLE_TOP_Z]
        side = 1.0 if rng.random() < 0.5 else -1.0
        lateral = 0.11 + rng.uniform(0, 0.02)
        if self.to_inject and self.to_inject.mode == "collision":
            lateral = self.to_inject.value_m
        block_xy = np.r_[target[0] + half[0] - 0.01, start[1] + side * lateral]
        self.scene.set_pose("box", start)
        self.scene.set_pose("block", np.r_[block_xy, TABLE_TOP_Z + 0.03])
        m = self.scene.sim.model._model
        m.body_pos[m.body("target_mark").id] = target + [0, 0, 0.0006]
        self.layout = {"box": start, "target": target, "half_depth": half[0], "box_height": 2 * half[2],
                       "table_z": TABLE_TOP_Z}
        return {"box_half_m": [round(float(v), 4) for v in half], "box_mass_kg": round(float(mass), 4),
                "box_friction": round(float(fr), 3), "push_distance_m": round(float(dist), 4),
                "block_xy": [round(float(v), 4) for v in block_xy],
                "target_xy": [round(float(v), 4) for v in target[:2]]}

    def _expert(self, rng):
        self.params = self.policy.sample_params(rng)
        self._block = DisplacementMonitor("block", self.scene.body_pos("block"))
        self._settle = SettleTracker()
        self._tip_start = None
        self._max_tilt = 0.0
        return self._play(self.policy.plan(self.layout, self.params, self.to_inject))

    def _monitor(self, t):
        self._block.update(t, self.scene.body_pos("block"), self.scene.body_xmat("block"))
        pos = self.scene.body_pos("box")
        self._settle.update(t, pos, self.dt)
        tilt = tilt_deg(self.scene.body_xmat("box"))
        if tilt > TOPPLE_DEG and self._tip_start is None:
            self._tip_start = t  # past 45 deg a tall box falls on: it lands about 0.2 s later
        self._max_tilt = max(self._max_tilt, tilt)

    def _evaluate(self):
        pos = self.scene.body_pos("box")
        off = float(np.linalg.norm(pos[:2] - self.layout["target"][:2]))
        tilt = tilt_deg(self.scene.body_xmat("box"))
        events = []
        toppled = self._max_tilt > TOPPLE_DEG
        if toppled:
            events.append({"time": self._tip_start, "type": "topple", "max_tilt_deg": round(self._max_tilt, 1)})
        hit = self._block.max_disp > 0.02 or self._block.max_tilt > 20
        if hit:
            events.append({"time": self._block.first_move, "type": "collision", "body": "block",
                           "displacement_m": round(self._block.max_disp, 4)})
        if not toppled and off > TARGET_RADIUS:
            events.append({"time": round(self._settle.last_motion, 4), "type": "mislocalization",
                           "offset_m": round(off, 4)})
        goal = {"in_target": off <= TARGET_RADIUS, "upright": tilt < 20, "block_undisturbed": not hit}
        return goal, events
