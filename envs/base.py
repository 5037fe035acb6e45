"""The shared Gymnasium environment over a :class:`~fino_sim.envs.scene.FinoScene`.

A task subclass supplies small hooks: ``_bodies`` / ``_markers`` (load scene), ``_initialize``
(per-episode randomization from the seed; it sets ``self.layout``, to which the base adds the
gripper's ``home`` position), ``_expert`` (the scripted solver for this episode,
failure injection included), ``_monitor`` (per-step failure-event detectors) and ``_evaluate``
(goal check -> named booleans, final failure events). The task's scripted expert module comes from
its registration (:mod:`fino_sim.tasks`) as ``self.policy``; what the episode records goes to
``self.recorder`` (:class:`~fino_sim.envs.recorder.EpisodeRecorder`).
"""
from __future__ import annotations

import importlib
import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from fino_sim.config import CROP_BOX, DEFAULT_ROBOT, ROBOTS, SensorConfig, check_choice, check_mode, check_task
from fino_sim.domains import Domain, draw_episode, load_domain
from fino_sim.domains.draws import is_identity
from fino_sim.failures import FailureSpec, Injection
from fino_sim.policies.base import Expert, down
from fino_sim.seeds import RNG_STAGES, stage_rngs  # noqa: F401  (RNG_STAGES re-exported)
from fino_sim.sensors import SAMPLE_RATE
from fino_sim.sensors.stream import RADIATION_EFFICIENCY
from fino_sim.tasks import REGISTRY

from .physics import DropMonitor, runaway, touching
from .recorder import EpisodeRecorder
from .scene import TABLE_TOP_Z, FinoScene

#: Where the working arm works (world x, y): in front of Baxter's right arm, reachable by Panda too.
WORKSPACE = np.array([0.02, -0.15])
#: Robots whose ready pose is solved by inverse kinematics rather than driven to from robosuite's
#: default joint configuration (Panda's default already suits the tasks).
IK_READY = {"Baxter": True, "Panda": False}
#: Ready pose of the gripper between episodes: beside the workspace, right of the head camera's
#: 224x224 crop, so that the first and last frames show the table and the arm enters from one edge
#: and leaves again, as in FAILURE.
HOME = np.array([WORKSPACE[0] - 0.12, WORKSPACE[1] - 0.27, TABLE_TOP_Z + 0.2])
#: Head camera: above and behind the table on the robot side, looking down at the workspace.
HEAD_CAM_POS = np.array([-0.16, -0.15, 1.78])
HEAD_CAM_TARGET = np.array([0.06, -0.15, TABLE_TOP_Z])


class SpeedScaledExpert:
    """The task's expert module with its sampled speeds (parameters named ``*speed*`` and ``slow``, all m/s)
    times ``scale`` (the domain's ``expert_speed_scale`` draw; at 1.0 the parameters are returned untouched)."""

    def __init__(self, module):
        self.module = module
        self.scale = 1.0

    def sample_params(self, rng):
        params = self.module.sample_params(rng)
        if self.scale != 1.0:
            params = {k: (v * self.scale if ("speed" in k or k == "slow") else v) for k, v in params.items()}
        return params

    def __getattr__(self, name):
        if name == "module":         # not set yet (copy, unpickling): no recursion through this method
            raise AttributeError(name)
        return getattr(self.module, name)


def kelvin_rgb(kelvin: float) -> np.ndarray:
    """RGB of a black body at ``kelvin`` relative to 6500 K's (Tanner Helland's fit of the CIE colour matching
    tables, 1000-40000 K; within a few % of the tables here): 6500 K gives (1, 1, 1) exactly."""
    def raw(k):
        t = k / 100.0
        r = 1.0 if t <= 66 else min(1.0, 1.292936186 * (t - 60) ** -0.1332047592)
        g = (0.39008157876 * math.log(t) - 0.63184144378) if t <= 66 else 1.129890861 * (t - 60) ** -0.0755148492
        b = 1.0 if t >= 66 else (0.0 if t <= 19 else 0.54320678911 * math.log(t - 10) - 1.19625408914)
        return np.clip([r, g, b], 0.0, 1.0)
    return raw(kelvin) / raw(6500.0)


def look_at(pos, target) -> np.ndarray:
    f = np.asarray(target, float) - pos
    f /= np.linalg.norm(f)
    right = np.cross(f, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, f)
    return np.concatenate([right, up])


