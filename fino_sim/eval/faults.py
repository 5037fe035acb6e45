"""Sensor faults: transformations of an observation, with stated parameters.

A fault changes the data, never the call: a detector still receives every modality, with the same
shapes and dtypes, so a model built for rgb+depth+audio is called exactly as on clean data.

* ``audio_off``: the waveform is silent (all zeros, same length), a microphone that is unplugged.
* ``depth_off``: every depth pixel is 0 ("no reading", the layout's convention), a dead depth sensor.
* ``occlude``: a black box (RGB 0, depth 0) of ``occlude_fraction`` of the frame's width and height, at
  one random position per episode (the same on every frame), something parked in front of the camera.
* ``noise``: independent Gaussian noise on every RGB value (``noise_rgb_sigma`` 8-bit levels), depth
  pixel (``noise_depth_mm`` mm, readings only: 0 stays 0) and audio sample (``noise_audio_sigma`` of full
  scale, -40 dBFS RMS at 0.01: ~16 dB over the simulated room's median -56 dBFS background and 10-17 dB
  under a drop's -30..-23 dBFS over 300 ms), clipped to each dtype's range.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["FAULTS", "FaultConfig", "apply_fault", "parse_faults"]

FAULTS = ("audio_off", "depth_off", "occlude", "noise")


@dataclass(frozen=True)
class FaultConfig:
    """The faults' parameters (see the module docstring)."""

    occlude_fraction: float = 0.5  # box side as a share of the frame side: a quarter of the area
    noise_rgb_sigma: float = 20.0  # 8-bit levels
    noise_depth_mm: float = 30.0  # mm, on readings of about 1 m (the table)
    noise_audio_sigma: float = 0.01  # full scale (-40 dBFS RMS)

    def __post_init__(self):
        if not (0.0 < self.occlude_fraction <= 1.0):
            raise ValueError(f"occlude_fraction must be in (0, 1], got {self.occlude_fraction!r}")
        for name in ("noise_rgb_sigma", "noise_depth_mm", "noise_audio_sigma"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")

    def to_dict(self) -> dict:
        return asdict(self)


def parse_faults(value) -> tuple[str, ...]:
    """``"audio_off,noise"`` / ``"all"`` / ``"none"`` (or a sequence) -> fault names, validated, in FAULTS order."""
    if value is None:
        return ()
    names = [v.strip() for v in value.split(",")] if isinstance(value, str) else [str(v).strip() for v in value]
    names = [n for n in names if n]
    if names in (["none"], []):
        return ()
    if names == ["all"]:
        return FAULTS
    for n in names:
        if n not in FAULTS:
            raise ValueError(f"unknown sensor fault {n!r}; valid faults: {', '.join(FAULTS)}, 'all' or 'none'")
    return tuple(f for f in FAULTS if f in names)


def apply_fault(obs, name: str, rng: np.random.Generator, config: FaultConfig = FaultConfig()):
    """The observation ``obs`` with fault ``name``; ``rng`` draws the box position and the noise."""
    if name == "audio_off":
        return obs.replace(audio=None if obs.audio is None else np.zeros_like(obs.audio))
    if name == "depth_off":
        return obs.replace(depth=np.zeros_like(obs.depth))
    if name == "occlude":
        _, h, w = obs.depth.shape
        bh, bw = max(1, round(config.occlude_fraction * h)), max(1, round(config.occlude_fraction * w))
        top, left = int(rng.integers(0, h - bh + 1)), int(rng.integers(0, w - bw + 1))
        rgb, depth = np.array(obs.rgb), np.array(obs.depth)
        rgb[:, top : top + bh, left : left + bw] = 0
        depth[:, top : top + bh, left : left + bw] = 0
        return obs.replace(rgb=rgb, depth=depth)
    if name == "noise":
        rgb = np.clip(obs.rgb + rng.normal(0.0, config.noise_rgb_sigma, obs.rgb.shape), 0, 255)
        d = obs.depth.astype(np.float64)
        noisy = np.where(d > 0, np.clip(d + rng.normal(0.0, config.noise_depth_mm, d.shape), 1, 65535), 0)
        audio = None
        if obs.audio is not None:
            audio = np.clip(obs.audio + rng.normal(0.0, config.noise_audio_sigma, obs.audio.shape), -1.0, 1.0).astype(
                np.float32
            )
        return obs.replace(rgb=np.rint(rgb).astype(np.uint8), depth=np.rint(noisy).astype(np.uint16), audio=audio)
    raise ValueError(f"unknown sensor fault {name!r}; valid faults: {', '.join(FAULTS)}")
