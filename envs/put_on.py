"""Put on top (FAILURE action folder ``put_on``)."""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .base import WORKSPACE, FinoTaskEnv
from .physics import DisplacementMonitor, DropMonitor, SettleTracker, tilt_deg
from .scene import TABLE_TOP_Z, box

TOWER = ("base0", "base1")
FALLEN_M = 0.015  # a piece this far below its rest height has fallen (half a cube)


class PutOnEnv(FinoTaskEnv):
    """Put a red cube on top of a green cube or a two-cube tower.

    **Task.** A red cube lies on the table; a green cube, or a tower of two, stands 15–18 cm
    away. The red cube is picked, carried above the tower and set on its top.

    **Randomization (per seed).** Tower height (1 or 2 cubes, the unused one parked off the
    table's visible area), positions (±1 cm), yaws (±15°), cube sizes (2.8–3.2 cm), masses,
    friction, colours; expert speeds and heights; lighting, table tint, camera jitter.

    **Success.** The red cube rests on top of the tower (within 1.5 cm of its axis, at the
    right height) and the tower cubes stayed put.

    **Failures (detected from physics).** ``collapse`` — after the cube was set on the tower
    it fell off, or the tower cubes moved/tipped (onset: a piece had dropped 1.5 cm, else the first
    motion); ``collision`` — the tower was pushed or tipped
    before the cube was set down; ``drop`` — the cube left the fingers and fell more than 5 cm;
    ``mislocalization`` — the cube ended elsewhere without any of the above.
    Injectable modes: ``collapse`` (off-centre placement), ``drop``, ``collision`` (carry too low).
    """

    task_name = "put_on"

    def _bodies(self):
        return [
            box("pick", (0.015,) * 3, 0.06, rgba=(0.85, 0.1, 0.1, 1), material="wood", pos=(0.3, 0.6, 0.9)),
            box("base0", (0.015,) * 3, 0.06, rgba=(0.1, 0.65, 0.2, 1), material="wood", pos=(0.4, 0.6, 0.9)),
            box("base1", (0.015,) * 3, 0.06, rgba=(0.1, 0.65, 0.2, 1), material="wood", pos=(0.5, 0.6, 0.9)),
        ]

    def _initialize(self, rng):
        c = WORKSPACE + rng.uniform(-0.02, 0.02, 2)
        n_tower = int(rng.integers(1, 3))
        half = {n: rng.uniform(0.014, 0.016) for n in ("pick", *TOWER)}
        rand = {"tower_cubes": n_tower}
        for n, h in half.items():
            col = (0.85, 0.1, 0.1) if n == "pick" else (0.1, 0.65, 0.2)
            rgba = np.r_[np.clip(np.array(col) + rng.uniform(-0.08, 0.08, 3), 0, 1), 1.0]
            mass, fr = rng.uniform(0.04, 0.08), rng.uniform(0.7, 1.0)
            self._set_box(n, (h,) * 3, mass, rgba, fr)
            rand[n] = {"half_m": round(h, 4), "mass_kg": round(mass, 4), "friction": round(fr, 3)}
        pick_xy = c + [-0.08, -0.05] + rng.uniform(-0.01, 0.01, 2)
        tower_xy = c + [0.08, -0.05] + rng.uniform(-0.01, 0.01, 2)
        yaw = rng.uniform(-0.26, 0.26)
        tower_yaw = rng.uniform(-0.26, 0.26)
        self.scene.set_pose("pick", np.r_[pick_xy, TABLE_TOP_Z + half["pick"]], _quat(yaw))
        z = TABLE_TOP_Z
        for k, n in enumerate(TOWER):
            if k < n_tower:
                self.scene.set_pose(n, np.r_[tower_xy, z + half[n] + 0.0005], _quat(tower_yaw))
                z += 2 * half[n] + 0.0005
            else:
                self.scene.set_pose(n, np.r_[c + [0.25, 0.35], TABLE_TOP_Z + half[n]])
        self.tower = list(TOWER[:n_tower])
        self.layout = {"half": half["pick"], "yaw": yaw, "tower_xy": tower_xy, "tower_yaw": tower_yaw,
                       "tower_top": z, "away": np.array([0.0, -1.0])}
        rand.update(pick_xy=[round(float(v), 4) for v in pick_xy], tower_xy=[round(float(v), 4) for v in tower_xy],
                    yaw=round(float(yaw), 4), tower_yaw=round(float(tower_yaw), 4))
        return rand

    def _expert(self, rng):
        self.layout["pick"] = self.scene.body_pos("pick")
        self.params = self.policy.sample_params(rng)
        self._drop = DropMonitor(self.scene.body_ids["pick"])
        self._tower = [DisplacementMonitor(n, self.scene.body_pos(n), onset_m=0.004) for n in self.tower]
        self._settle = SettleTracker()
        self._placed = None       # (t, z) when the cube was let go on the tower
        self._last_held = None
        self._fall = None
        self._fallen = None       # when a piece had dropped FALLEN_M below its rest height
        self._tower_z0 = {n: self.scene.body_pos(n)[2] for n in self.tower}
        self._prev_z = None       # (t, heights) of the pieces at the previous control step
        return self._play(self.policy.plan(self.layout, self.params, self.to_inject))

    def _monitor(self, t):
        self._drop_update(self._drop, "pick", t)
        held, resting = self._finger_contact(self._drop.body)
        self.expert.integrate_z = not (held and resting)  # a cube set down high is not pushed into the stack
        pos = self.scene.body_pos("pick")
        self._settle.update(t, pos, self.dt)
        for mon in self._tower:
            mon.update(t, self.scene.body_pos(mon.name), self.scene.body_xmat(mon.name))
        releasing = any(stage == "release" for _, stage, _ in self.recorder.stages)
        if self._drop.held:
            self._last_held = (t, pos)
        elif self._placed is None and releasing and self._last_held is not None:
            # let go (fingers last touched it) over the tower's top face, just above it
            t_go, p_go = self._last_held
            reach = self.layout["half"] + 0.015 + 0.005
            over = np.linalg.norm(p_go[:2] - self.layout["tower_xy"]) < reach
            if over and abs(p_go[2] - self.layout["half"] - self.layout["tower_top"]) < 0.015:
                self._placed = (t_go, p_go[2])
            self._last_held = None
        if self._placed is not None and self._fall is None and pos[2] < self._placed[1] - 0.01:
            self._fall = t
        if self._placed is not None and self._fallen is None:
            limit = np.r_[self._placed[1], list(self._tower_z0.values())] - FALLEN_M
            z = np.r_[pos[2], [self.scene.body_pos(n)[2] for n in self._tower_z0]]
            if np.any(z < limit):
                self._fallen = t if self._prev_z is None else _crossing(self._prev_z, (t, z), limit)
            self._prev_z = (t, z)

    def _evaluate(self):
        pos = self.scene.body_pos("pick")
        axis_off = float(np.linalg.norm(pos[:2] - self.layout["tower_xy"]))
        on_top = axis_off < 0.015 and abs(pos[2] - (self.layout["tower_top"] + self.layout["half"])) < 0.008
        events = []
        t_place = self._placed[0] if self._placed else None
        moved = [m for m in self._tower if m.max_disp > 0.015 or m.max_tilt > 20]
        before = [m for m in moved if t_place is None or m.first_move < t_place]
        after = [m for m in moved if m not in before]
        for m in before:
            events.append({"time": m.first_move, "type": "collision", "body": m.name,
                           "displacement_m": round(m.max_disp, 4)})
        if self._placed is not None and (self._fall is not None or after):
            # onset: a piece visibly fell (the structure came down, its pieces land right after),
            # else the first slip or motion of the structure
            t = self._fallen if self._fallen is not None else min(
                [x for x in [self._fall] + [m.first_move for m in after] if x is not None])
            events.append({"time": t, "type": "collapse", "axis_offset_m": round(axis_off, 4)})
        elif not on_top and not before and not self._drop.events:
            events.append({"time": self._rest_time(self._settle), "type": "mislocalization",
                           "axis_offset_m": round(axis_off, 4)})
        upright = tilt_deg(self.scene.body_xmat("pick")) < 20
        goal = {"on_top": bool(on_top), "upright": upright, "tower_intact": not moved}
        return goal, events


def _crossing(prev, now, limit) -> float:
    """When the first piece passed below its limit, interpolated between two control steps (a falling
    cube lands within tens of ms, so the 50 ms step alone can date the fall after its first impact)."""
    (t0, z0), (t1, z1) = prev, now
    below = z1 < limit
    frac = np.clip((z0[below] - limit[below]) / np.maximum(z0[below] - z1[below], 1e-9), 0.0, 1.0)
    return round(float(t0 + (t1 - t0) * frac.min()), 4)


def _quat(yaw):
    return Rotation.from_rotvec([0, 0, yaw]).as_quat(scalar_first=True)
