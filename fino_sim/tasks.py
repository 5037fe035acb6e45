"""The task registry: one registration per task, from which every per-task table is derived.

A registration names the task (its FAILURE action folder), its Gymnasium id, the env class and the
scripted expert (as import strings, so that registering imports neither MuJoCo nor robosuite), and
its injectable failure modes with the failure type each aims at and the physical magnitude its
severity sets. Everything else reads it:

* :data:`fino_sim.config.TASKS` (task -> Gymnasium id) and :data:`fino_sim.config.MODES`
  (task -> mode -> aimed failure type),
* :data:`fino_sim.failures.MAGNITUDES` (severity -> physical magnitude),
* :data:`fino_sim.data.layout.ACTIONS` (the dataset's action folders),
* :func:`fino_sim.envs.register_envs` (the Gymnasium ids and their lazy entry points),
* :class:`fino_sim.envs.base.FinoTaskEnv` (the expert module of its task).

The order of the registrations is FAILURE's order of actions; every derived table keeps it. This
module imports nothing from fino_sim, so that every layer may read it.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

#: Every failure type a detector can report.
FAILURE_TYPES = ("drop", "collision", "topple", "collapse", "spill", "mislocalization")

_NAME = re.compile(r"^[a-z][a-z0-9_]*$")
_ENV_ID = re.compile(r"^fino_sim/[A-Za-z][A-Za-z0-9]*-v\d+$")
_ENTRY = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")
_MODULE = re.compile(r"^[A-Za-z_][\w.]*$")


@dataclass(frozen=True)
class FailureMode:
    """An injectable failure mode: the failure type it aims at, and the magnitude its severity sets.

    Severity maps linearly from ``at_0`` (severity 0, a near miss) to ``at_1`` (severity 1, fails
    reliably). Magnitudes are stated in centimetres, the unit recorded in every episode's
    ``injection``; :meth:`fino_sim.failures.FailureSpec.magnitude_m` gives the metres the
    experts use.
    """

    aims: str
    param: str
    at_0: float
    at_1: float
    unit: str = "cm"

    def __post_init__(self):
        if self.aims not in FAILURE_TYPES:
            raise ValueError(f"failure mode aims at {self.aims!r}; valid failure types: {', '.join(FAILURE_TYPES)}")
        if not isinstance(self.param, str) or not self.param:
            raise ValueError(f"failure mode param must name the magnitude it sets, got {self.param!r}")
        if self.unit != "cm":
            raise ValueError(f"failure mode magnitudes are in 'cm' (the unit episodes record), got unit {self.unit!r}")
        for name in ("at_0", "at_1"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"failure mode {name} must be a finite number of cm, got {v!r}")


@dataclass(frozen=True)
class TaskSpec:
    """One task: ``name`` (FAILURE's action folder), ``env_id``, ``env`` ("module:Class"),
    ``expert`` (the module with the scripted expert's ``sample_params`` and ``plan``) and
    ``modes`` (mode name -> :class:`FailureMode`, in the order tools list them)."""

    name: str
    env_id: str
    env: str
    expert: str
    modes: dict[str, FailureMode]

    def __post_init__(self):
        if not isinstance(self.name, str) or not _NAME.match(self.name):
            raise ValueError(f"task name must be a lower-case identifier (the action folder), got {self.name!r}")
        if not isinstance(self.env_id, str) or not _ENV_ID.match(self.env_id):
            raise ValueError(f"task {self.name!r}: env_id must look like 'fino_sim/Name-v0', got {self.env_id!r}")
        if not isinstance(self.env, str) or not _ENTRY.match(self.env):
            raise ValueError(f"task {self.name!r}: env must be 'module:Class', got {self.env!r}")
        if not isinstance(self.expert, str) or not _MODULE.match(self.expert):
            raise ValueError(f"task {self.name!r}: expert must be a module path, got {self.expert!r}")
        if not isinstance(self.modes, dict) or not self.modes:
            raise ValueError(f"task {self.name!r}: modes must map at least one mode name to a FailureMode")
        for mode, spec in self.modes.items():
            if not isinstance(mode, str) or not _NAME.match(mode):
                raise ValueError(f"task {self.name!r}: mode name must be a lower-case identifier, got {mode!r}")
            if not isinstance(spec, FailureMode):
                raise ValueError(f"task {self.name!r}: mode {mode!r} must be a FailureMode, got {type(spec).__name__}")


#: Registered tasks by name, in registration order.
REGISTRY: dict[str, TaskSpec] = {}


def register_task(spec: TaskSpec) -> TaskSpec:
    """Add ``spec`` to :data:`REGISTRY`; a second task with the same name or Gymnasium id is an error."""
    if not isinstance(spec, TaskSpec):
        raise ValueError(f"register_task takes a TaskSpec, got {type(spec).__name__}")
    for other in REGISTRY.values():
        if spec.name == other.name or spec.env_id == other.env_id:
            raise ValueError(f"task {spec.name!r} ({spec.env_id}) is already registered "
                             f"as {other.name!r} ({other.env_id})")
    REGISTRY[spec.name] = spec
    return spec


# Magnitudes: severity 1.0 fails reliably and small severities are near misses (README, validation tables).

register_task(TaskSpec(
    name="push", env_id="fino_sim/Push-v0", env="fino_sim.envs.push:PushEnv", expert="fino_sim.policies.push",
    modes={
        "mislocalize": FailureMode("mislocalization", "target overshoot", 1.0, 9.0),
        "collision": FailureMode("collision", "obstacle offset from push path", 9.0, 0.0),
        "topple": FailureMode("topple", "contact height above table", 4.0, 11.0),
    },
))

register_task(TaskSpec(
    name="place", env_id="fino_sim/PickPlace-v0", env="fino_sim.envs.place:PickPlaceEnv",
    expert="fino_sim.policies.place",
    modes={
        "drop": FailureMode("drop", "height at which the grip fails", 3.0, 12.0),
        "collision": FailureMode("collision", "carry height above cube tops", 4.0, -2.0),
        "mislocalize": FailureMode("mislocalization", "placement offset", 1.0, 8.0),
    },
))

register_task(TaskSpec(
    name="pour", env_id="fino_sim/Pour-v0", env="fino_sim.envs.pour:PourEnv", expert="fino_sim.policies.pour",
    modes={
        "spill": FailureMode("spill", "pour offset from target cup", 2.0, 12.0),
        "drop": FailureMode("drop", "height at which the grip fails", 3.0, 12.0),
        "collision": FailureMode("collision", "carry height above target cup rim", 4.0, -4.0),
    },
))

register_task(TaskSpec(
    name="put_in", env_id="fino_sim/PlaceIn-v0", env="fino_sim.envs.put_in:PutInEnv",
    expert="fino_sim.policies.put_in",
    modes={
        "mislocalize": FailureMode("mislocalization", "placement offset from container", 1.0, 9.0),
        "drop": FailureMode("drop", "height at which the grip fails", 3.0, 12.0),
        "collision": FailureMode("collision", "carry height above container rim", 4.0, -3.0),
    },
))

register_task(TaskSpec(
    name="put_on", env_id="fino_sim/PutOn-v0", env="fino_sim.envs.put_on:PutOnEnv", expert="fino_sim.policies.put_on",
    modes={
        "collapse": FailureMode("collapse", "placement offset from tower axis", 0.5, 2.4),
        "drop": FailureMode("drop", "height at which the grip fails", 3.0, 12.0),
        "collision": FailureMode("collision", "carry height above tower top", 4.0, -3.0),
    },
))