class FinoTaskEnv(gym.Env):
    """Base class; see the task modules for each task's docstring."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    task_name = ""
    solver: str | None = None
    table_rgba = (0.93, 0.93, 0.91, 1.0)
    horizon_s = 16.0

    def __init__(self, task: str | None = None, robot: str = DEFAULT_ROBOT, size: int = 224, fps: float = 10.0,
                 render: bool = True, depth_noise: bool = True, arm_camera: bool = False, audio: bool = True,
                 render_mode: str | None = None, mesh_fraction: float = 0.1, domain: Domain | str | None = None):
        if task is not None and task != self.task_name:
            raise ValueError(f"{type(self).__name__} is task {self.task_name!r}, got task={task!r}")
        check_choice("robot", robot, ROBOTS)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.robot = robot
        #: what the episodes are drawn from (``fino_sim.domains``; None: the ``failure`` preset)
        self.domain = load_domain(domain)
        self.policy = SpeedScaledExpert(importlib.import_module(REGISTRY[check_task(self.task_name)].expert))
        self.sensors = SensorConfig(size=size, fps=fps, depth_noise=depth_noise, arm_camera=arm_camera, render=render,
                                    mesh_fraction=mesh_fraction)
        self.use_audio = audio
        self.render_mode = render_mode
        self.metadata = dict(self.metadata, render_fps=fps)
        head_camera = (HEAD_CAM_POS, look_at(HEAD_CAM_POS, HEAD_CAM_TARGET))
        self.scene = FinoScene(robot, self._bodies(), self._markers(), head_camera,
                               solver=self.solver, mesh_fraction=self.sensors.mesh_fraction if render else None,
                               textures=self.domain.textured, extra_lights=self.domain.max_lights - 1)
        self._domain_writes: list = []
        self.dt = self.scene.control_timestep
        self._setup_robot()
        self._home_robot()
        h, w = self.sensors.resolution
        self.recorder = EpisodeRecorder((h, w))
        self._camera = None
        self._arm_camera = None
        lo = np.array([-0.5, -0.7, TABLE_TOP_Z - 0.05, -math.pi, -math.pi, -math.pi, -1.0], np.float32)
        hi = np.array([0.45, 0.4, TABLE_TOP_Z + 0.6, math.pi, math.pi, math.pi, 1.0], np.float32)
        self.action_space = spaces.Box(lo, hi, dtype=np.float32)
        obs = {
            "rgb": spaces.Box(0, 255, (h, w, 3), np.uint8),
            "depth": spaces.Box(0, 65535, (h, w), np.uint16),
            # joint angles (rad) and finger positions (m): well inside +-10
            "proprio": spaces.Box(-10.0, 10.0, (len(self._arm_qpos) + len(self._grip_qpos),), np.float32),
        }
        if arm_camera:
            obs["arm_rgb"] = spaces.Box(0, 255, (h, w, 3), np.uint8)
        #: microphone samples per control step (16 kHz at 20 Hz: 800)
        self._audio_block = int(round(SAMPLE_RATE * self.dt))
        if audio:
            # the microphone's last control step as its stream delivered it (7 ms behind the physics
            # clock; Episode.audio is the whole waveform on the physics clock)
            obs["audio"] = spaces.Box(-1.0, 1.0, (self._audio_block,), np.float32)
        self.observation_space = spaces.Dict(obs)
        self.failure: FailureSpec | None = None
        #: the failure the expert is told to inject (magnitude in metres), or None
        self.to_inject: Injection | None = None
        self.expert = None

    # --- robot plumbing ---------------------------------------------------------------------
    def _setup_robot(self):
        r = self.scene.robots[0]
        self._robosuite_robot = r
        m = self.scene.sim.model
        joints = r._ref_joint_pos_indexes
        self._arm_qpos = np.array(joints[: len(joints) // len(r.arms)] if len(r.arms) > 1 else joints)
        self._grip_qpos = np.array(r._ref_gripper_joint_pos_indexes["right"])
        g = r.gripper["right"]

        def bodies_of(*groups) -> np.ndarray:
            return np.unique(m.geom_bodyid[[m.geom_name2id(n) for k in groups for n in g.important_geoms[k]]])

        self.finger_bodies = bodies_of("left_finger", "right_finger", "left_fingerpad", "right_fingerpad")
        self.left_finger_bodies = bodies_of("left_finger", "left_fingerpad")
        self.right_finger_bodies = bodies_of("right_finger", "right_fingerpad")
        robot_root = m.body_name2id(r.robot_model.root_body)
        self.robot_bodies = np.array([b for b in range(m.nbody) if self._is_descendant(m, b, robot_root)])
        self.eef_site = r.eef_site_id["right"]
        self._grip_forced_open = False
        split = r._action_split_indexes
        self._act_arm = slice(*split["right"])
        self._act_grip = slice(*split["right_gripper"])
        self._act_left = slice(*split["left"]) if "left" in split else None
        self._act_left_grip = slice(*split["left_gripper"]) if "left_gripper" in split else None

    def _home_pose(self):
        """Ready pose of the gripper (position, orientation): pointing down at ``HOME``, beside the workspace."""
        return HOME, down()

    def _home_robot(self, seconds: float = 3.0) -> None:
        """Bring the arm once to its ready pose (:meth:`_home_pose`) and make that the reset
        configuration, so every episode starts from rest in the same pose. Robots in
        ``IK_READY`` are first put in an inverse-kinematics posture (see ``posture.py``)."""
        from scipy.spatial.transform import Rotation, Slerp

        self.scene.reset()
        d = self.scene.sim.data
        home, target = self._home_pose()
        if IK_READY[self.robot]:
            from .posture import ready_posture

            m = self.scene.sim.model._model
            q = ready_posture(m, d._data, self._arm_qpos, self.eef_site, home, target,
                              self._robosuite_robot.init_qpos[: len(self._arm_qpos)], set(self.robot_bodies.tolist()))
            init = np.array(self._robosuite_robot.init_qpos, float)
            init[: len(q)] = q
            self._robosuite_robot.init_qpos = init
            self.scene.reset()
            seconds = 1.5
        p0 = self.eef_pos()
        r0 = Rotation.from_matrix(d.site_xmat[self.eef_site].reshape(3, 3))
        slerp = Slerp([0, 1], Rotation.concatenate([r0, target]))
        self._left_park = self._left_park_pose() if self._act_left is not None else None
        n = int(seconds / self.dt)
        for k in range(n):
            a = min(1.0, k / (0.6 * n))
            act = np.concatenate([p0 + (home - p0) * a, slerp(a).as_rotvec(), [-1.0]])
            self.scene.advance(self._full_action(act))
        self._robosuite_robot.init_qpos = d.qpos[self._robosuite_robot._ref_joint_pos_indexes].copy()

    @staticmethod
    def _is_descendant(m, b, root) -> bool:
        while b > 0:
            if b == root:
                return True
            b = m.body_parentid[b]
        return b == root

    def eef_pos(self) -> np.ndarray:
        return self.scene.sim.data.site_xpos[self.eef_site].copy()

    def eef_rot(self):
        from scipy.spatial.transform import Rotation
        return Rotation.from_matrix(self.scene.sim.data.site_xmat[self.eef_site].reshape(3, 3))

    def _full_action(self, action: np.ndarray) -> np.ndarray:
        a = np.zeros(self.scene.action_dim)
        a[self._act_arm] = action[:6]
        a[self._act_grip] = -1.0 if self._grip_forced_open else action[6]
        if self._act_left is not None:
            a[self._act_left] = self._left_park
            a[self._act_left_grip] = -1.0
        return a

    # --- task hooks -----------------------------------------------------------------------------
    def _bodies(self):
        raise NotImplementedError

    def _markers(self):
        return []

    def _initialize(self, rng: np.random.Generator) -> dict:
        raise NotImplementedError

    def _expert(self, rng: np.random.Generator):
        raise NotImplementedError

    def _monitor(self, t: float) -> None:
        """Per control step: update the task's failure-event detectors."""

    def _evaluate(self) -> tuple[dict[str, bool], list[dict]]:
        raise NotImplementedError

    # --- Gymnasium API --------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        failure = options.get("failure")
        if isinstance(failure, dict):
            failure = FailureSpec.from_dict(failure)
        if failure is not None:
            check_mode(self.task_name, failure.mode)
        self.failure = failure
        rng = self._stage_rngs(seed)
        self.domain_draws = draw_episode(self.domain, rng["domain"])
        self._identity = is_identity(self.domain_draws)
        self.policy.scale = self.domain_draws["expert_speed_scale"]
        self.scene.rng = rng["scene"]  # robosuite samplers draw from env.rng
        self.scene.reset()
        self._grip_fault(False)
        sim = self.scene.sim
        sim.data.time = 0.0  # the episode clock: frames, events, phases and audio all start here
        self.events: list[dict] = []
        self.injection = None  # what is recorded: the spec, its magnitude in cm and when it started
        if failure is not None:
            self.injection = {"mode": failure.mode, "severity": failure.severity, **failure.magnitude(self.task_name),
                              "start": None}
        self.to_inject = Injection.of(failure, self.task_name)
        self.randomization = self._randomize_common(rng["layout"])
        self.randomization.update(self._initialize(rng["layout"]))
        self._apply_domain_objects()
        self._apply_robot_look()
        self.randomization["domain"] = {"name": self.domain.name, "draws": self.domain_draws}
        sim.forward()
        self._left_park = self._left_park_pose() if self._act_left is not None else None
        self.layout.update(home=self.eef_pos())  # every expert starts and ends here
        self.expert = self._expert(rng["expert"])
        self._obs_rng = rng["depth_noise"]
        self._next_frame = 0.0
        self.recorder.clear(self.expert.stage_log)
        self.invalid_reason = None
        self.done = False
        self._start_sensors(rng["camera"])
        self._start_audio(rng["audio"])
        self._capture(force=True)
        return self._obs(), self._info()

    def _stage_rngs(self, seed: int | None) -> dict[str, np.random.Generator]:
        """One generator per stage (``RNG_STAGES``), each from its own child of the episode seed
        (``SeedSequence(seed).spawn``): a draw added to one stage leaves every other stage's draws as
        they were. Without a seed the root comes from the env's ``np_random`` (seeded by the last
        ``reset(seed=...)``), so unseeded resets still follow from the first seed."""
        return stage_rngs(seed if seed is not None else int(self.np_random.integers(2**63)))

    def step(self, action):
        action = np.asarray(action, dtype=np.float32)
        if action.shape != (7,):
            raise ValueError(f"action must have shape (7,) = [x, y, z, rotvec(3), gripper], got {action.shape}")
        if self.done:
            raise RuntimeError("step() called after the episode ended; call reset()")
        self.scene.advance(self._full_action(action))
        t = self.time
        self.recorder.step(t, action, self._proprio())
        self._after_step(t)
        reason = runaway(self.scene.sim.data)
        if reason is not None:
            self.invalid_reason = f"invalid at t={t:.2f}s: {reason}"
        self._monitor(t)
        self._capture()
        expert_done = self.expert is not None and self.expert.done
        terminated = bool(expert_done or self.invalid_reason is not None)
        truncated = bool(not terminated and t >= self.horizon_s)
        info = self._info()
        reward = 0.0
        if terminated or truncated:
            self.done = True
            info.update(self.outcome())
            self._finish_audio()
            reward = float(info["label"] == 0) if info["label"] is not None else 0.0
        return self._obs(), reward, terminated, truncated, info

    def render(self):
        frames = self.recorder.rgb
        return frames[-1] if frames else np.zeros((*self.recorder.frame_shape, 3), np.uint8)

    def close(self):
        for cam in (self._camera, self._arm_camera):
            if cam is not None:
                cam.close()
        self._camera = self._arm_camera = None
        self.scene.close()

    # --- expert convenience -----------------------------------------------------------------------
    def expert_action(self) -> np.ndarray:
        """The scripted expert's next action (the rollout uses this as the robot's program)."""
        a = self.expert.act(self.eef_pos())
        if self.injection is not None and self.injection["start"] is None and "inject" in self.expert.marks:
            self.injection["start"] = round(self.expert.marks["inject"], 4)
            if self.injection["mode"] == "drop":
                self._grip_fault(True)
        return a

    def _play(self, waypoints) -> Expert:
        """The scripted expert playing ``waypoints`` from the gripper's current pose."""
        return Expert(waypoints, self.eef_pos(), self.eef_rot(), self.dt)

    def _grip_fault(self, on: bool) -> None:
        """Drop injection: the gripper hardware opens while the program still commands it closed."""
        self._grip_forced_open = on

    @property
    def time(self) -> float:
        return round(float(self.scene.sim.data.time), 6)

    @property
    def phase(self) -> str:
        return self.expert.phase if self.expert is not None else "approach"

    # --- outcome ----------------------------------------------------------------------------------
    def outcome(self) -> dict[str, Any]:
        """Label from physics: failure types observed (earliest first), onset, near miss, invalid."""
        if self.invalid_reason is not None:
            return {"label": None, "failure_types": [], "onset": None, "near_miss": False, "invalid": True,
                    "invalid_reason": self.invalid_reason, "goal": {}}
        goal, final_events = self._evaluate()
        events = sorted(self.events + final_events, key=lambda e: e["time"])
        types = []
        for e in events:
            if e["type"] not in types:
                types.append(e["type"])
        label = int(bool(types))
        onset = round(float(events[0]["time"]), 4) if events else None
        return {"label": label, "failure_types": types, "onset": onset,
                "near_miss": bool(self.failure is not None and label == 0), "invalid": False,
                "invalid_reason": None, "goal": goal, "failure_events": events}

    # --- internals ----------------------------------------------------------------------------------
    def _randomize_common(self, rng) -> dict:
        """Table colour and lights: the ``layout`` stage draws the table tint, the light scale and the arena
        light's position offset (the ranges are the domain's); table colour and texture, added lights, light
        direction and colour temperature come from the domain's draws."""
        m = self.scene.sim.model
        d, dr = self.domain, self.domain_draws
        out = {}
        tint = rng.uniform(d.table_tint[0], d.table_tint[1], 3)
        table_geoms = [i for i in range(m.ngeom) if (m.geom_id2name(i) or "").startswith("table_visual")]
        table_rgba = np.array(self.table_rgba) if dr["table_rgb"] is None else np.r_[dr["table_rgb"], 1.0]
        for i in table_geoms:
            m.geom_matid[i] = self._texture_material(dr["table_texture"])
            m.geom_rgba[i] = np.clip(table_rgba + np.r_[tint, 0], 0, 1)
        n_own = m.nlight - self.scene._extra_lights     # the arena's own lights (1), then the domain's
        if not hasattr(self, "_light_nominal"):
            self._light_nominal = (m.light_diffuse.copy(), m.light_pos.copy(), m.light_dir.copy())
        k = rng.uniform(d.light_scale[0], d.light_scale[1])
        m.light_diffuse[:n_own] = np.clip(self._light_nominal[0][:n_own] * k, 0, 1)
        m.light_pos[:n_own] = self._light_nominal[1][:n_own] + rng.uniform(
            d.light_offset_m[0], d.light_offset_m[1], self._light_nominal[1][:n_own].shape)
        if not self._identity["lights"] or n_own < m.nlight:
            self._domain_lights(k, n_own)
        out["light_scale"] = round(float(k), 4)
        out["table_tint"] = [round(float(v), 4) for v in tint]
        return out

    def _domain_lights(self, k: float, n_own: int) -> None:
        """The domain's lights: colour temperature on every light, each light's direction tilted by its draw
        about a drawn azimuth, and the added lights on (``light_count``) at their nominal pose plus the
        domain's offset, with the arena light's intensity scale."""
        m = self.scene.sim.model._model
        dr = self.domain_draws
        colour = kelvin_rgb(dr["light_temperature_k"])
        offsets = np.reshape(dr["extra_light_offset_m"], (-1, 3))
        for i in range(m.nlight):
            if i >= n_own:
                m.light_active[i] = int(i < dr["light_count"])
                m.light_diffuse[i] = np.clip(self._light_nominal[0][i] * k, 0, 1)
                m.light_pos[i] = self._light_nominal[1][i] + offsets[i - n_own]
            m.light_diffuse[i] = np.clip(m.light_diffuse[i] * colour, 0, 1)
            tilt, az = math.radians(dr["light_tilt_deg"][i]), math.radians(dr["light_azimuth_deg"][i])
            d0 = self._light_nominal[2][i] / np.linalg.norm(self._light_nominal[2][i])
            a = np.cross(d0, [math.cos(az), math.sin(az), 0.0])
            if tilt > 0 and np.linalg.norm(a) > 1e-9:
                from scipy.spatial.transform import Rotation

                d0 = Rotation.from_rotvec(a / np.linalg.norm(a) * tilt).apply(d0)
            m.light_dir[i] = d0

    def _texture_material(self, family: str) -> int:
        """Material id of a texture family compiled into the model (-1: ``none``, a flat colour)."""
        if family == "none":
            return -1
        return int(self.scene.sim.model._model.material(f"fino_mat_{family}").id)

    def _domain_write(self, array: np.ndarray, index, value) -> None:
        """Write ``value`` into ``array[index]`` and remember it, so that the next episode puts the value back
        if its task did not set it anew (a factor on a mass never compounds over episodes)."""
        before = np.array(array[index], copy=True)
        array[index] = value
        self._domain_writes.append((array, index, before, np.array(array[index], copy=True)))

    def _undo_domain_writes(self) -> None:
        for array, index, before, written in reversed(self._domain_writes):
            if np.array_equal(array[index], written):
                array[index] = before
        self._domain_writes = []

    def _apply_domain_objects(self) -> None:
        """The domain's draws on the task objects, after the task drew its own values: mass (and inertia) and
        sliding friction factors, a hue rotation of each geom's colour, a texture family. Identity draws
        (the ``failure`` preset's) write nothing."""
        import colorsys

        self._undo_domain_writes()
        m = self.scene.sim.model._model
        dr, ident = self.domain_draws, self._identity
        mat = self._texture_material(dr["object_texture"]) if self.domain.textured else None
        hue = dr["object_hue_shift_deg"] / 360.0
        for spec in self.scene._bodies:
            b = self.scene.body_ids[spec.name]
            if not ident["mass"]:
                s = dr["object_mass_scale"]
                self._domain_write(m.body_mass, b, m.body_mass[b] * s)
                self._domain_write(m.body_inertia, b, m.body_inertia[b] * s)
            for g in range(int(m.body_geomadr[b]), int(m.body_geomadr[b] + m.body_geomnum[b])):
                if not ident["friction"]:
                    self._domain_write(m.geom_friction, (g, 0), m.geom_friction[g, 0] * dr["object_friction_scale"])
                if not ident["hue"]:
                    h, li, sa = colorsys.rgb_to_hls(*m.geom_rgba[g, :3])
                    self._domain_write(m.geom_rgba, (g, slice(0, 3)), colorsys.hls_to_rgb((h + hue) % 1.0, li, sa))
                if mat is not None:
                    self._domain_write(m.geom_matid, g, mat)

    #: robot material finishes: (specular, shininess, reflectance)
    _FINISH = {"matte": (0.05, 0.05, 0.0), "satin": (0.3, 0.3, 0.0), "glossy": (0.8, 0.8, 0.05)}

    def _apply_robot_look(self) -> None:
        """Robot and gripper paint and finish. A paint colour replaces the colour of the robot's painted
        materials (robosuite's Baxter red, Panda white: any material with chroma > 0.3 or mean > 0.45), scaled
        by each material's own brightness relative to the brightest, so shading between parts survives;
        dark trim stays. Off (robosuite's look) when the draws say so."""
        m = self.scene.sim.model._model
        if not hasattr(self, "_robot_mats"):
            bodies = set(self.robot_bodies.tolist())
            grip = set(int(b) for b in np.r_[self.finger_bodies, self._gripper_bodies()])
            mats, flat = {}, {}
            for g in range(m.ngeom):
                if m.geom_bodyid[g] in bodies and m.geom_group[g] == 1:
                    part = "gripper" if m.geom_bodyid[g] in grip or "gripper" in (m.material(int(m.geom_matid[g])).name
                                                                                 if m.geom_matid[g] >= 0 else "") \
                        else "robot"
                    if m.geom_matid[g] >= 0:
                        mats[int(m.geom_matid[g])] = part
                    else:
                        flat[g] = part
            self._robot_mats = mats
            self._robot_flat = flat
            self._robot_nominal = (m.mat_rgba.copy(), m.mat_specular.copy(), m.mat_shininess.copy(),
                                   m.mat_reflectance.copy(), m.geom_rgba.copy())
        dr = self.domain_draws
        if self._identity["robot"] and not getattr(self, "_robot_painted", False):
            return
        rgba, spec, shin, refl, geom_rgba = self._robot_nominal
        for i in self._robot_mats:
            m.mat_rgba[i], m.mat_specular[i] = rgba[i], spec[i]
            m.mat_shininess[i], m.mat_reflectance[i] = shin[i], refl[i]
        for g in self._robot_flat:
            m.geom_rgba[g] = geom_rgba[g]
        self._robot_painted = not self._identity["robot"]
        if not self._robot_painted:
            return
        paint = {"robot": dr["robot_rgb"], "gripper": dr["gripper_rgb"]}
        painted = [c for c in [rgba[i, :3] for i in self._robot_mats] + [geom_rgba[g, :3] for g in self._robot_flat]
                   if np.ptp(c) > 0.3 or c.mean() > 0.45]
        top = max([float(c.max()) for c in painted], default=1.0)
        for i, part in self._robot_mats.items():
            c = rgba[i, :3]
            if paint[part] is not None and (np.ptp(c) > 0.3 or c.mean() > 0.45):
                m.mat_rgba[i, :3] = np.asarray(paint[part]) * (c.max() / top)
            if dr["robot_finish"] != "original":
                m.mat_specular[i], m.mat_shininess[i], m.mat_reflectance[i] = self._FINISH[dr["robot_finish"]]
        for g, part in self._robot_flat.items():
            c = geom_rgba[g, :3]
            if paint[part] is not None and (np.ptp(c) > 0.3 or c.mean() > 0.45):
                m.geom_rgba[g, :3] = np.asarray(paint[part]) * (c.max() / top)

    def _gripper_bodies(self) -> np.ndarray:
        m = self.scene.sim.model._model
        root = self.scene.sim.model.body_name2id(self._robosuite_robot.gripper["right"].root_body)
        return np.array([b for b in range(m.nbody) if self._is_descendant(m, b, root)], int)

    def _left_park_pose(self):
        d = self.scene.sim.data
        r = self._robosuite_robot
        site = r.eef_site_id["left"]
        from scipy.spatial.transform import Rotation
        pos = d.site_xpos[site].copy()
        if not hasattr(self, "_left_park_pos"):
            self._left_park_pos = pos + [-0.1, 0.2, 0.1]  # out of the head camera's crop
        pos = self._left_park_pos
        return np.concatenate([pos, Rotation.from_matrix(d.site_xmat[site].reshape(3, 3)).as_rotvec()])

    def _proprio(self) -> np.ndarray:
        q = self.scene.sim.data.qpos
        return np.concatenate([q[self._arm_qpos], q[self._grip_qpos]]).astype(np.float32)

    def _start_sensors(self, rng):
        """Sensors are created on first use (rendering contexts) and re-seeded every episode."""
        if self.sensors.render and self._camera is None:
            from fino_sim.sensors.camera import RGBDCamera
            m, d = self.scene.sim.model._model, self.scene.sim.data._data
            h, w = self.recorder.frame_shape
            crop = None if self.sensors.size == 640 else CROP_BOX
            self._camera = RGBDCamera(m, d, "head", h, w, crop=crop, noise=self.sensors.depth_noise,
                                      shadows=self.domain.any_shadows)
            if self.sensors.arm_camera:
                self._arm_camera = RGBDCamera(m, d, self._arm_camera_name(), h, w, noise=False)
        dr = self.domain_draws
        if self._camera is not None:
            from fino_sim.sensors.camera import DepthNoise, RGBEffects, jitter_camera
            self.randomization["camera_jitter"] = jitter_camera(
                self.scene.sim.model._model, "head", rng, pos_sigma_m=dr["camera_pos_sigma_m"],
                rot_sigma_deg=dr["camera_rot_sigma_deg"])
            cam = self._camera
            cam.set_fov_scale(dr["camera_fov_scale"])
            cam.depth_noise = DepthNoise(disparity_sigma_px=dr["depth_sigma_px"], dropout_prob=dr["depth_dropout"])
            if cam.shadows:
                m = self.scene.sim.model._model
                m.light_castshadow[:] = 0
                m.light_castshadow[0] = int(dr["shadows"])     # the arena's light: one shadow pass
                cam.set_shadows(dr["shadows"])
            wb_r, wb_b = dr["white_balance_rb"]
            self._rgb_effects = RGBEffects(dr["exposure_ev"], wb_r, wb_b, dr["rgb_shot_noise"], dr["rgb_read_noise"],
                                           dr["rgb_blur_px"])
            self._rgb_rng = np.random.default_rng(dr["seeds"]["rgb_noise"])

    def _arm_camera_name(self) -> str:
        m = self.scene.sim.model
        names = [m.camera_id2name(i) for i in range(m.ncam)]
        wrist = [n for n in names if n and "eye_in_hand" in n]
        hand = [n for n in wrist if "right" in n] or wrist
        if not hand:
            raise ValueError(f"robot {self.robot} has no wrist camera; cameras: {names}")
        return hand[0]

    def _capture(self, force: bool = False):
        t = self.time
        if not force and t + 1e-9 < self._next_frame:
            return
        self._next_frame += 1.0 / self.sensors.fps
        rec = self.recorder
        rec.stamps.append(t)
        if self._camera is None:
            return
        rgb, depth = self._camera.render(self._obs_rng if self.sensors.depth_noise else None)
        if not self._rgb_effects.identity:
            rgb = self._rgb_effects.apply(rgb, self._rgb_rng)
        rec.rgb.append(rgb)
        rec.depth.append(depth)
        if self._arm_camera is not None:
            rec.arm_rgb.append(self._arm_camera.render(None)[0])

    def _body_materials(self) -> dict[int, str]:
        """Sounding bodies: the table top, every task object (its BodySpec material), the robot."""
        m = self.scene.sim.model
        mats = {int(b): "robot" for b in self.robot_bodies}
        mats[m.body_name2id("table")] = "table"
        for spec in self.scene._bodies:
            mats[self.scene.body_ids[spec.name]] = spec.material
        return mats

    def _start_audio(self, rng: np.random.Generator) -> None:
        from fino_sim.sensors.contacts import RobotContactLog

        if getattr(self, "_robot_contacts", None) is None:
            self._robot_contacts = RobotContactLog(self.scene.sim.model, self.robot_bodies)
        self._robot_contacts.reset()
        robot_contacts, scene = self._robot_contacts, self.scene
        self.scene.substep_hook = lambda: robot_contacts.record(scene.sim.data)
        if not self.use_audio:
            return
        from fino_sim.sensors.audio import AudioConfig, AudioStream, RobotSoundLog, add_domain_background
        from fino_sim.sensors.contacts import ContactLogger

        if not hasattr(self, "_materials"):
            self._materials = self._body_materials()
        d = self.domain
        config = AudioConfig(gain_db_range=d.mic_gain_db, rt60_range_s=d.rt60_s, drr_db_range=d.drr_db,
                             mic_distance_range_m=d.mic_distance_m, room_noise_dbfs_range=d.room_noise_dbfs,
                             fan_noise_dbfs_range=d.fan_noise_dbfs, hum_dbfs_range=d.hum_dbfs,
                             self_noise_dbfs_range=d.self_noise_dbfs)
        self._audio_stream = AudioStream(np.random.default_rng(int(rng.integers(2**63))), config)
        self.randomization["domain"]["acoustic_background"] = add_domain_background(
            self._audio_stream, self.domain_draws, d.background_dir,
            np.random.default_rng(self.domain_draws["seeds"]["acoustic_background"]))
        self._audio_last = np.zeros(self._audio_block, np.float32)
        self._contacts = ContactLogger(self.scene.sim.model, self._materials, rng=rng)
        self._contacts.prime(self.scene.sim.data)
        self._robot_sound = RobotSoundLog()
        contacts = self._contacts

        def hook():
            data = scene.sim.data
            contacts.record(data)
            robot_contacts.record(data)

        self.scene.substep_hook = hook
        r = self._robosuite_robot
        n_arm = len(self._arm_qpos)
        self._arm_qvel = np.array(r._ref_joint_vel_indexes[:n_arm])
        self._grip_qvel = np.array(r._ref_gripper_joint_vel_indexes["right"])

    def _after_step(self, t: float) -> None:
        if self.use_audio:
            qv = self.scene.sim.data.qvel
            self._robot_sound.append(t, qv[self._arm_qvel], qv[self._grip_qvel])
            block = self._audio_stream.advance(self._contacts, self._robot_sound, t)
            n = len(self._audio_last)
            self._audio_last = block[-n:] if len(block) >= n else np.r_[self._audio_last[len(block):], block]

    def _finish_audio(self) -> None:
        if not self.use_audio or self.invalid_reason is not None:
            return
        audio, events, info = self._audio_stream.finish(self.time)
        self.recorder.audio, self.recorder.audio_events = audio, events
        self.randomization["audio"] = {k: v for k, v in info.items() if isinstance(v, (int, float, str, list, dict))}
        if info["over_budget"] or info["clipped_samples"]:
            import logging

            logging.getLogger("fino_sim").warning(
                "%s: audio %s%s (radiated %.3g J, budget %.3g J = %.0e x %.3g J dissipated; %d samples clipped)",
                self.task_name, "over the acoustic energy budget" if info["over_budget"] else "",
                " clipped" if info["clipped_samples"] else "", info["radiated_energy_j"], info["energy_budget_j"],
                RADIATION_EFFICIENCY, info["dissipated_energy_j"], info["clipped_samples"])

    def _obs(self) -> dict:
        rec = self.recorder
        h, w = rec.frame_shape
        obs = {
            "rgb": rec.rgb[-1].copy() if rec.rgb else np.zeros((h, w, 3), np.uint8),
            "depth": rec.depth[-1].copy() if rec.depth else np.zeros((h, w), np.uint16),
            "proprio": self._proprio(),
        }
        if self.sensors.arm_camera:
            obs["arm_rgb"] = rec.arm_rgb[-1].copy() if rec.arm_rgb else np.zeros((h, w, 3), np.uint8)
        if self.use_audio:
            obs["audio"] = self._audio_last.copy()
        return obs

    def _info(self) -> dict:
        return {"time": self.time, "phase": self.phase, "events": list(self.events),
                "invalid": self.invalid_reason is not None, "invalid_reason": self.invalid_reason}

    # --- shared detectors ------------------------------------------------------------------------------
    def robot_contact_entries(self) -> list[dict]:
        """This episode's robot contacts (see :class:`fino_sim.sensors.contacts.RobotContactLog`)."""
        log = getattr(self, "_robot_contacts", None)
        return [] if log is None else log.entries()

    def _contacts_of(self, body_id: int) -> np.ndarray:
        m, d = self.scene.sim.model._model, self.scene.sim.data._data
        return touching(m, d, np.array([body_id]))

    def _finger_contact(self, body_id: int, carried=()) -> tuple[bool, bool]:
        """(held by the fingers, touching anything that is neither the robot nor in ``carried``)."""
        c = self._contacts_of(body_id)
        fingers = np.isin(c, self.finger_bodies)
        other = ~np.isin(c, self.robot_bodies) & ~np.isin(c, np.asarray(carried, int))
        return bool(fingers.any()), bool(other.any())

    def _set_box(self, name: str, half, mass: float, rgba, friction: float) -> None:
        """Per-episode size, mass, colour and friction of a one-box body (no recompiling)."""
        m = self.scene.sim.model._model
        b = self.scene.body_ids[name]
        g = int(m.body_geomadr[b])
        half = np.asarray(half, float)
        m.geom_size[g] = half
        m.geom_rbound[g] = float(np.linalg.norm(half))
        m.geom_aabb[g] = np.r_[0.0, 0.0, 0.0, half]
        m.geom_rgba[g] = rgba
        m.geom_friction[g, 0] = friction
        m.body_mass[b] = mass
        a, bb, c = 2 * half
        m.body_inertia[b] = mass / 12 * np.array([bb * bb + c * c, a * a + c * c, a * a + bb * bb])

    def _rest_time(self, settle) -> float:
        """When an object ended where it is: its last motion, or the robot's release if later."""
        release = [t for t, stage, _ in self.recorder.stages if stage == "release"]
        return round(max(settle.last_motion, release[0] if release else 0.0), 4)

    def _drop_update(self, monitor: DropMonitor, name: str, t: float, carried=()) -> None:
        held, other = self._finger_contact(monitor.body, carried)
        n_before = len(monitor.events)
        actions = self.recorder.actions
        closed = bool(actions and actions[-1][6] > 0)
        monitor.update(t, self.scene.body_pos(name)[2], held, other, closed)
        if len(monitor.events) > n_before:
            self.events.append(monitor.events[-1] | {"body": name})
