"""FINO-Net's input preprocessing and augmentation, as pure functions on arrays.

The reference preprocessing (FINO-Net paper, Sec. III-B "Data Preprocessing", and the FAILURE README):
frames whose mean depth is at or below 500 are dropped as occluded by the arm, the rest are split into
three equal parts (approach, manipulate, retreat), 4 frames are drawn at random from the first part and 4
from the last, the 224x224 table box (220, 160, 444, 384) of the 640x480 frame is cropped, depth is scaled
to 0-255 by its maximum, and 20 librosa MFCCs (hop 512 = 32 ms at 16 kHz) are padded or clipped to 3500
windows. Augmentation (paper, Sec. III-C "Optimizer And Regularization"): brightness, contrast,
saturation and hue of all images of a sequence are changed with probability 0.2, and the sequence is
flipped with probability 0.5.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, fields
from typing import Optional

import numpy as np

from ..config import CROP_BOX
from .layout import SAMPLE_RATE


def _positive_int(name: str, value, allow_none: bool = False) -> None:
    if value is None and allow_none:
        return
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive integer{' or None' if allow_none else ''}, got {value!r}")


def _probability(name: str, value) -> None:
    if not isinstance(value, (int, float)) or not 0.0 <= float(value) <= 1.0:
        raise ValueError(f"{name} must be a probability in [0, 1], got {value!r}")


@dataclass
class PreprocessConfig:
    """How one episode becomes network input. The defaults are the reference preprocessing.

    Output scales are explicit: RGB in ``[0, rgb_max]`` (1.0: the ``ToTensor`` convention), depth in
    ``[0, depth_max]`` with each frame divided by its own maximum (255.0: "scaled to 0-255 by its
    maximum", FAILURE README). ``depth_threshold`` is in the depth files' unit (millimetres).
    """

    n_first: int = 4                              # frames drawn from the first (approach) part
    n_last: int = 4                               # frames drawn from the last (retreat) part
    depth_threshold: Optional[float] = 500.0      # mean depth <= this: occluded frame (reference: 500)
    use_recorded_phases: bool = True              # generated data: phases in episodes.jsonl replace the filter
    first_phase: str = "approach"
    last_phase: str = "retreat"
    crop_box: Optional[tuple[int, int, int, int]] = CROP_BOX   # (left, top, right, bottom)
    crop_frame_size: tuple[int, int] = (640, 480)               # (width, height) of frames that get the crop
    image_size: Optional[int] = 224               # frames of another size (after the crop) are resized; None keeps them
    rgb_max: float = 1.0
    depth_max: float = 255.0
    depth_dtypes: tuple[str, ...] = ("uint16",)   # accepted TIFF dtypes (FAILURE and fino-sim: uint16 mm)
    sample_rate: int = SAMPLE_RATE
    n_mfcc: int = 20                              # librosa default, as the reference
    n_fft: int = 2048                             # librosa default
    hop_length: int = 512                         # librosa default: 32 ms at 16 kHz
    n_windows: Optional[int] = 3500               # pad/clip to this many MFCC windows; None keeps all

    def __post_init__(self):
        for name in ("n_first", "n_last", "sample_rate", "n_mfcc", "n_fft", "hop_length"):
            _positive_int(name, getattr(self, name))
        _positive_int("image_size", self.image_size, allow_none=True)
        _positive_int("n_windows", self.n_windows, allow_none=True)
        if self.depth_threshold is not None and not np.isfinite(float(self.depth_threshold)):
            raise ValueError(f"depth_threshold must be a finite number or None, got {self.depth_threshold!r}")
        for name in ("rgb_max", "depth_max"):
            if not (isinstance(getattr(self, name), (int, float)) and getattr(self, name) > 0):
                raise ValueError(f"{name} must be a positive number, got {getattr(self, name)!r}")
        if not (isinstance(self.first_phase, str) and isinstance(self.last_phase, str) and self.first_phase and self.last_phase):
            raise ValueError(f"first_phase/last_phase must be phase names, got {self.first_phase!r}, {self.last_phase!r}")
        try:
            self.crop_frame_size = tuple(int(v) for v in self.crop_frame_size)
        except (TypeError, ValueError):
            raise ValueError(f"crop_frame_size must be (width, height), got {self.crop_frame_size!r}") from None
        if len(self.crop_frame_size) != 2 or min(self.crop_frame_size) < 1:
            raise ValueError(f"crop_frame_size must be (width, height), got {self.crop_frame_size!r}")
        if self.crop_box is not None:
            self.crop_box = tuple(int(v) for v in self.crop_box)
            left, top, right, bottom = self.crop_box if len(self.crop_box) == 4 else (0, 0, -1, -1)
            w, h = self.crop_frame_size
            if len(self.crop_box) != 4 or not (0 <= left < right <= w and 0 <= top < bottom <= h):
                raise ValueError(f"crop_box must be (left, top, right, bottom) inside a {w}x{h} frame, got {self.crop_box!r}")
        try:
            self.depth_dtypes = tuple(str(np.dtype(d)) for d in self.depth_dtypes)
        except TypeError:
            raise ValueError(f"depth_dtypes must name numpy dtypes, got {self.depth_dtypes!r}") from None
        if not self.depth_dtypes:
            raise ValueError("depth_dtypes must name at least one dtype")

    @classmethod
    def reference(cls) -> "PreprocessConfig":
        """The paper's reference preprocessing (the defaults)."""
        return cls()

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass
class AugmentConfig:
    """Training augmentation, one draw per sequence so every frame of a sample changes alike.

    Probabilities are the paper's (0.2 colour, 0.5 flip). The paper gives no jitter magnitudes; the
    ranges below are torchvision ``ColorJitter``-style factors (brightness 1 +- 0.4, ...), an assumption.
    The paper says "flipped vertically"; the reference code's axis is not stated here, so ``flip`` is
    configurable ("horizontal": left-right, the default; "vertical": up-down).
    """

    jitter_p: float = 0.2
    brightness: float = 0.4
    contrast: float = 0.4
    saturation: float = 0.4
    hue: float = 0.1
    flip_p: float = 0.5
    flip: str = "horizontal"

    def __post_init__(self):
        _probability("jitter_p", self.jitter_p)
        _probability("flip_p", self.flip_p)
        for name in ("brightness", "contrast", "saturation"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v < 1.0):
                raise ValueError(f"{name} must be in [0, 1) (factor range 1 +- {name}), got {v!r}")
        if not (isinstance(self.hue, (int, float)) and 0.0 <= self.hue <= 0.5):
            raise ValueError(f"hue must be in [0, 0.5] (fraction of the colour wheel), got {self.hue!r}")
        if self.flip not in ("horizontal", "vertical"):
            raise ValueError(f"flip must be 'horizontal' or 'vertical', got {self.flip!r}")

    @classmethod
    def paper(cls) -> "AugmentConfig":
        return cls()


# ---- frame selection ---------------------------------------------------------------------------

def visible_frames(mean_depth: np.ndarray, threshold: Optional[float]) -> np.ndarray:
    """Indices of the frames kept by the occlusion filter (mean depth strictly above the threshold)."""
    idx = np.arange(len(mean_depth))
    return idx if threshold is None else idx[np.asarray(mean_depth) > threshold]


def three_parts(indices: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split frame indices into three equal parts (approach, manipulate, retreat)."""
    first, middle, last = np.array_split(np.asarray(indices), 3)
    return first, middle, last


def frames_in(timestamps: np.ndarray, interval) -> np.ndarray:
    """Indices of the frames whose timestamp lies in the closed interval [start, end]."""
    t = np.asarray(timestamps)
    return np.flatnonzero((t >= interval[0]) & (t <= interval[1]))


def draw(indices: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` frames drawn at random, in time order; with replacement only when fewer than ``n`` exist."""
    indices = np.asarray(indices)
    if len(indices) == 0:
        raise ValueError("cannot draw frames from an empty part")
    chosen = rng.choice(indices, size=n, replace=len(indices) < n)
    return np.sort(chosen)


# ---- images ------------------------------------------------------------------------------------

def crop_box_for(width: int, height: int, cfg: PreprocessConfig) -> Optional[tuple[int, int, int, int]]:
    """The crop for a frame of this size: the table box for 640x480 frames, none otherwise."""
    if cfg.crop_box is not None and (width, height) == cfg.crop_frame_size:
        return cfg.crop_box
    return None


def crop(image: np.ndarray, box: Optional[tuple[int, int, int, int]]) -> np.ndarray:
    """Crop an H x W [x C] image to (left, top, right, bottom)."""
    if box is None:
        return image
    left, top, right, bottom = box
    return image[top:bottom, left:right]


def resize(image: np.ndarray, size: int, nearest: bool) -> np.ndarray:
    """Square resize with PIL: bilinear for colour, nearest for depth (no invented depth values)."""
    from PIL import Image

    if image.shape[0] == size and image.shape[1] == size:
        return image
    if image.ndim == 2:
        out = Image.fromarray(image.astype(np.float32), mode="F").resize((size, size), Image.NEAREST if nearest else Image.BILINEAR)
        return np.asarray(out, dtype=np.float32)
    out = Image.fromarray(image).resize((size, size), Image.NEAREST if nearest else Image.BILINEAR)
    return np.asarray(out)


def scale_depth(depth: np.ndarray, depth_max: float) -> np.ndarray:
    """T x H x W depth -> float32, each frame divided by its own maximum and times ``depth_max``."""
    d = depth.astype(np.float32)
    peak = d.reshape(len(d), -1).max(axis=1)
    peak = np.where(peak > 0, peak, 1.0).astype(np.float32)   # an all-zero frame stays zero
    return d / peak[:, None, None] * np.float32(depth_max)


# ---- audio -------------------------------------------------------------------------------------

def mfcc(samples: np.ndarray, cfg: PreprocessConfig) -> np.ndarray:
    """n_mfcc x windows float32 MFCCs of int16 samples, exactly the reference call.

    Reference: ``librosa.feature.mfcc(y=int16.astype(np.float32), sr=16000)`` (no amplitude
    normalisation, librosa defaults), then padded with zeros or clipped to ``n_windows``.
    """
    import librosa

    y = np.asarray(samples).astype(np.float32)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="n_fft=.*is too large")   # clips shorter than n_fft
        m = librosa.feature.mfcc(y=y, sr=cfg.sample_rate, n_mfcc=cfg.n_mfcc, n_fft=cfg.n_fft, hop_length=cfg.hop_length)
    return pad_or_clip(m.astype(np.float32), cfg.n_windows)


def pad_or_clip(features: np.ndarray, n_windows: Optional[int]) -> np.ndarray:
    """Zero-pad or clip the last axis to ``n_windows`` (None: unchanged)."""
    if n_windows is None:
        return features
    n = features.shape[-1]
    if n >= n_windows:
        return features[..., :n_windows]
    pad = [(0, 0)] * (features.ndim - 1) + [(0, n_windows - n)]
    return np.pad(features, pad)


# ---- augmentation ------------------------------------------------------------------------------

@dataclass(frozen=True)
class AugmentDraw:
    """The random choices for one sample (None: that transform is not applied)."""

    jitter: Optional[tuple[float, float, float, float]]   # brightness, contrast, saturation factors; hue shift
    flip: bool


def draw_augment(cfg: AugmentConfig, rng: np.random.Generator) -> AugmentDraw:
    """Every random number of one sample's augmentation, always drawn in the same order."""
    u_jitter, u_flip = rng.random(2)
    factors = rng.uniform(-1.0, 1.0, size=4)
    jitter = None
    if u_jitter < cfg.jitter_p:
        jitter = (1 + cfg.brightness * factors[0], 1 + cfg.contrast * factors[1],
                  1 + cfg.saturation * factors[2], cfg.hue * factors[3])
    return AugmentDraw(jitter=jitter, flip=bool(u_flip < cfg.flip_p))


def _gray(rgb: np.ndarray) -> np.ndarray:
    # ITU-R 601 luma weights, as torchvision's rgb_to_grayscale
    return rgb[..., 0] * 0.299 + rgb[..., 1] * 0.587 + rgb[..., 2] * 0.114


def color_jitter(rgb: np.ndarray, jitter: tuple[float, float, float, float]) -> np.ndarray:
    """T x H x W x 3 float RGB in [0, 1]: brightness, contrast, saturation, hue, in that order."""
    from matplotlib.colors import hsv_to_rgb, rgb_to_hsv

    brightness, contrast, saturation, hue = jitter
    x = np.clip(rgb * brightness, 0, 1)
    mean = _gray(x).reshape(len(x), -1).mean(axis=1)[:, None, None, None]
    x = np.clip(contrast * x + (1 - contrast) * mean, 0, 1)
    x = np.clip(saturation * x + (1 - saturation) * _gray(x)[..., None], 0, 1)
    if hue != 0:
        hsv = rgb_to_hsv(x)
        hsv[..., 0] = (hsv[..., 0] + hue) % 1.0
        x = hsv_to_rgb(hsv)
    return x.astype(np.float32)


def flip(frames: np.ndarray, axis: str) -> np.ndarray:
    """Flip T x H x W [x C] frames left-right ("horizontal") or up-down ("vertical")."""
    return np.ascontiguousarray(frames[:, :, ::-1] if axis == "horizontal" else frames[:, ::-1])
