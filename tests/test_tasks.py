"""The task registry is the one source of every per-task table, and registrations are checked."""
from __future__ import annotations

import ast
import importlib
import importlib.util
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import pytest

import fino_sim
from fino_sim import config, failures
from fino_sim.data import layout
from fino_sim.tasks import FAILURE_TYPES, REGISTRY, FailureMode, TaskSpec, register_task

#: The published ids, folders and modes (other tools and datasets rely on them).
PUBLISHED = {
    "push": ("fino_sim/Push-v0", ("mislocalize", "collision", "topple")),
    "place": ("fino_sim/PickPlace-v0", ("drop", "collision", "mislocalize")),
    "pour": ("fino_sim/Pour-v0", ("spill", "drop", "collision")),
    "put_in": ("fino_sim/PlaceIn-v0", ("mislocalize", "drop", "collision")),
    "put_on": ("fino_sim/PutOn-v0", ("collapse", "drop", "collision")),
}


def test_registry_holds_the_published_tasks_in_failure_order():
    assert list(REGISTRY) == list(PUBLISHED)
    for name, (env_id, modes) in PUBLISHED.items():
        assert REGISTRY[name].env_id == env_id
        assert tuple(REGISTRY[name].modes) == modes


def test_every_table_is_derived_from_the_registry():
    assert config.TASKS == {n: t.env_id for n, t in REGISTRY.items()}
    assert list(config.TASKS) == list(REGISTRY)
    assert config.MODES == {n: {m: mode.aims for m, mode in t.modes.items()} for n, t in REGISTRY.items()}
    assert layout.ACTIONS == tuple(REGISTRY)
    assert set(failures.MAGNITUDES) == {(n, m) for n, t in REGISTRY.items() for m in t.modes}
    assert fino_sim.TASKS is config.TASKS and fino_sim.MODES is config.MODES
    assert config.FAILURE_TYPES == FAILURE_TYPES


def test_each_mode_aims_at_its_named_failure_type():
    aims = {m: mode.aims for t in REGISTRY.values() for m, mode in t.modes.items()}
    assert aims["mislocalize"] == "mislocalization" and aims["collapse"] == "collapse"
    assert all(a in FAILURE_TYPES for a in aims.values())


@pytest.mark.parametrize("name", list(REGISTRY))
def test_gym_ids_are_registered_with_the_lazy_entry_point(name):
    task = REGISTRY[name]
    spec = gym.spec(task.env_id)
    assert spec.entry_point == task.env and isinstance(spec.entry_point, str)
    assert spec.kwargs["task"] == name


def _class_task_name(module: str, cls_name: str):
    """The ``task_name = "..."`` literal of class ``cls_name`` in ``module``'s source, read without importing it
    (an env module imports robosuite); None when the module has no such class or attribute."""
    spec = importlib.util.find_spec(module)
    assert spec is not None and spec.origin, f"no module {module}"
    tree = ast.parse(Path(spec.origin).read_text())
    for node in tree.body:
        if isinstance(node, ast.ClassDef) and node.name == cls_name:
            for stmt in node.body:
                if (isinstance(stmt, ast.Assign) and [getattr(t, "id", None) for t in stmt.targets] == ["task_name"]
                        and isinstance(stmt.value, ast.Constant)):
                    return stmt.value.value
    return None


@pytest.mark.parametrize("name", list(REGISTRY))
def test_entry_point_names_the_task_env_and_expert(name):
    """The entry point's module defines the env class with this task's name (its source, not imported: the fast suite
    loads no robosuite; the sim test below imports them), and the expert module has the expert's functions."""
    task = REGISTRY[name]
    module, cls_name = task.env.split(":")
    assert _class_task_name(module, cls_name) == name
    expert = importlib.import_module(task.expert)
    assert callable(expert.sample_params) and callable(expert.plan)


@pytest.mark.sim
def test_entry_points_import_the_task_env_classes():
    for name, task in REGISTRY.items():
        module, cls_name = task.env.split(":")
        assert getattr(importlib.import_module(module), cls_name).task_name == name


def test_importing_fino_sim_loads_neither_mujoco_nor_the_envs():
    code = ("import sys, fino_sim, gymnasium; gymnasium.spec('fino_sim/Pour-v0'); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('mujoco', 'robosuite') "
            "or m.startswith('fino_sim.envs.')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", out


def test_magnitudes_are_recorded_in_cm_and_given_to_experts_in_metres():
    spec = failures.FailureSpec("drop", 0.5)
    mag = spec.magnitude("place")
    assert mag == {"param": "height at which the grip fails", "unit": "cm", "value": 7.5}
    assert spec.magnitude_m("place") == 0.075
    inj = failures.Injection.of(spec, "place")
    assert inj == failures.Injection("drop", 0.075)
    assert failures.Injection.of(None, "place") is None


def _spec(**kw) -> TaskSpec:
    args = dict(name="stack", env_id="fino_sim/Stack-v0", env="fino_sim.envs.stack:StackEnv",
                expert="fino_sim.policies.stack", modes={"drop": FailureMode("drop", "grip height", 3.0, 12.0)})
    args.update(kw)
    return TaskSpec(**args)


@pytest.mark.parametrize("kw, message", [
    ({"name": "Stack"}, "task name must be a lower-case identifier"),
    ({"env_id": "Stack-v0"}, "env_id must look like 'fino_sim/Name-v0'"),
    ({"env": "fino_sim.envs.stack.StackEnv"}, "env must be 'module:Class'"),
    ({"expert": "fino_sim/policies/stack"}, "expert must be a module path"),
    ({"modes": {}}, "modes must map at least one mode name"),
    ({"modes": {"drop": ("drop", "h", 1, 2)}}, "mode 'drop' must be a FailureMode"),
])
def test_bad_registrations_name_the_field(kw, message):
    with pytest.raises(ValueError, match=message):
        _spec(**kw)


@pytest.mark.parametrize("args, message", [
    (("crash", "x", 1.0, 2.0), "aims at 'crash'; valid failure types: drop"),
    (("drop", "", 1.0, 2.0), "param must name the magnitude"),
    (("drop", "x", float("nan"), 2.0), "at_0 must be a finite number of cm"),
    (("drop", "x", 1.0, "2"), "at_1 must be a finite number of cm"),
])
def test_bad_failure_modes_name_the_field(args, message):
    with pytest.raises(ValueError, match=message):
        FailureMode(*args)


def test_a_second_registration_of_a_name_or_id_is_refused():
    with pytest.raises(ValueError, match="'push' .* is already registered as 'push'"):
        register_task(_spec(name="push"))
    with pytest.raises(ValueError, match="already registered as 'pour'"):
        register_task(_spec(env_id="fino_sim/Pour-v0"))
    assert "stack" not in REGISTRY
