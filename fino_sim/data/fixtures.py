"""Small on-disk datasets in the FAILURE layout, for tests, and the reference FINO-Net reading logic.

``make_real_fixture`` mimics the real FAILURE dataset's quirks: 640x480 frames, ``name,label`` annotation
files without ``start`` (one ending with a blank line, one without a final newline), ROS-epoch
timestamps, frames occluded by the arm (mean depth <= 500 mm), and one annotated bag without a WAV.
``make_generated_like_fixture`` mimics a ``fino-sim generate`` output: 224x224 frames (or 640x480),
``name,label,start`` with ``<bag>_<seed>`` names (or plain bag numbers), ``episodes.jsonl`` with recorded
phases (one episode without them, one twin link) and ``dataset.json``.

Every frame encodes its index in the red channel of the crop's top-left pixel (value ``10 * index``), and
the area outside the 640x480 crop box is pure blue, so tests can see which frames were drawn and what was
cropped.

:func:`reference_walk` and :func:`reference_inputs` do what the reference training code does with a
dataset, step by step, with its libraries (pandas, PIL, scipy, librosa; keras' ``pad_sequences`` and
torchvision's ``ToTensor`` in numpy, as neither is installed here).
"""
from __future__ import annotations

import glob
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from ..config import CROP_BOX
from . import layout as L

OUTSIDE_CROP = (0, 0, 255)      # colour of the 640x480 frame outside the crop box
TABLE = (225, 225, 220)
OCCLUDED_MM = 300               # mean depth of an arm-occluded frame (<= 500: dropped by the filter)
TABLE_MM = 1000


@dataclass
class FixtureEpisode:
    task: str
    bag: str
    label: int
    n_frames: int
    has_audio: bool = True
    start: Optional[float] = None
    occluded: tuple[int, ...] = ()          # frame indices whose mean depth is OCCLUDED_MM
    phases: Optional[dict[str, tuple[float, float]]] = None
    twin_of: Optional[str] = None
    name: Optional[str] = None               # the annotation name ("3" or "3_2"); None: the bag number


@dataclass
class Fixture:
    root: Path
    kind: str                                # "real" or "generated"
    episodes: list[FixtureEpisode] = field(default_factory=list)

    def episode(self, task: str, bag: str) -> FixtureEpisode:
        return next(e for e in self.episodes if e.task == task and e.bag == str(bag))


def _write_png(path: Path, rgb: np.ndarray) -> None:
    from PIL import Image

    Image.fromarray(rgb).save(path, compress_level=1)


def _frame(index: int, width: int, height: int, box) -> np.ndarray:
    left, top, right, bottom = box if box is not None else (0, 0, width, height)
    # filled a row at a time: numpy broadcasts a colour over H x W x 3 pixel by pixel (4.6 ms a 640x480 frame,
    # against 0.12 ms)
    outside = np.tile(np.array(OUTSIDE_CROP if box is not None else TABLE, np.uint8), (width, 1))
    inside = outside.copy()
    inside[left:right] = TABLE
    img = np.empty((height, width, 3), np.uint8)
    img[:] = outside
    img[top:bottom] = inside
    x = left + 20 + 4 * index                       # a red "object" that moves with the frame index
    img[top + 60:top + 90, x:x + 30] = (200, 40, 40)
    img[top, left] = (10 * index, 0, 0)
    return img


def _depth(width: int, height: int, occluded: bool) -> np.ndarray:
    base = OCCLUDED_MM if occluded else TABLE_MM
    ramp = np.arange(width, dtype=np.int64) // 16   # a gentle slope, so the per-frame max scaling shows
    return np.broadcast_to(base + ramp, (height, width)).astype(np.uint16)


def _audio(seconds: float, rng: np.random.Generator) -> np.ndarray:
    t = np.arange(int(seconds * L.SAMPLE_RATE)) / L.SAMPLE_RATE
    x = 2000 * np.sin(2 * np.pi * 440 * t) + 300 * rng.standard_normal(len(t))
    return np.clip(x, -32768, 32767).astype(np.int16)


def _write_bag(root: Path, ep: FixtureEpisode, width: int, height: int, times: np.ndarray,
               rng: np.random.Generator, audio_s: float) -> None:
    import soundfile as sf
    import tifffile

    box = CROP_BOX if (width, height) == (640, 480) else None
    rgb_dir, depth_dir = L.rgb_dir(root, ep.task, ep.bag), L.depth_dir(root, ep.task, ep.bag)
    rgb_dir.mkdir(parents=True)
    depth_dir.mkdir(parents=True)
    for i, t in enumerate(times):
        name = L.frame_name(i)
        _write_png(rgb_dir / f"{name}{L.RGB_EXT}", _frame(i, width, height, box))
        (rgb_dir / f"{name}{L.STAMP_EXT}").write_text(f"{t:.6f}\n")
        depth = _depth(width, height, i in ep.occluded)
        tifffile.imwrite(depth_dir / f"{name}{L.DEPTH_EXT}", depth, compression="zlib")
    if ep.has_audio:
        path = L.audio_path(root, ep.task, ep.bag)
        path.parent.mkdir(parents=True, exist_ok=True)
        sf.write(str(path), _audio(audio_s, rng), L.SAMPLE_RATE, subtype="PCM_16")


