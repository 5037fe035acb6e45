"""Names shared by every stage: tasks, failure modes, robots, and the sensor defaults."""
from __future__ import annotations

from dataclasses import dataclass, field

#: Short task names (FAILURE's action folders) -> Gymnasium ids.
TASKS: dict[str, str] = {
    "push": "fino_sim/Push-v0",
    "place": "fino_sim/PickPlace-v0",
    "pour": "fino_sim/Pour-v0",
    "put_in": "fino_sim/PlaceIn-v0",
    "put_on": "fino_sim/PutOn-v0",
}

#: Supported failure modes per task, and the failure type each mode aims at.
MODES: dict[str, dict[str, str]] = {
    "push": {"mislocalize": "mislocalization", "collision": "collision", "topple": "topple"},
    "place": {"drop": "drop", "collision": "collision", "mislocalize": "mislocalization"},
    "pour": {"spill": "spill", "drop": "drop", "collision": "collision"},
    "put_in": {"mislocalize": "mislocalization", "drop": "drop", "collision": "collision"},
    "put_on": {"collapse": "collapse", "drop": "drop", "collision": "collision"},
}

#: Every failure type a detector can report.
FAILURE_TYPES = ("drop", "collision", "topple", "collapse", "spill", "mislocalization")

ROBOTS = ("Baxter", "Panda")

#: FAILURE's crop box (left, top, right, bottom) of the 640x480 head frame.
CROP_BOX = (220, 160, 444, 384)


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
            raise ValueError(f"size must be 224 (FAILURE crop), 640 (full 640x480 frame) or 16..224 for low-res tests, got {self.size!r}")
        if not (0 < float(self.fps) <= 20):
            raise ValueError(f"fps must be in (0, 20] (the control rate is 20 Hz), got {self.fps!r}")
        if not (0 < float(self.mesh_fraction) <= 1):
            raise ValueError(f"mesh_fraction must be in (0, 1] (1 = full visual meshes), got {self.mesh_fraction!r}")

    @property
    def resolution(self) -> tuple[int, int]:
        """(height, width) of the rendered frame."""
        return (480, 640) if self.size == 640 else (int(self.size), int(self.size))


@dataclass
class EpisodeConfig:
    """Everything that defines one episode besides the seed and the failure spec."""

    task: str = "push"
    robot: str = "Baxter"
    sensors: SensorConfig = field(default_factory=SensorConfig)
    audio: bool = True
    control_freq: int = 20

    def __post_init__(self):
        check_task(self.task)
        check_choice("robot", self.robot, ROBOTS)
        if isinstance(self.sensors, dict):
            self.sensors = SensorConfig(**self.sensors)
