"""Pour (FAILURE action folder ``pour``)."""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .base import WORKSPACE, FinoTaskEnv
from .physics import DisplacementMonitor, DropMonitor
from .scene import LUG_Z, TABLE_TOP_Z, bead, cup

MAX_BEADS = 64
SRC_R, SRC_H = 0.03, 0.08
DST_R, DST_H = 0.045, 0.06
TAB = np.array([0.0, SRC_R + 0.006, SRC_H / 2 + 0.01])    # grip point (tab centre) in the cup frame
LIP = np.array([0.0, -SRC_R, SRC_H / 2])                  # the rim point the beads leave over
#: Centre of the pour layout relative to the workspace, per grip style.
POUR_CENTRE = {"top": np.array([0.0, -0.04]), "side": np.array([0.08, 0.0])}
#: How each robot grips the source cup: "top" (a tab, from above; the cup tilted about its lip) or
#: "side" (a lug, gripper level; the wrist turns the cup). Baxter's wrist cannot tilt a cup held from
#: above past ~80 deg at any pour direction over this table (inverse-kinematics search), but rolls
#: a level gripper through 130 deg in both directions.
GRIP_STYLE = {"Panda": "top", "Baxter": "side"}
#: Side grip: the grip point in the cup frame (3 cm in from the lug's end; the grip site is at the fingertips).
GRIP_SIDE = np.array([-(SRC_R + 0.025), 0.0, LUG_Z])
#: Side grip: gripper level, pointing +x (away from the robot), fingers closing along y.
R_SIDE = Rotation.from_matrix(np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
PARK = np.array([1.5, 1.5, 0.0])                            # unused beads float here, without contacts


class PourEnv(FinoTaskEnv):
    """Pour beads from a cup into another cup.

    **Task.** On a teal cloth, a red cup with a grip tab holds 30–64 cream-coloured beads
    (chickpea-like, 8–10 mm). The robot grips the tab, lifts the cup beside a wider red target
    cup, tilts it (about 120–135°) so the beads run into the target, untilts it and puts it back.
    Panda grips a tab rising above the rim from above and tilts the cup about its lip; Baxter
    grips a lug on the cup's side with the gripper level and turns the cup with its wrist roll
    (``GRIP_STYLE``).

    **Randomization (per seed).** Number of beads (30–64), bead size (8–10 mm) and mass,
    cup positions (±1.5 cm), cup masses and colours, cloth tint; expert speeds, pour angle and
    timing, heights; lighting, camera jitter.

    **Success.** At most 2 beads (and under 5%) land outside the cups, the target cup stays
    put and the source cup is not dropped.

    **Failures (detected from physics).** ``spill`` — 3 or more beads (≥5%) landed on the
    table; ``drop`` — the cup left the fingers and fell more than 5 cm; ``collision`` — the
    target cup was pushed more than 2 cm or tipped over 20°; ``mislocalization`` — under 60% of
    the beads reached the target without any of the above (they stayed in the source cup).
    Injectable modes: ``spill`` (pour offset from the target), ``drop``, ``collision``
    (carry height below the target cup's rim).
    """

    task_name = "pour"
    solver = "CG"
    table_rgba = (0.1, 0.47, 0.47, 1.0)
    horizon_s = 30.0

    def _bodies(self):
        bodies = [
            cup("src", SRC_R, SRC_H, 0.06, tab="side" if self.style == "side" else True, rgba=(0.8, 0.1, 0.1, 1),
                material="hard_plastic", friction=1.2,
                pos=(0.3, 0.6, 0.9)),
            cup("dst", DST_R, DST_H, 0.12, rgba=(0.75, 0.08, 0.1, 1), material="hard_plastic", friction=0.8,
                pos=(0.5, 0.6, 0.9), segments=20),
        ]
        bodies += [bead(f"bead{i}", 0.0045, 0.0005, pos=tuple(PARK + [0.012 * i, 0, 0])) for i in range(MAX_BEADS)]
        return bodies

    @property
    def style(self) -> str:
        return GRIP_STYLE[self.robot]

    def _home_pose(self):
        if self.style == "side":  # level gripper, behind and above the source cup
            return np.r_[WORKSPACE + POUR_CENTRE["side"] + [-0.12, 0.0], TABLE_TOP_Z + 0.15], R_SIDE
        return super()._home_pose()

    def _initialize(self, rng):
        m = self.scene.sim.model._model
        # Both grips pour towards -y, the target cup beside the source: the top grip's fingers close
        # across the tab (along world y) and the cup tilts about world x; the side grip turns it
        # about the gripper's approach axis (+x).
        c = WORKSPACE + POUR_CENTRE[self.style] + rng.uniform(-0.01, 0.01, 2)
        if self.style == "top":
            src_xy = c + [0.0, 0.02] + rng.uniform(-0.01, 0.01, 2)
            dst_xy = c + [0.0, -0.13] + rng.uniform(-0.01, 0.01, 2)
        else:
            src_xy = c + [0.0, 0.06] + rng.uniform(-0.01, 0.01, 2)
            dst_xy = c + [0.0, -0.07] + rng.uniform(-0.01, 0.01, 2)
        self.scene.set_pose("src", np.r_[src_xy, TABLE_TOP_Z + SRC_H / 2 + 0.0005])
        self.scene.set_pose("dst", np.r_[dst_xy, TABLE_TOP_Z + DST_H / 2 + 0.0005])
        for name, base in (("src", (0.8, 0.1, 0.1)), ("dst", (0.75, 0.08, 0.1))):
            b = self.scene.body_ids[name]
            g0, ng = m.body_geomadr[b], m.body_geomnum[b]
            m.geom_rgba[g0:g0 + ng, :3] = np.clip(np.array(base) + rng.uniform(-0.08, 0.08, 3), 0, 1)
        n = int(rng.integers(30, MAX_BEADS + 1))
        radius = rng.uniform(0.004, 0.005)
        bead_mass = rng.uniform(0.0004, 0.0007)
        pts = _bead_grid(n, SRC_R - 0.004 - radius, radius)
        for i in range(MAX_BEADS):
            name = f"bead{i}"
            b = self.scene.body_ids[name]
            g = m.body_geomadr[b]
            active = i < n
            m.geom_size[g, 0] = radius
            m.geom_rbound[g] = radius
            m.geom_aabb[g] = [0, 0, 0, radius, radius, radius]
            m.body_mass[b] = bead_mass
            m.body_inertia[b] = 0.4 * bead_mass * radius ** 2 * 3  # x3: keeps the tiny spheres' spin stable
            m.geom_rgba[g, 3] = 1.0 if active else 0.0
            # unused beads float without contacts (resting on the floor they cost solver time)
            m.geom_contype[g] = m.geom_conaffinity[g] = 1 if active else 0
            m.body_gravcomp[b] = 0.0 if active else 1.0
            pos = np.r_[src_xy, TABLE_TOP_Z + 0.007] + pts[i] if active else PARK + [0.012 * i, 0, radius]
            self.scene.set_pose(name, pos)
        self.n_beads = n
        self.bead_ids = np.array([self.scene.body_ids[f"bead{i}"] for i in range(n)])
        self.bead_radius = radius
        self.layout = {
            "tab": np.r_[src_xy, TABLE_TOP_Z + SRC_H / 2] + TAB,
            "target": np.r_[dst_xy, TABLE_TOP_Z],
            "target_rim": TABLE_TOP_Z + DST_H,
            "grip_to_bottom": (GRIP_SIDE[2] if self.style == "side" else TAB[2]) + SRC_H / 2,
            "grip": np.r_[src_xy, TABLE_TOP_Z + SRC_H / 2] + GRIP_SIDE,
            "app": np.array([1.0, 0.0, 0.0]),
            "side_rot": R_SIDE,
            "lip_rel": LIP - GRIP_SIDE,
            # turning about +x by a positive angle brings the mouth to -y (the wrist rolls towards mid-range)
            "roll_sign": 1.0,
            "away": np.array([1.0, 0.0]),  # top grip: a spill moves the pour along the tilt axis
        }
        return {"beads": n, "bead_radius_m": round(float(radius), 5), "bead_mass_kg": round(float(bead_mass), 5),
                "src_xy": [round(float(v), 4) for v in src_xy], "dst_xy": [round(float(v), 4) for v in dst_xy]}

    def _expert(self, rng):
        self.params = self.policy.sample_params(rng)
        self.layout["lip_vec"] = LIP - TAB
        self._drop = DropMonitor(self.scene.body_ids["src"])
        self._dst = DisplacementMonitor("dst", self.scene.body_pos("dst"))
        self._first_on_table = None
        plan = self.policy.plan_side if self.style == "side" else self.policy.plan
        return self._play(plan(self.layout, self.params, self.to_inject))

    def _rest_time_pour(self) -> float:
        untilt = [t for t, stage, _ in self.recorder.stages if stage == "untilt"]
        return round(untilt[0] if untilt else self.time, 4)

    def _beads_out(self) -> np.ndarray:
        """Mask of beads resting outside both cups at table level (or fallen below it)."""
        p = self.scene.sim.data.body_xpos[self.bead_ids]
        low = p[:, 2] < TABLE_TOP_Z + self.bead_radius + 0.004
        d_src = np.linalg.norm(p[:, :2] - self.scene.body_pos("src")[:2], axis=1)
        d_dst = np.linalg.norm(p[:, :2] - self.scene.body_pos("dst")[:2], axis=1)
        return low & (d_src > SRC_R) & (d_dst > DST_R)

    def _monitor(self, t):
        self._drop_update(self._drop, "src", t, carried=self.bead_ids)  # its own beads don't stop a fall
        moved_before = self._dst.first_move is not None
        self._dst.update(t, self.scene.body_pos("dst"), self.scene.body_xmat("dst"))
        if not moved_before and self._dst.first_move is not None:
            m = self.scene.sim.model._model
            self._dst_hit_by = sorted({m.body(int(b)).name for b in self._contacts_of(self.scene.body_ids["dst"])})
        if self._first_on_table is None and self._beads_out().any():
            self._first_on_table = t

    def _evaluate(self):
        out = int(self._beads_out().sum())
        p = self.scene.sim.data.body_xpos[self.bead_ids]
        in_dst = int((np.linalg.norm(p[:, :2] - self.scene.body_pos("dst")[:2], axis=1) < DST_R).sum())
        events = []
        spilled = out >= max(3, int(np.ceil(0.05 * self.n_beads)))
        if spilled:
            events.append({"time": self._first_on_table, "type": "spill", "beads_out": out, "beads": self.n_beads})
        hit = self._dst.max_disp > 0.02 or self._dst.max_tilt > 20
        if hit:
            events.append({"time": self._dst.first_move, "type": "collision", "body": "dst",
                           "displacement_m": round(self._dst.max_disp, 4), "max_tilt_deg": round(self._dst.max_tilt, 1),
                           "touching": self._dst_hit_by})
        poured = in_dst >= 0.6 * self.n_beads
        if not poured and not spilled and not self._drop.events:
            # the beads stayed in the source cup: the material did not end on target
            events.append({"time": self._rest_time_pour(), "type": "mislocalization", "beads_in_target": in_dst})
        goal = {"no_spill": not spilled, "target_undisturbed": not hit, "poured": poured}
        self.pour_counts = {"in_target": in_dst, "on_table": out, "beads": self.n_beads}
        return goal, events


def _bead_grid(n: int, r_max: float, radius: float) -> np.ndarray:
    """Bead centres in loose layers inside a cylinder of radius ``r_max`` (cup frame, z from the floor)."""
    step = 2 * radius + 0.0012
    k = int(np.ceil(r_max / step))
    grid = np.arange(-k, k + 1) * step
    layer = [(x, y) for x in grid for y in grid if x * x + y * y <= r_max ** 2]
    pts = []
    z = radius
    while len(pts) < n:
        for x, y in layer:
            if len(pts) < n:
                pts.append((x, y, z))
        z += step
    return np.array(pts)
