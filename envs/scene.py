"""Physics scene: a robosuite table arena with the robot, a head camera and raw MJCF task objects.

Task objects are plain MJCF bodies (free joints, explicit inertia) so that every task can build
what FAILURE used (tall printed box, cubes, cups with beads, a heaped container) from a few
primitives. Nothing here knows about tasks, failures or policies.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

import fino_sim  # noqa: F401  (selects headless EGL before MuJoCo loads)
from fino_sim._logging import quiet_robosuite_logs

from .meshes import decimate_visual_meshes

quiet_robosuite_logs()
from robosuite.controllers import load_composite_controller_config  # noqa: E402
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv  # noqa: E402
from robosuite.models.arenas import TableArena  # noqa: E402
from robosuite.models.tasks import ManipulationTask  # noqa: E402

#: The table: full size (x, y, thickness) in metres, and the height of its top (robosuite's
#: TableArena at ``table_offset`` z).
TABLE_FULL_SIZE = (0.8, 1.2, 0.05)
TABLE_TOP_Z = 0.8
#: Physics substeps (2 ms each) per run of robosuite's OSC controller: 100 Hz, its torques held in
#: between, as a torque-controlled arm's controller period. robosuite runs it at every substep (500 Hz),
#: which is three quarters of a control step's cost; at 100 Hz the scripted experts track their targets
#: the same (mean end-effector error within 0.2 mm over push/place/put_on episodes), at 20 Hz (once per
#: control step) the held damping term lags and a clean push toppled its box.
CONTROLLER_PERIOD = 5


@dataclass
class Part:
    """One collision+visual primitive of a body, in the body frame."""

    type: str                 # "box" | "cylinder" | "sphere"
    size: tuple               # MJCF half-sizes
    pos: tuple = (0.0, 0.0, 0.0)
    euler: tuple = (0.0, 0.0, 0.0)
    name: str = ""


@dataclass
class BodySpec:
    """A free rigid body built from primitives; ``material`` drives its contact sound."""

    name: str
    parts: list[Part]
    mass: float
    rgba: tuple = (0.8, 0.2, 0.2, 1.0)
    material: str = "hard_plastic"
    friction: float = 0.8
    pos: tuple = (0.0, 0.0, 0.0)
    condim: int = 3
    solref: str = "0.01 1"
    free: bool = True
    priority: int = 1
    damping: float = 0.0      # free-joint damping: rolling resistance for beads (spheres roll forever otherwise)
    gravcomp: float = 0.0     # nonzero compiles gravity compensation in, so it can be switched per episode

    def inertia(self) -> tuple:
        """Diagonal inertia of the bounding box of all parts (a fine approximation here)."""
        lo = np.full(3, np.inf)
        hi = np.full(3, -np.inf)
        for p in self.parts:
            if p.type == "box":
                half = np.array(p.size, float)
            else:
                half = np.array((p.size[0], p.size[0], p.size[-1] if p.type == "cylinder" else p.size[0]), float)
            if p.type == "sphere":
                half = np.full(3, p.size[0])
            c = np.array(p.pos, float)
            lo = np.minimum(lo, c - half)
            hi = np.maximum(hi, c + half)
        a, b, c = np.maximum(hi - lo, 1e-3)
        m = self.mass
        return (m * (b * b + c * c) / 12, m * (a * a + c * c) / 12, m * (a * a + b * b) / 12)

    def to_xml(self) -> ET.Element:
        body = ET.Element("body", name=self.name, pos=" ".join(f"{v:.5f}" for v in self.pos))
        if self.gravcomp:
            body.set("gravcomp", f"{self.gravcomp:g}")
        if self.free:
            j = ET.SubElement(body, "joint", name=f"{self.name}_joint", type="free")
            if self.damping:
                j.set("damping", f"{self.damping:g}")
        ET.SubElement(body, "inertial", pos="0 0 0", mass=f"{self.mass:.5f}",
                      diaginertia=" ".join(f"{v:.3e}" for v in self.inertia()))
        rgba = " ".join(f"{v:.3f}" for v in self.rgba)
        for i, p in enumerate(self.parts):
            ET.SubElement(
                body, "geom", name=f"{self.name}_g{i}{p.name}", type=p.type,
                size=" ".join(f"{v:.5f}" for v in p.size), pos=" ".join(f"{v:.5f}" for v in p.pos),
                euler=" ".join(f"{v:.5f}" for v in p.euler), rgba=rgba, group="1",
                friction=f"{self.friction} 0.005 0.0001", condim=str(self.condim), solref=self.solref,
                contype="1", conaffinity="1", priority=str(self.priority), density="0",
            )
        return body


def box(name, half, mass, **kw) -> BodySpec:
    return BodySpec(name, [Part("box", tuple(half))], mass, **kw)


#: Half sizes and cup-frame centre of the side lug (``cup(tab="side")``): a plate sticking out at -x.
LUG_HALF = (0.03, 0.0125, 0.014)  # 2.5 cm across: Baxter's open pads are 6 cm apart, closed 1.4 cm
LUG_Z = 0.01


def cup(name, radius, height, mass, wall=0.004, segments=16, tab=False, **kw) -> BodySpec:
    """An open cylindrical cup (ring of wall segments + bottom). ``tab=True`` adds a vertical grip
    tab at +y rising above the rim (grasped from above); ``tab="side"`` a lug at -x (grasped from
    the side, the cup then turned about the lug by the wrist)."""
    half_w = radius * math.tan(math.pi / segments) + 0.0015
    parts = [Part("cylinder", (radius, 0.003), (0, 0, -height / 2 + 0.003), name="bottom")]
    for k in range(segments):
        a = 2 * math.pi * k / segments
        r = radius - wall / 2
        parts.append(Part("box", (wall / 2, half_w, height / 2), (r * math.cos(a), r * math.sin(a), 0.0), (0, 0, a)))
    if tab == "side":
        parts.append(Part("box", LUG_HALF, (-(radius + LUG_HALF[0] - 0.003), 0.0, LUG_Z), name="tab"))
    elif tab:
        parts.append(Part("box", (0.012, 0.006, 0.03), (0.0, radius + 0.006, height / 2 + 0.01), name="tab"))
    return BodySpec(name, parts, mass, **kw)


def container(name, half_inner, wall_height, mass, wall=0.006, **kw) -> BodySpec:
    """An open-top box: a base plate and four walls."""
    hx, hy = half_inner
    h = wall_height / 2
    parts = [
        Part("box", (hx + wall, hy + wall, 0.003), (0, 0, -h + 0.003), name="base"),
        Part("box", (wall / 2, hy + wall, h), (hx + wall / 2, 0, 0)),
        Part("box", (wall / 2, hy + wall, h), (-hx - wall / 2, 0, 0)),
        Part("box", (hx, wall / 2, h), (0, hy + wall / 2, 0)),
        Part("box", (hx, wall / 2, h), (0, -hy - wall / 2, 0)),
    ]
    return BodySpec(name, parts, mass, **kw)


def bead(name, radius, mass, **kw) -> BodySpec:
    kw.setdefault("condim", 3)
    kw.setdefault("friction", 0.15)   # slides out of a cup tilted past ~10 deg beyond horizontal
    kw.setdefault("damping", 5e-5)    # its angular part is the rolling resistance
    kw.setdefault("solref", "0.004 1")
    kw.setdefault("material", "bead")
    kw.setdefault("gravcomp", 1.0)    # the task switches it off for the beads in use; unused ones float
    kw.setdefault("priority", 2)  # bead contact parameters (condim 1) win over the cup's
    kw.setdefault("rgba", (0.93, 0.86, 0.65, 1.0))
    return BodySpec(name, [Part("sphere", (radius,))], mass, **kw)


def marker(name, half_xy, pos, rgba=(0.1, 0.6, 0.9, 1.0)) -> ET.Element:
    """A flat visual-only patch on the table (a target zone, like tape on the real table)."""
    body = ET.Element("body", name=name, pos=" ".join(f"{v:.5f}" for v in pos))
    ET.SubElement(body, "geom", name=f"{name}_vis", type="box", size=f"{half_xy[0]} {half_xy[1]} 0.0006",
                  rgba=" ".join(map(str, rgba)), group="1", contype="0", conaffinity="0", mass="0")
    return body


#: (x, y) of the lights a domain can add above the table, beside the arena's own light at (1, 1): one from the
#: robot's left, one from in front.
EXTRA_LIGHT_XY = ((0.6, -1.0), (1.2, -0.2))
#: Texture families compiled into the model when a domain can draw textures (``fino_sim.domains``):
#: MuJoCo's built-in procedural textures and the bundled image textures, all light, since the renderer
#: multiplies a texture by the geom's colour. ``texrepeat`` is per metre (``texuniform``): a checker square
#: and a cloth weave cell are 2.5 cm and 1.6 mm on the objects.
TEXTURE_FILES = ("wood", "cloth", "print")


def texture_dir():
    from pathlib import Path

    import fino_sim.assets

    return Path(fino_sim.assets.__file__).resolve().parent / "textures"


def add_textures(asset: ET.Element) -> None:
    """Add ``fino_tex_<family>`` textures and ``fino_mat_<family>`` materials for every family but ``none``."""
    builtin = {
        "checker": dict(builtin="checker", rgb1="1 1 1", rgb2="0.72 0.72 0.72", width="64", height="64"),
        "gradient": dict(builtin="gradient", rgb1="1 1 1", rgb2="0.55 0.55 0.55", width="64", height="64"),
        "noise": dict(builtin="flat", rgb1="0.93 0.93 0.93", rgb2="0.93 0.93 0.93", mark="random",
                      random="0.25", markrgb="0.6 0.6 0.6", width="64", height="64"),
    }
    repeat = {"checker": 20, "gradient": 4, "noise": 8, "wood": 6, "cloth": 10, "print": 12}
    for name, attrs in builtin.items():
        ET.SubElement(asset, "texture", name=f"fino_tex_{name}", type="2d", **attrs)
    for name in TEXTURE_FILES:
        ET.SubElement(asset, "texture", name=f"fino_tex_{name}", type="2d", file=str(texture_dir() / f"{name}.png"))
    for name, r in repeat.items():
        ET.SubElement(asset, "material", name=f"fino_mat_{name}", texture=f"fino_tex_{name}",
                      texrepeat=f"{r} {r}", texuniform="true", specular="0.2", shininess="0.2")


def abs_controller(robot: str) -> dict:
    """Absolute world-frame OSC_POSE on every arm: action per arm = [x, y, z, rotation vector]."""
    cfg = load_composite_controller_config(robot=robot)
    for part in ("right", "left"):
        if part in cfg["body_parts"]:
            cfg["body_parts"][part]["input_type"] = "absolute"
            cfg["body_parts"][part]["input_ref_frame"] = "world"
    return cfg


class FinoScene(ManipulationEnv):
    """robosuite environment holding the robot, the table, a head camera and the task's bodies.

    ``bodies`` are :class:`BodySpec`; ``markers`` are visual-only elements; ``head_camera`` is
    (pos, xyaxes). Stepping is done by :meth:`advance`, which calls ``substep_hook`` after every
    physics step (for contact logging) and skips robosuite's observables (computed by the task).
    """

    def __init__(self, robot: str, bodies: list[BodySpec], markers: list[ET.Element], head_camera, arm_camera=False,
                 control_freq: int = 20, solver: str | None = None, table_rgba=(0.92, 0.92, 0.9, 1.0),
                 mesh_fraction: float | None = None, textures: bool = False, extra_lights: int = 0):
        self._textures = textures
        self._extra_lights = int(extra_lights)
        self._bodies = bodies
        self._mesh_fraction = mesh_fraction
        self._markers = markers
        self._head_camera = head_camera
        self._solver = solver
        self._table_rgba = table_rgba
        self.substep_hook = None
        super().__init__(
            robots=robot, controller_configs=abs_controller(robot), initialization_noise=None,
            use_camera_obs=False, has_renderer=False, has_offscreen_renderer=False,
            control_freq=control_freq, horizon=100000, ignore_done=True, hard_reset=False,
            lite_physics=True, renderer="mujoco",
        )

    # robosuite hooks ---------------------------------------------------------------------
    def _load_model(self):
        super()._load_model()
        # robosuite places each robot's base behind a table of this length (x)
        robot_model = self.robots[0].robot_model
        robot_model.set_base_xpos(robot_model.base_xpos_offset["table"](TABLE_FULL_SIZE[0]))
        arena = TableArena(table_full_size=TABLE_FULL_SIZE, table_friction=(0.9, 0.005, 0.0001),
                           table_offset=(0, 0, TABLE_TOP_Z))
        arena.set_origin([0, 0, 0])
        pos, xyaxes = self._head_camera
        cam = ET.Element("camera", name="head", mode="fixed", pos=" ".join(f"{v:.4f}" for v in pos),
                         xyaxes=" ".join(f"{v:.5f}" for v in xyaxes), fovy="45")
        arena.worldbody.append(cam)
        self.model = ManipulationTask(mujoco_arena=arena, mujoco_robots=[r.robot_model for r in self.robots])
        for b in self._bodies:
            self.model.worldbody.append(b.to_xml())
        for m in self._markers:
            self.model.worldbody.append(m)
        if self._textures:
            add_textures(self.model.asset)
        for k in range(self._extra_lights):
            # off until a domain switches them on (model.light_active); pose and colour are set per episode
            x, y = EXTRA_LIGHT_XY[k % len(EXTRA_LIGHT_XY)]
            ET.SubElement(self.model.worldbody, "light", name=f"fino_light{k + 1}", pos=f"{x} {y} 1.6",
                          dir=f"{-x / 4:.3f} {-y / 4:.3f} -1", directional="true", diffuse="0.35 0.35 0.35",
                          specular="0.2 0.2 0.2", castshadow="false", active="false")
        opt = self.model.root.find("option")
        if opt is None:
            opt = ET.SubElement(self.model.root, "option")
        if self._solver:
            opt.set("solver", self._solver)
        vis = self.model.root.find("visual")
        if vis is None:
            vis = ET.SubElement(self.model.root, "visual")
        q = vis.find("quality")
        if q is None:
            q = ET.SubElement(vis, "quality")
        q.set("offsamples", "0")

    def _initialize_sim(self, xml_string=None):
        # Visual-only meshes decimated (render cost follows the triangle count); collision meshes,
        # masses and inertias are untouched, so the physics is the same with or without.
        xml = xml_string if xml_string else self.model.get_xml()
        if self._mesh_fraction is not None and self._mesh_fraction < 1.0:
            xml = decimate_visual_meshes(xml, self._mesh_fraction)
        super()._initialize_sim(xml_string=xml)

    def _setup_references(self):
        super()._setup_references()
        m = self.sim.model
        self.body_ids = {b.name: m.body_name2id(b.name) for b in self._bodies}
        self.qpos_adr = {b.name: m.get_joint_qpos_addr(f"{b.name}_joint")[0] for b in self._bodies if b.free}
        self.qvel_adr = {b.name: m.get_joint_qvel_addr(f"{b.name}_joint")[0] for b in self._bodies if b.free}

    def _setup_observables(self):
        return OrderedDict()

    def _check_success(self):
        return False

    def reward(self, action=None):
        return 0.0

    # stepping -----------------------------------------------------------------------------
    def advance(self, action: np.ndarray) -> None:
        """One control step: robosuite's controller every ``CONTROLLER_PERIOD`` physics substeps, its
        torques held in between (``data.ctrl`` persists across steps), ``substep_hook`` after each."""
        policy_step = True
        n_sub = int(round(self.control_timestep / self.model_timestep))
        hook = self.substep_hook
        for i in range(n_sub):
            self.sim.step1()
            if i % CONTROLLER_PERIOD == 0:
                self._pre_action(action, policy_step)
            self.sim.step2()
            if hook is not None:
                hook()
            policy_step = False
        self.timestep += 1
        self.cur_time += self.control_timestep

    # state access -----------------------------------------------------------------------------
    def set_pose(self, name: str, pos, quat=(1, 0, 0, 0)) -> None:
        a = self.qpos_adr[name]
        self.sim.data.qpos[a:a + 3] = pos
        self.sim.data.qpos[a + 3:a + 7] = quat
        v = self.qvel_adr[name]
        self.sim.data.qvel[v:v + 6] = 0.0

    def body_pos(self, name: str) -> np.ndarray:
        return self.sim.data.body_xpos[self.body_ids[name]].copy()

    def body_xmat(self, name: str) -> np.ndarray:
        return self.sim.data.body_xmat[self.body_ids[name]].reshape(3, 3).copy()