def make_real_fixture(root, n_frames: int = 18, audio_s: float = 1.0, seed: int = 0) -> Fixture:
    """A FAILURE-like dataset: push 3 bags, pour 3 bags (pour/12 has no WAV), 640x480 frames.

    The middle third of each bag's frames are occluded (mean depth 300 mm).
    """
    root = Path(root)
    rng = np.random.default_rng(seed)
    occluded = tuple(range(n_frames // 3, 2 * n_frames // 3))
    fx = Fixture(root=root, kind="real")
    plan = {"push": [("3", 1), ("4", 0), ("7", 1)], "pour": [("10", 0), ("11", 1), ("12", 1)]}
    for task, bags in plan.items():
        for bag, label in bags:
            ep = FixtureEpisode(task, bag, label, n_frames, has_audio=(task, bag) != ("pour", "12"), occluded=occluded)
            times = 1571234567.25 + 0.1 * np.arange(n_frames)      # ROS epoch seconds
            _write_bag(root, ep, 640, 480, times, rng, audio_s)
            fx.episodes.append(ep)
        rows = "".join(f"{b},{lab}\n" for b, lab in bags)
        # as released: push ends with a blank line, pour has no final newline
        text = "name,label\n" + rows + ("\n" if task == "push" else "")
        L.annotation_path(root, task).write_text(text if task == "push" else text.rstrip("\n"))
    return fx


def make_generated_like_fixture(root, n_frames: int = 16, fps: float = 10.0, audio_s: float = 1.0,
                                seed: int = 0, names: str = "suffixed", size: int = 224) -> Fixture:
    """A generate-like dataset: place and put_on, 4 bags each, phases recorded.

    ``size``: 224 (224x224 frames, the table crop) or 640 (640x480 frames, blue outside the crop box).
    ``names``: "suffixed" (``<bag>_<seed>``, as ``fino-sim generate`` writes them; the seed is the
    episode's line number in episodes.jsonl) or "plain" (bag numbers).
    Phases: approach = frames 0-5, manipulate 6-12, retreat 13-15 (not the equal thirds). Frames 1-2 are
    occluded (they are in the approach phase, which the recorded phases keep). put_on/3 has no phases in
    episodes.jsonl (the reader falls back to the depth filter); put_on/4 is the twin of put_on/2.
    """
    if names not in ("suffixed", "plain"):
        raise ValueError(f"names must be 'suffixed' or 'plain', got {names!r}")
    if size not in (224, 640):
        raise ValueError(f"size must be 224 or 640, got {size!r}")
    width, height = (640, 480) if size == 640 else (224, 224)
    root = Path(root)
    rng = np.random.default_rng(seed)
    dt = 1.0 / fps
    times = dt * np.arange(n_frames)
    a_end, r_start = 5, n_frames - 3
    phases = {"approach": (0.0, round(a_end * dt, 6)),
              "manipulate": (round((a_end + 1) * dt, 6), round((r_start - 1) * dt, 6)),
              "retreat": (round(r_start * dt, 6), round((n_frames - 1) * dt, 6))}
    fx = Fixture(root=root, kind="generated")
    plan = {"place": [("1", 1), ("2", 0), ("3", 1), ("4", 0)], "put_on": [("1", 0), ("2", 1), ("3", 1), ("4", 0)]}
    lines = []
    for task, bags in plan.items():
        rows = ["name,label,start"]
        for bag, label in bags:
            start = round(0.8 * times[-1], 6) if label else -1.0
            ep_seed = len(lines)
            name = f"{bag}_{ep_seed}" if names == "suffixed" else bag
            ep = FixtureEpisode(task, bag, label, n_frames, start=start, occluded=(1, 2),
                                phases=None if (task, bag) == ("put_on", "3") else dict(phases),
                                twin_of="2" if (task, bag) == ("put_on", "4") else None, name=name)
            _write_bag(root, ep, width, height, times, rng, audio_s)
            fx.episodes.append(ep)
            rows.append(f"{name},{label},{start}")
            line = {"task": task, "bag": int(bag), "seed": ep_seed, "label": label,
                    "failure_types": ["drop"] if label else [], "onset": start if label else None}
            if ep.phases is not None:
                line["phases"] = {k: list(v) for k, v in ep.phases.items()}
            if ep.twin_of is not None:
                line["twin_of"] = int(ep.twin_of)
            lines.append(json.dumps(line))
        L.annotation_path(root, task).write_text("\n".join(rows) + "\n")
    (root / L.EPISODES_FILE).write_text("\n".join(lines) + "\n")
    counts = {t: {str(k): sum(1 for _, lab in b if lab == k) for k in (0, 1)} for t, b in plan.items()}
    info = {"schema_version": L.SCHEMA_VERSION, "generator": "fino_sim.data.fixtures",
            "config": {"size": size, "fps": fps}, "counts": counts}
    (root / L.DATASET_FILE).write_text(json.dumps(info, indent=1))
    return fx


# ---- the reference reading logic ---------------------------------------------------------------

#: The reference code's fixed crop (left, top, right, bottom), spelled out here rather than taken from
#: :data:`fino_sim.config.CROP_BOX`, so the check tests that constant too.
REFERENCE_BOX = (220, 160, 444, 384)
REFERENCE_WINDOWS = 3500


def reference_walk(root) -> list[dict]:
    """Find a dataset's episodes as the reference FINO-Net training code does; one dict per episode.

    For each ``imgs_awb/<action>/``: ``pandas.read_csv(annotation.txt)``, the bag number of each row
    ``int(name.str.split("_")[0])`` (plain integer names make pandas read an integer column, and ``.str``
    raises AttributeError), its ``label`` and ``start`` (KeyError on the released files, which have no
    ``start``). Then each bag folder, looked up by ``int(folder)``: the sorted ``*.png`` zipped with the
    sorted ``*.txt``, each frame's depth ``.tiff`` by base name in ``depth_imgs/<action>/<folder>/``, and
    ``audio/<action>/<folder>.wav``. A folder without a row is listed in the episode-less entry
    ``{"action", "bag", "unlabelled": True}``. Paths are spelled out here (not taken from
    :mod:`fino_sim.data.layout`), so the check tests the layout module.

    Each episode also records ``frame_size`` (width, height of its first PNG) and ``crop_padding``, the
    share of the fixed crop that lies outside such a frame (0.0 at 640x480, 0.995 at 224x224).
    """
    import pandas as pd
    from PIL import Image

    root = str(root)
    found = []
    img_root = os.path.join(root, "imgs_awb")
    for action in sorted(os.listdir(img_root)):
        action_dir = os.path.join(img_root, action)
        if not os.path.isdir(action_dir):
            continue
        df = pd.read_csv(os.path.join(action_dir, "annotation.txt"))
        numbers = [int(parts[0]) for parts in df["name"].str.split("_")]
        labels, starts = df["label"], df["start"]
        rows = {n: i for i, n in enumerate(numbers)}
        folders = [f for f in os.listdir(action_dir) if os.path.isdir(os.path.join(action_dir, f))]
        for folder in sorted(folders, key=int):
            i = rows.get(int(folder))
            if i is None:
                found.append({"action": action, "bag": folder, "unlabelled": True})
                continue
            bag_dir = os.path.join(action_dir, folder)
            pngs = sorted(glob.glob(os.path.join(bag_dir, "*.png")))
            txts = sorted(glob.glob(os.path.join(bag_dir, "*.txt")))
            frames = []
            for png, txt in zip(pngs, txts, strict=False):      # zip, as the reference: stops at the shorter list
                base = os.path.splitext(os.path.basename(png))[0]
                with open(txt) as t:
                    stamp = float(t.read())
                frames.append({"rgb": png, "stamp_file": txt, "stamp": stamp,
                               "depth": os.path.join(root, "depth_imgs", action, folder, base + ".tiff")})
            size = None
            if pngs:
                with Image.open(pngs[0]) as im:
                    size = im.size
            found.append({"action": action, "bag": folder, "name": str(df["name"][i]), "label": int(labels[i]),
                          "start": float(starts[i]), "n_png": len(pngs), "n_txt": len(txts), "frames": frames,
                          "wav": os.path.join(root, "audio", action, folder + ".wav"), "frame_size": size,
                          "crop_padding": None if size is None else _outside_share(size, REFERENCE_BOX)})
    return found


def _outside_share(size: tuple[int, int], box: tuple[int, int, int, int]) -> float:
    width, height = size
    left, top, right, bottom = box
    inside = max(0, min(right, width) - max(left, 0)) * max(0, min(bottom, height) - max(top, 0))
    return 1.0 - inside / ((right - left) * (bottom - top))


def _to_tensor(img) -> np.ndarray:
    """torchvision's ``ToTensor`` on a uint8 PIL image: C x H x W float32, divided by 255."""
    a = np.array(img, dtype=np.uint8)
    if a.ndim == 2:
        a = a[:, :, None]
    return np.ascontiguousarray(a.transpose(2, 0, 1)).astype(np.float32) / np.float32(255.0)


def reference_inputs(episode: dict, frames) -> dict[str, np.ndarray]:
    """What the reference code feeds its network for these frame indices of one :func:`reference_walk` episode.

    ``rgb``: T x 3 x 224 x 224, ``ToTensor(Image.open(png).crop(box))``. ``depth``: T x 1 x 224 x 224,
    ``d = np.array(Image.open(tiff))``, ``np.uint8(d / d.max() * 255)``, then the same crop and
    ``ToTensor``. ``audio``: 3500 x 20 int32: ``scipy.io.wavfile.read`` (first channel when there are
    several), ``librosa.feature.mfcc(y=y.astype(np.float32), sr=sr)`` transposed to windows x 20 and
    ``pad_sequences([m], maxlen=3500)`` with keras' defaults (front padding, front truncation, int32).
    PIL pads a crop that lies outside the frame with zeros.
    """
    import librosa
    import scipy.io.wavfile
    from PIL import Image

    from .preprocess import pad_sequences

    rgb, depth = [], []
    for j in frames:
        fr = episode["frames"][int(j)]
        with Image.open(fr["rgb"]) as im:
            rgb.append(_to_tensor(im.convert("RGB").crop(REFERENCE_BOX)))
        with Image.open(fr["depth"]) as im:
            d = np.array(im)
        d = np.uint8(d / d.max() * 255)
        depth.append(_to_tensor(Image.fromarray(d).crop(REFERENCE_BOX)))
    sr, y = scipy.io.wavfile.read(episode["wav"])
    if y.ndim > 1:
        y = y[:, 0]
    m = librosa.feature.mfcc(y=y.astype(np.float32), sr=sr)
    audio = pad_sequences([m.T], maxlen=REFERENCE_WINDOWS)[0]
    return {"rgb": np.stack(rgb), "depth": np.stack(depth), "audio": audio}


def check_reference_walk(root, allow_padding: bool = False) -> list[dict]:
    """Run :func:`reference_walk` and assert it finds every episode completely; returns the walk's episodes.

    Checks each bag has a row and as many PNGs as timestamps (at least one), frame and timestamp base names
    match, every depth TIFF and WAV exists, timestamps increase, and (unless ``allow_padding``) the fixed
    crop lies inside the frames; with ``episodes.jsonl``, that the walk finds exactly its episodes with the
    same labels. Raises AssertionError listing every problem.
    """
    walk = reference_walk(root)
    problems = [f"{e['action']}/{e['bag']}: bag folder without an annotation row" for e in walk if e.get("unlabelled")]
    walk = [e for e in walk if not e.get("unlabelled")]
    for ep in walk:
        key = f"{ep['action']}/{ep['bag']}"
        if ep["n_png"] == 0 or ep["n_png"] != ep["n_txt"]:
            problems.append(f"{key}: {ep['n_png']} png vs {ep['n_txt']} txt")
        for fr in ep["frames"]:
            if os.path.splitext(fr["rgb"])[0] != os.path.splitext(fr["stamp_file"])[0]:
                problems.append(f"{key}: {fr['rgb']} zipped with {fr['stamp_file']}")
            if not os.path.isfile(fr["depth"]):
                problems.append(f"{key}: no depth {fr['depth']}")
        stamps = [fr["stamp"] for fr in ep["frames"]]
        if any(b < a for a, b in zip(stamps, stamps[1:], strict=False)):
            problems.append(f"{key}: timestamps decrease in sorted frame order")
        if not os.path.isfile(ep["wav"]):
            problems.append(f"{key}: no audio {ep['wav']}")
        if not allow_padding and ep["crop_padding"]:
            w, h = ep["frame_size"]
            problems.append(f"{key}: the crop {REFERENCE_BOX} is {100 * ep['crop_padding']:.1f} % padding on its "
                            f"{w}x{h} frames (generate with --size 640)")
    jsonl = os.path.join(str(root), "episodes.jsonl")
    if os.path.exists(jsonl):
        with open(jsonl) as f:
            listed = {(str(r["task"]), str(r["bag"])): r.get("label") for r in map(json.loads, filter(str.strip, f))}
        walked = {(ep["action"], ep["bag"]): ep["label"] for ep in walk}
        for k in sorted(set(listed) - set(walked)):
            problems.append(f"{k[0]}/{k[1]}: in episodes.jsonl, not found by the walk")
        for k in sorted(set(walked) - set(listed)):
            problems.append(f"{k[0]}/{k[1]}: found by the walk, not in episodes.jsonl")
        for k in sorted(set(walked) & set(listed)):
            if listed[k] is not None and listed[k] != walked[k]:
                problems.append(f"{k[0]}/{k[1]}: label {walked[k]} in annotation.txt, {listed[k]} in episodes.jsonl")
    if not walk:
        problems.append(f"no episode found under {root}")
    assert not problems, "reference walk: " + "; ".join(problems)
    return walk
