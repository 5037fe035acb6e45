"""Pour (FAILURE action folder ``pour``)."""
from __future__ import annotations

from dataclasses import dataclass, replace

import mujoco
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
#: "side" (a lug, gripper pointing forward, 15 deg down; the wrist turns the cup). Baxter's wrist
#: cannot tilt a cup held from above past ~80 deg at any pour direction over this table
#: (inverse-kinematics search), but rolls a near-level gripper through 130 deg in both directions.
GRIP_STYLE = {"Panda": "top", "Baxter": "side"}
#: Side grip: the grip point in the cup frame (3 cm in from the lug's end; the grip site is at the fingertips).
GRIP_SIDE = np.array([-(SRC_R + 0.025), 0.0, LUG_Z])
#: Side grip: how far the gripper points down from level (about world y). Level, Baxter's wrist
#: (a 6 cm radius cylinder 14-30 cm behind the fingertips) and lower forearm (34 cm behind) hang 1 cm
#: into the table at the lug's height; pitched by 15 deg the wrist's lowest edge stays 2.7 cm above it
#: and the forearm more than 6 cm (clean seed 0, ``runs/audio_budget/pour_clearance.py``).
SIDE_PITCH_DEG = 15.0
#: Side grip: pointing +x (away from the robot) and ``SIDE_PITCH_DEG`` down, fingers closing along y.
R_SIDE = Rotation.from_rotvec([0.0, np.deg2rad(SIDE_PITCH_DEG), 0.0]) * Rotation.from_matrix(
    np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
#: Side grip: the gripper's approach axis (its z), the axis the wrist turns the cup about.
APP_SIDE = R_SIDE.apply([0.0, 0.0, 1.0])
PARK = np.array([1.5, 1.5, 0.0])                            # unused beads float here, without contacts
#: Collision bit of the cup wall segments that skip the table (bits 1, 2 and 4 are robosuite's and the scene's).
WALL_BIT = 8


@dataclass(frozen=True)
class PourPhysics:
    """Contact filtering and constraint-solver settings of the pour scene, applied to the compiled model.

    ``wall_table_every``: while a cup stands, every k-th of its wall segments collides with the table
    (1: all of them, as compiled; 0: none, the bottom disc carries the cup). The others still collide
    with everything else (beads, the other cup, the robot). ``tip_deg``: a cup tilted further than
    this has all its walls on the table again, so that a cup knocked over lies on its side instead
    of sinking through (checked every control step; None: never). ``solver``, ``iterations``,
    ``tolerance``, ``ls_iterations``, ``ls_tolerance``, ``noslip_iterations``, ``cone``, ``impratio``
    and ``multiccd`` are MuJoCo's ``<option>`` fields of the same names.
    """

    solver: str = "CG"
    iterations: int = 100
    tolerance: float = 1e-8
    ls_iterations: int = 50
    ls_tolerance: float = 0.01
    noslip_iterations: int = 0
    cone: str = "elliptic"
    impratio: float = 20.0
    multiccd: bool = False
    wall_table_every: int = 1
    tip_deg: float | None = None

    def __post_init__(self):
        if self.solver not in ("PGS", "CG", "Newton"):
            raise ValueError(f"PourPhysics.solver must be 'PGS', 'CG' or 'Newton', got {self.solver!r}")
        if self.cone not in ("pyramidal", "elliptic"):
            raise ValueError(f"PourPhysics.cone must be 'pyramidal' or 'elliptic', got {self.cone!r}")
        for name in ("iterations", "ls_iterations"):
            if getattr(self, name) < 1:
                raise ValueError(f"PourPhysics.{name} must be >= 1, got {getattr(self, name)}")
        if self.noslip_iterations < 0 or self.wall_table_every < 0:
            raise ValueError("PourPhysics.noslip_iterations and wall_table_every must be >= 0, got "
                             f"{self.noslip_iterations} and {self.wall_table_every}")
        if self.tip_deg is not None and not 0 < self.tip_deg < 90:
            raise ValueError(f"PourPhysics.tip_deg must be None or in (0, 90) degrees, got {self.tip_deg}")
        if not 0 < self.ls_tolerance < 1:
            raise ValueError(f"PourPhysics.ls_tolerance must be in (0, 1), got {self.ls_tolerance}")
        if not (self.tolerance >= 0 and self.impratio >= 1):
            raise ValueError(f"PourPhysics: tolerance must be >= 0 and impratio >= 1, got {self.tolerance}, "
                             f"{self.impratio}")


#: The settings the pour scene compiled with before they were tuned (robosuite's options, every
#: wall segment on the table): the reference for ``bench/pour_physics.py``.
COMPILED_PHYSICS = PourPhysics()
#: Baxter's pour settings (``python bench/pour_physics.py`` measures them against the compiled ones).
#: A standing cup rests on its bottom disc alone: its 16-20 walls gave 60-80 redundant contacts
#: on the table, and with them the bead-pile island (beads, their cup, the gripper) ran CG to its
#: 100-iteration cap at every step without converging. Without them it converges, and a tolerance
#: of 1e-4 stops it where 1e-8 iterated on (1e-3 lets Baxter's grip on the lug slip).
TUNED_PHYSICS = PourPhysics(wall_table_every=0, tip_deg=30.0, tolerance=1e-4)
#: Each robot's default. Panda holds its tab from above with a lighter grip that slips at the 1e-4
#: tolerance (clean seeds 0 and 1 drop the cup), so it keeps the compiled tolerance and gets only
#: the wall filtering.
ROBOT_PHYSICS = {"Baxter": TUNED_PHYSICS, "Panda": replace(TUNED_PHYSICS, tolerance=1e-8)}


class PourEnv(FinoTaskEnv):
    """Pour beads from a cup into another cup.

    **Task.** On a teal cloth, a red cup with a grip tab holds 30–64 cream-coloured beads
    (chickpea-like, 8–10 mm). The robot grips the tab, lifts the cup beside a wider red target
    cup, tilts it (about 120–135°) so the beads run into the target, untilts it and puts it back.
    Panda grips a tab rising above the rim from above and tilts the cup about its lip; Baxter
    grips a lug on the cup's side with the gripper pointing forward (15° down) and turns the cup with its wrist roll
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
    #: contact filtering and solver settings (see :class:`PourPhysics`): ``ROBOT_PHYSICS[robot]``
    #: unless given; ``physics=COMPILED_PHYSICS`` gives the scene as compiled
    physics: PourPhysics | None = None

    def __init__(self, *args, physics: PourPhysics | None = None, **kwargs):
        if physics is not None:
            if not isinstance(physics, PourPhysics):
                raise TypeError(f"physics must be a PourPhysics, got {type(physics).__name__}")
            self.physics = physics
        super().__init__(*args, **kwargs)

    def _setup_robot(self):
        # the first hook after the scene is compiled: the settings hold from the arm's homing on
        super()._setup_robot()
        if self.physics is None:
            self.physics = ROBOT_PHYSICS[self.robot]
        self._apply_physics()

    def _cup_walls(self, name: str) -> np.ndarray:
        """Geom ids of a cup's wall segments (its parts other than the bottom and the tab)."""
        m = self.scene.sim.model._model
        b = self.scene.body_ids[name]
        g0, ng = int(m.body_geomadr[b]), int(m.body_geomnum[b])
        return np.array([g for g in range(g0, g0 + ng) if not m.geom(g).name.endswith(("bottom", "tab"))])

    def _apply_physics(self) -> None:
        """Write :attr:`physics` into the compiled model (solver options and collision bits).

        Walls that skip the table get only ``WALL_BIT``; every geom that could touch a wall before
        (any geom with bit 1 that is not part of the static world) gets ``WALL_BIT`` added to its
        conaffinity, so a wall still meets exactly what it met before except the static world.
        """
        m = self.scene.sim.model._model
        p = self.physics
        if not hasattr(self, "_bits0"):
            self._bits0 = (m.geom_contype.copy(), m.geom_conaffinity.copy())
        contype, conaff = self._bits0[0].copy(), self._bits0[1].copy()
        #: per cup: wall geom ids and their (contype, conaffinity) standing and tipped over
        self._wall_bits = {}
        if p.wall_table_every != 1:
            static = m.body_weldid[m.geom_bodyid] == 0
            meets_walls = ((contype | conaff) & 1).astype(bool) & ~static
            for name in ("src", "dst"):
                meets_walls[self._cup_walls(name)] = False
            conaff[meets_walls] |= WALL_BIT
            for name in ("src", "dst"):
                walls = self._cup_walls(name)
                tipped = (contype[walls] | WALL_BIT, conaff[walls] | WALL_BIT)
                on_table = (np.arange(len(walls)) % p.wall_table_every == 0) if p.wall_table_every else False
                standing = (np.where(on_table, tipped[0], WALL_BIT), np.where(on_table, tipped[1], WALL_BIT))
                self._wall_bits[name] = (walls, standing, tipped)
                contype[walls], conaff[walls] = standing
        m.geom_contype[:] = contype
        m.geom_conaffinity[:] = conaff
        self._walls_tipped = dict.fromkeys(self._wall_bits, False)
        g = m.body_geomadr[self.scene.body_ids["bead0"]]
        self._bead_bits = (int(contype[g]), int(conaff[g]))  # an active bead's bits (parked ones get none)
        o = m.opt
        o.solver = {"PGS": mujoco.mjtSolver.mjSOL_PGS, "CG": mujoco.mjtSolver.mjSOL_CG,
                    "Newton": mujoco.mjtSolver.mjSOL_NEWTON}[p.solver]
        o.iterations, o.tolerance, o.ls_iterations = p.iterations, p.tolerance, p.ls_iterations
        o.ls_tolerance, o.noslip_iterations = p.ls_tolerance, p.noslip_iterations
        o.cone = mujoco.mjtCone.mjCONE_ELLIPTIC if p.cone == "elliptic" else mujoco.mjtCone.mjCONE_PYRAMIDAL
        o.impratio = p.impratio
        multiccd = int(mujoco.mjtEnableBit.mjENBL_MULTICCD)
        o.enableflags = (o.enableflags | multiccd) if p.multiccd else (o.enableflags & ~multiccd)

    def _set_walls(self, name: str, tipped: bool) -> None:
        walls, standing, tipped_bits = self._wall_bits[name]
        m = self.scene.sim.model._model
        m.geom_contype[walls], m.geom_conaffinity[walls] = tipped_bits if tipped else standing
        self._walls_tipped[name] = tipped

    def _update_walls(self) -> None:
        """All walls of a cup tilted past ``physics.tip_deg`` on the table; the standing bits otherwise."""
        if self.physics.tip_deg is None:
            return
        cos_tip = np.cos(np.deg2rad(self.physics.tip_deg))
        for name in self._wall_bits:
            tipped = bool(self.scene.body_xmat(name)[2, 2] < cos_tip)  # [2, 2]: cosine of the cup axis' tilt
            if tipped != self._walls_tipped[name]:
                self._set_walls(name, tipped)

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
        if self.style == "side":  # the side grip's orientation, behind and above the source cup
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
        for name in self._wall_bits:
            self._set_walls(name, False)  # both cups stand again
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
            m.geom_contype[g], m.geom_conaffinity[g] = self._bead_bits if active else (0, 0)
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
            "app": APP_SIDE,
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
        self._update_walls()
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
