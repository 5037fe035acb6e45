"""Names shared by every stage: tasks, failure modes, robots, the sensor defaults and the cache folder."""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from .tasks import FAILURE_TYPES as FAILURE_TYPES  # every failure type a detector can report
from .tasks import REGISTRY

#: Short task names (FAILURE's action folders) -> Gymnasium ids, from the task registry.
TASKS: dict[str, str] = {name: task.env_id for name, task in REGISTRY.items()}

#: Supported failure modes per task, and the failure type each mode aims at, from the task registry.
MODES: dict[str, dict[str, str]] = {name: {m: mode.aims for m, mode in task.modes.items()}
                                    for name, task in REGISTRY.items()}

ROBOTS = ("Baxter", "Panda")
#: The robot every entry point uses unless told otherwise (FAILURE was recorded on a Baxter).
DEFAULT_ROBOT = "Baxter"

#: FAILURE's crop box (left, top, right, bottom) of the 640x480 head frame.
CROP_BOX = (220, 160, 444, 384)

#: The environment variable that names fino-sim's cache folder.
CACHE_ENV = "FINO_SIM_CACHE"


def cache_root() -> Path:
    """The folder of every cache fino-sim keeps on disk: ``$FINO_SIM_CACHE``, else ``$XDG_CACHE_HOME/fino-sim``,
    else ``~/.cache/fino-sim``; an empty variable counts as unset.

    Each cache has its own subfolder: ``posture/`` (Baxter's ready postures), ``meshes/`` (decimated visual
    meshes) and ``datasets/`` (generated datasets of ``fino-sim eval --generate`` and ``fino_sim.testing``).
    Read on every call, so a variable set while the process runs (pytest's ``--fino-cache``) takes effect.
    """
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg).expanduser() if xdg else Path.home() / ".cache") / "fino-sim"


def check_choice(kind: str, value, choices) -> None:
    """Raise a ValueError naming the bad value and every valid choice."""
    if value not in choices:
        raise ValueError(f"unknown {kind} {value!r}; valid {kind}s: {', '.join(map(str, choices))}")


def check_task(task: str) -> str:
    check_choice("task", task, tuple(TASKS))
    return task


def check_mode(task: str, mode: str) -> str:
    check_task(task)
    if mode not in MODES[task]:
        raise ValueError(
            f"failure mode {mode!r} is not supported by task {task!r}; "
            f"valid modes for {task}: {', '.join(MODES[task])}"
        )
    return mode


@dataclass
class SensorConfig:
    """Head camera (and optional arm camera) settings.

    ``size=224`` renders FAILURE's 224x224 table crop directly; ``size=640`` renders the
    full 640x480 frame, whose crop box is :data:`CROP_BOX`. ``mesh_fraction``: the share of
    faces the robot's visual-only meshes keep when rendering (1.0 = the full meshes; see
    :func:`fino_sim.envs.meshes.decimate_visual_meshes`).
    """

    size: int = 224
    fps: float = 10.0
    depth_noise: bool = True
    arm_camera: bool = False
    render: bool = True
    mesh_fraction: float = 0.1

    def __post_init__(self):
        if self.size not in (224, 640) and not (16 <= int(self.size) <= 224):
            raise ValueError(f"size must be 224 (FAILURE crop), 640 (full 640x480 frame) or 16..224 for low-res tests, "
                             f"got {self.size!r}")
        if not (0 < float(self.fps) <= 20):
            raise ValueError(f"fps must be in (0, 20] (the control rate is 20 Hz), got {self.fps!r}")
        if not (0 < float(self.mesh_fraction) <= 1):
            raise ValueError(f"mesh_fraction must be in (0, 1] (1 = full visual meshes), got {self.mesh_fraction!r}")

    @property
    def resolution(self) -> tuple[int, int]:
        """(height, width) of the rendered frame."""
        return (480, 640) if self.size == 640 else (int(self.size), int(self.size))

