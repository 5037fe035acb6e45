"""What an env records during one episode, in the order it happened; ``rollout`` turns it into an Episode."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fino_sim.policies.base import phase_spans


@dataclass
class EpisodeRecorder:
    """The sensor streams and logs of the current episode (cleared by every ``reset``).

    ``stamps`` holds the time of every head-camera capture, also when nothing is rendered
    (``render=False``); ``rgb``/``depth``/``arm_rgb`` the rendered frames. ``proprio``,
    ``actions`` and ``step_times`` hold one row per control step. ``audio``/``audio_events`` are
    set when the episode ends with the microphone on. ``stages`` is the expert's log of
    (start time, stage, phase), appended as the stages start.
    """

    frame_shape: tuple[int, int]
    rgb: list[np.ndarray] = field(default_factory=list)
    depth: list[np.ndarray] = field(default_factory=list)
    arm_rgb: list[np.ndarray] = field(default_factory=list)
    stamps: list[float] = field(default_factory=list)
    proprio: list[np.ndarray] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    step_times: list[float] = field(default_factory=list)
    stages: list[tuple[float, str, str]] = field(default_factory=list)
    audio: np.ndarray | None = None
    audio_events: list[dict] = field(default_factory=list)

    def clear(self, stages: list[tuple[float, str, str]]) -> None:
        """Start a new episode whose expert logs its stages into ``stages``."""
        self.rgb, self.depth, self.arm_rgb, self.stamps = [], [], [], []
        self.proprio, self.actions, self.step_times = [], [], []
        self.stages = stages
        self.audio, self.audio_events = None, []

    def step(self, t: float, action: np.ndarray, proprio: np.ndarray) -> None:
        """One control step: the commanded action and the joint state after it."""
        self.actions.append(action.copy())
        self.proprio.append(proprio)
        self.step_times.append(t)

    def arrays(self) -> dict:
        """The recording as arrays, keyed by :class:`fino_sim.episode.Episode` field names.

        The frame lists then hold views into the returned frame arrays instead of their own copies
        (:func:`_stack_in_place`), so that the frames are in memory once, not twice, until the next reset.
        """
        h, w = self.frame_shape
        rgb = _stack_in_place(self.rgb) if self.rgb else np.zeros((0, h, w, 3), np.uint8)
        depth = _stack_in_place(self.depth) if self.depth else np.zeros((0, h, w), np.uint16)
        stamps = self.stamps[: len(rgb)] if self.rgb else self.stamps
        return {
            "rgb": rgb, "depth": depth, "timestamps": np.asarray(stamps, float),
            "proprio": np.asarray(self.proprio, np.float32), "actions": np.asarray(self.actions, np.float32),
            "arm_rgb": _stack_in_place(self.arm_rgb) if self.arm_rgb else None,
            "audio": self.audio, "audio_events": list(self.audio_events),
            "step_times": np.asarray(self.step_times, float),
        }

    def phases(self, end: float) -> dict[str, tuple[float, float]]:
        """Phase name -> (start, end) seconds from the expert's stages; the last phase runs to ``end``."""
        return phase_spans(self.stages, end)


def _stack_in_place(frames: list[np.ndarray]) -> np.ndarray:
    """``np.stack(frames)``, filled frame by frame while each list entry is swapped for its view into the
    result: every frame's own copy is freed as soon as it is copied, so the frames never take twice their
    memory (~63 MB for a Baxter pour's 224x224 RGB-D), and the list still reads the same values."""
    first = frames[0]
    out = np.empty((len(frames), *first.shape), dtype=first.dtype)
    for i, frame in enumerate(frames):
        if frame.shape != first.shape or frame.dtype != first.dtype:
            raise ValueError(f"frame {i} is {frame.dtype} {frame.shape}, frame 0 is {first.dtype} {first.shape}: "
                             "every frame of a stream must have the same shape and dtype")
        out[i] = frame
        frames[i] = out[i]
    return out
