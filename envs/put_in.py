"""Put in a container (FAILURE action folder ``put_in``)."""
from __future__ import annotations

import numpy as np

from .base import WORKSPACE, FinoTaskEnv
from .physics import DisplacementMonitor, DropMonitor, SettleTracker
from .put_on import _quat
from .scene import TABLE_TOP_Z, box, container

INNER = (0.045, 0.045)
WALL_H = 0.045
HEAP = ("heap0", "heap1", "heap2", "heap3")
COLOURS = {"pick": (0.85, 0.1, 0.1), "heap0": (0.1, 0.6, 0.2), "heap1": (0.15, 0.3, 0.8), "heap2": (0.9, 0.8, 0.1),
           "heap3": (0.6, 0.2, 0.7)}


class PutInEnv(FinoTaskEnv):
    """Put a cube into a small container already heaped with other cubes.

    **Task.** A red cube lies on the table; a small open box (9 x 9 cm inside, 4.5 cm walls)
    holds three or four cubes, one resting on the others. The red cube is carried above the
    container and released over the heap.

    **Randomization (per seed).** Container position (±1.5 cm) and yaw-free placement, number
    and arrangement of heap cubes, cube sizes, masses, friction, colours; expert speeds and
    heights; lighting, table tint, camera jitter.

    **Success.** The red cube ends inside the container, and the container moved less than
    2 cm with all heap cubes still inside.

    **Failures (detected from physics).** ``mislocalization`` — the cube ended outside the
    container (it missed or bounced off); ``drop`` — it left the fingers and fell more than 5
    cm before reaching the container; ``collision`` — the container was pushed more than 2 cm or
    a heap cube was knocked out.
    Injectable modes: ``mislocalize`` (release offset), ``drop``, ``collision`` (carry below the rim).
    """

    task_name = "put_in"

    def _bodies(self):
        return [
            box("pick", (0.015,) * 3, 0.06, rgba=(*COLOURS["pick"], 1), material="wood", pos=(0.3, 0.6, 0.9)),
            container("bin", INNER, WALL_H, 0.25, rgba=(0.55, 0.55, 0.6, 1), material="hard_plastic",
                      pos=(0.5, 0.8, 0.9)),
        ] + [box(n, (0.015,) * 3, 0.05, rgba=(*COLOURS[n], 1), material="wood", pos=(0.3 + 0.05 * i, 1.0, 0.9))
             for i, n in enumerate(HEAP)]

    def _initialize(self, rng):
        c = WORKSPACE + rng.uniform(-0.015, 0.015, 2)
        rand = {}
        for n in ("pick", *HEAP):
            mass, fr = rng.uniform(0.04, 0.08), rng.uniform(0.7, 1.0)
            rgba = np.r_[np.clip(np.array(COLOURS[n]) + rng.uniform(-0.06, 0.06, 3), 0, 1), 1.0]
            self._set_box(n, (0.015,) * 3, mass, rgba, fr)
            rand[n] = {"mass_kg": round(mass, 4), "friction": round(fr, 3)}
        pick_xy = c + [-0.09, -0.05] + rng.uniform(-0.01, 0.01, 2)
        bin_xy = c + [0.08, -0.04] + rng.uniform(-0.01, 0.01, 2)
        self.scene.set_pose("pick", np.r_[pick_xy, TABLE_TOP_Z + 0.015], _quat(rng.uniform(-0.26, 0.26)))
        self.scene.set_pose("bin", np.r_[bin_xy, TABLE_TOP_Z + WALL_H / 2])
        floor = TABLE_TOP_Z + 0.006
        n_heap = int(rng.integers(3, 5))
        slots = [(-0.018, -0.018), (0.018, -0.018), (-0.018, 0.018), (0.018, 0.018)]
        order = rng.permutation(4)
        heap_top = floor
        for k, n in enumerate(HEAP):
            if k < n_heap - 1:
                xy = bin_xy + slots[order[k]] + rng.uniform(-0.004, 0.004, 2)
                self.scene.set_pose(n, np.r_[xy, floor + 0.0155], _quat(rng.uniform(-0.2, 0.2)))
                heap_top = max(heap_top, floor + 0.031)
            elif k == n_heap - 1:
                xy = bin_xy + np.mean([slots[i] for i in order[:2]], axis=0)
                self.scene.set_pose(n, np.r_[xy, floor + 0.031 + 0.0155 + 0.001], _quat(rng.uniform(-0.2, 0.2)))
                heap_top = floor + 0.062
            else:
                self.scene.set_pose(n, np.r_[c + [0.25, 0.35 + 0.05 * k], TABLE_TOP_Z + 0.015])
        self.heap = list(HEAP[:n_heap])
        self.layout = {"half": 0.015, "yaw": 0.0, "container_xy": bin_xy, "rim_z": TABLE_TOP_Z + WALL_H,
                       "heap_top": heap_top, "away": np.array([0.0, -1.0])}
        rand.update(heap_cubes=n_heap, pick_xy=[round(float(v), 4) for v in pick_xy],
                    container_xy=[round(float(v), 4) for v in bin_xy])
        return rand

    def _expert(self, rng):
        self.layout["pick"] = self.scene.body_pos("pick")
        from scipy.spatial.transform import Rotation
        self.layout["yaw"] = float(Rotation.from_matrix(self.scene.body_xmat("pick")).as_euler("xyz")[2])
        self.params = self.policy.sample_params(rng)
        self._drop = DropMonitor(self.scene.body_ids["pick"])
        self._bin = DisplacementMonitor("bin", self.scene.body_pos("bin"))
        self._settle = SettleTracker()
        self._escaped = {}
        return self._play(self.policy.plan(self.layout, self.params, self.to_inject))

    def _inside(self, pos) -> bool:
        rel = pos[:2] - self.scene.body_pos("bin")[:2]
        return bool(np.all(np.abs(rel) < np.array(INNER) + 0.004) and pos[2] < TABLE_TOP_Z + WALL_H + 0.05)

    def _monitor(self, t):
        self._drop_update(self._drop, "pick", t)
        self._settle.update(t, self.scene.body_pos("pick"), self.dt)
        self._bin.update(t, self.scene.body_pos("bin"), self.scene.body_xmat("bin"))
        for n in self.heap:
            if n not in self._escaped and not self._inside(self.scene.body_pos(n)):
                self._escaped[n] = t

    def _evaluate(self):
        pos = self.scene.body_pos("pick")
        inside = self._inside(pos)
        events = []
        moved = self._bin.max_disp > 0.02 or self._bin.max_tilt > 15
        if moved or self._escaped:
            t = min([self._bin.first_move] * moved + list(self._escaped.values()))
            events.append({"time": t, "type": "collision", "container_displacement_m": round(self._bin.max_disp, 4),
                           "escaped": sorted(self._escaped)})
        if not inside:
            events.append({"time": self._rest_time(self._settle), "type": "mislocalization"})
        goal = {"in_container": inside, "container_undisturbed": not moved, "heap_intact": not self._escaped}
        return goal, events
