"""``fino-sim show``: look at episodes on disk (an animated GIF, the audio plot, a contact sheet).

Reads the FAILURE layout directly (frames, depth, wav, and the meta json when there is one),
so it works on real FAILURE bags too: the label then comes from the annotation files
(:func:`fino_sim.data.annotations.find_annotation_files`: ``imgs_awb/<action>/annotation.txt`` or the
released ``<action>_annotation.txt`` in the dataset folder), and there are no phases.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Optional

import numpy as np

from . import layout
from .annotations import bag_of, find_annotation_files, lookup, parse_annotation

if TYPE_CHECKING:
    from PIL import Image

_RED, _GREEN, _WHITE, _GREY = (230, 60, 50), (60, 200, 90), (240, 240, 240), (160, 160, 160)
_BANNER = 34          # px of text above the frames
_PANEL = 224          # px: frames are scaled to about this width for viewing


def _font(size: int = 12):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # pragma: no cover - Pillow < 10.1
        return ImageFont.load_default()


def parse_bag(bag: str) -> tuple[str, int]:
    """``"pour/12"`` (or an annotation name, ``"pour/12_345"``) -> ("pour", 12)."""
    parts = str(bag).strip("/").split("/")
    number = bag_of(parts[1]) if len(parts) == 2 else None
    if len(parts) != 2 or parts[0] not in layout.ACTIONS or number is None:
        raise ValueError(f"bag must be '<action>/<number>' with action in {', '.join(layout.ACTIONS)}, got {bag!r}")
    return parts[0], int(number)


def _annotation_label(root: Path, action: str, bag: int) -> tuple[Optional[int], Optional[float]]:
    row = lookup(root, action, bag)
    if row is None:
        return None, None
    return row.label, (row.start if row.start is not None and row.start >= 0 else None)


def load_bag(root, action: str, bag: int) -> dict:
    """Frames, depth, timestamps, audio and meta of one bag, read from disk."""
    import tifffile
    from PIL import Image

    root = Path(root)
    rgb_paths = sorted(layout.rgb_dir(root, action, bag).glob(f"*{layout.RGB_EXT}"))
    if not rgb_paths:
        raise FileNotFoundError(f"no frames in {layout.rgb_dir(root, action, bag)}")
    rgb = [np.asarray(Image.open(p).convert("RGB")) for p in rgb_paths]
    depth = []
    for p in rgb_paths:
        dp = layout.depth_dir(root, action, bag) / f"{p.stem}{layout.DEPTH_EXT}"
        depth.append(tifffile.imread(dp) if dp.is_file() else None)
    stamps = []
    for i, p in enumerate(rgb_paths):
        tp = p.with_suffix(layout.STAMP_EXT)
        stamps.append(float(tp.read_text().split()[0]) if tp.is_file() else float(i))
    meta_file = layout.meta_path(root, action, bag)
    meta = json.loads(meta_file.read_text()) if meta_file.is_file() else None
    if meta is not None:
        label, onset = meta["label"], meta["onset"]
    else:
        label, onset = _annotation_label(root, action, bag)
    audio, sr = None, layout.SAMPLE_RATE
    wav = layout.audio_path(root, action, bag)
    if wav.is_file():
        import soundfile

        audio, sr = soundfile.read(wav, dtype="float32", always_2d=False)
    return {"action": action, "bag": bag, "rgb": rgb, "depth": depth, "timestamps": np.asarray(stamps),
            "meta": meta, "label": label, "onset": onset, "audio": audio, "sample_rate": sr}


def colorize_depth(depth: Optional[np.ndarray], lo: float, hi: float, shape) -> np.ndarray:
    """uint16 mm -> RGB with the turbo colour map (near = red); 0 (no reading) is black."""
    from matplotlib import colormaps

    if depth is None:
        return np.zeros((*shape[:2], 3), np.uint8)
    d = depth.astype(np.float32)
    x = np.clip((d - lo) / max(hi - lo, 1.0), 0, 1)
    img = (colormaps["turbo"](1.0 - x)[..., :3] * 255).astype(np.uint8)
    img[depth == 0] = 0
    return img


def _depth_range(depths) -> tuple[float, float]:
    valid = np.concatenate([d[d > 0].ravel() for d in depths if d is not None] or [np.zeros(1)])
    return (float(np.percentile(valid, 1)), float(np.percentile(valid, 99))) if valid.size else (0.0, 1.0)


def _scale(img: np.ndarray, width: int) -> "Image.Image":
    from PIL import Image

    pil = Image.fromarray(img)
    h, w = img.shape[:2]
    resample = Image.NEAREST if width > w else Image.BILINEAR
    return pil.resize((width, max(1, round(h * width / w))), resample)


def _phase_at(phases: dict, t: float) -> str:
    for name, (a, b) in (phases or {}).items():
        if a <= t <= b:
            return name
    return "-"


def _label_text(label: Optional[int], meta: Optional[dict]) -> tuple[str, tuple]:
    if label is None:
        return "unlabelled", _GREY
    if label == 1:
        types = ", ".join(meta["failure_types"]) if meta and meta.get("failure_types") else ""
        return f"FAILURE {types}".strip(), _RED
    return ("success (near miss)" if meta and meta.get("near_miss") else "success"), _GREEN


def _intent_text(meta: Optional[dict]) -> str:
    if meta is None or meta.get("source") == "annotation":
        return "label from the annotation file"
    twin = (meta or {}).get("twin")
    if twin and twin.get("clean") == meta.get("bag"):
        return f"no injection: clean twin of bag {twin['injected']}"
    if not meta or not meta.get("injection"):
        return "no injection"
    inj = meta["injection"]
    mag = inj.get("magnitude") or inj  # run_episode records param/unit/value flat in the injection
    return f"injected {inj['mode']} sev {inj['severity']:.2f} ({mag.get('value')} {mag.get('unit', '')})"


def _gif_frame(ep, i, scaled_w, depth_range) -> "Image.Image":
    from PIL import Image, ImageDraw

    rgb = _scale(ep["rgb"][i], scaled_w)
    depth = _scale(colorize_depth(ep["depth"][i], *depth_range, ep["rgb"][i].shape), scaled_w)
    canvas = Image.new("RGB", (2 * scaled_w, rgb.height + _BANNER), (20, 20, 20))
    canvas.paste(rgb, (0, _BANNER))
    canvas.paste(depth, (scaled_w, _BANNER))
    draw, font = ImageDraw.Draw(canvas), _font(12)
    text, colour = _label_text(ep["label"], ep["meta"])
    name = f"{ep['action']}/{ep['bag']}   "
    draw.text((4, 2), name, fill=_WHITE, font=font)
    x = 4 + draw.textlength(name, font=font)
    draw.text((x, 2), text, fill=colour, font=font)
    draw.text((x + draw.textlength(text + "   ", font=font), 2), _intent_text(ep["meta"]), fill=_GREY, font=font)
    t = float(ep["timestamps"][i])
    phase = _phase_at((ep["meta"] or {}).get("phases"), t)
    after = ep["onset"] is not None and t >= ep["onset"]
    draw.text((4, 18), f"t={t:5.2f}s  {phase}", fill=_WHITE, font=font)
    if after:
        draw.text((scaled_w + 4, 18), f"after onset {ep['onset']:.2f}s", fill=_RED, font=font)
    else:
        draw.text((scaled_w + 4, 18), "depth", fill=_GREY, font=font)
    return canvas


def show_episode(root, bag: str = "pour/12", out_dir="show", max_frames: int = 150) -> dict:
    """Write ``<out_dir>/<action>_<bag>.gif`` (RGB | depth, phase and label overlaid) and ``..._audio.png``.

    Returns {"gif": path, "audio_png": path or None}. Long episodes are subsampled to at most
    ``max_frames`` GIF frames (the GIF still plays in real time).
    """
    from PIL import Image

    action, number = parse_bag(bag)
    ep = load_bag(root, action, number)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stride = max(1, math.ceil(len(ep["rgb"]) / max_frames))
    h, w = ep["rgb"][0].shape[:2]
    scaled_w = _PANEL if w < _PANEL else min(w, 320)
    depth_range = _depth_range(ep["depth"])
    # GIF frames hold 256 colours; PIL's default (median cut) takes ~200 ms on a noisy 640-wide frame, the
    # fast octree ~3 ms
    frames = [_gif_frame(ep, i, scaled_w, depth_range).quantize(256, method=Image.Quantize.FASTOCTREE)
              for i in range(0, len(ep["rgb"]), stride)]
    dt = float(np.median(np.diff(ep["timestamps"]))) if len(ep["timestamps"]) > 1 else 0.1
    gif = out_dir / f"{action}_{number}.gif"
    frames[0].save(gif, save_all=True, append_images=frames[1:], duration=max(20, round(1000 * dt * stride)), loop=0)
    return {"gif": gif, "audio_png": _audio_png(ep, out_dir / f"{action}_{number}_audio.png")}


def _audio_png(ep: dict, path: Path) -> Optional[Path]:
    if ep["audio"] is None:
        print(f"note: {ep['action']}/{ep['bag']} has no audio file; no audio plot written")
        return None
    try:
        from ..sensors.audio_plot import plot_audio
    except ImportError as e:
        print(f"note: audio plot skipped ({e})")
        return None
    events = (ep["meta"] or {}).get("audio_events", [])
    label, _ = _label_text(ep["label"], ep["meta"])
    plot_audio(ep["audio"], ep["sample_rate"], events, path, title=f"{ep['action']}/{ep['bag']}: {label}",
               onset=ep["onset"])
    return path


# ----------------------------------------------------------------------------- contact sheet
def _pick(metas: list[dict], n: int) -> list[dict]:
    """Up to n episodes, round-robin over tasks, alternating failures and successes within a task."""
    queues = []
    for task in layout.ACTIONS:
        fails = [m for m in metas if m["task"] == task and m["label"] == 1]
        oks = [m for m in metas if m["task"] == task and m["label"] == 0]
        mixed = [m for pair in zip(fails, oks, strict=False) for m in pair] + fails[len(oks):] + oks[len(fails):]
        if mixed:
            queues.append(mixed)
    picked = []
    while len(picked) < n and any(queues):
        for q in queues:
            if q and len(picked) < n:
                picked.append(q.pop(0))
    return picked


def _annotated_bags(root) -> list[dict]:
    """Label records of the annotated bags that have frames, for data without meta files (the real FAILURE data)."""
    out = []
    for action, path in find_annotation_files(root).items():
        for row in parse_annotation(path):
            if any(layout.rgb_dir(root, action, row.bag).glob(f"*{layout.RGB_EXT}")):
                out.append({"task": action, "bag": int(row.bag), "label": row.label, "failure_types": None,
                            "source": "annotation"})
    return sorted(out, key=lambda m: (m["task"], m["bag"]))


def contact_sheet(root, n: int = 20, out_path="show/contact_sheet.png", thumb: int = 96) -> Path:
    """A grid of ``n`` episodes: first / middle / last RGB frame, label and failure type under each.

    The episodes come from the meta files, or (data without them) from the annotation files' bags with frames.
    """
    from PIL import Image, ImageDraw

    from .writer import load_metas

    if n < 1:
        raise ValueError(f"n must be >= 1, got {n!r}")
    chosen = _pick(list(load_metas(root).values()) or _annotated_bags(root), n)
    if not chosen:
        raise ValueError(f"{root}: no complete episodes (no meta/<action>/<bag>.json files, nor annotated bag folders) "
                         "to put on a contact sheet")
    cols = max(1, min(4, math.ceil(math.sqrt(len(chosen) / 3))))
    rows = math.ceil(len(chosen) / cols)
    cell_w, cell_h, text_h, pad = 3 * thumb + 4, thumb + 30, 30, 8
    sheet = Image.new("RGB", (cols * (cell_w + pad) + pad, rows * (cell_h + pad) + pad), (25, 25, 25))
    draw, font = ImageDraw.Draw(sheet), _font(11)
    for k, meta in enumerate(chosen):
        x0, y0 = pad + (k % cols) * (cell_w + pad), pad + (k // cols) * (cell_h + pad)
        paths = sorted(layout.rgb_dir(root, meta["task"], meta["bag"]).glob(f"*{layout.RGB_EXT}"))
        for j, p in enumerate([paths[0], paths[len(paths) // 2], paths[-1]]):
            img = Image.open(p).convert("RGB")
            scale = thumb / max(img.size)    # fit the frame in a thumb x thumb box
            size = (max(1, round(img.width * scale)), max(1, round(img.height * scale)))
            img = img.resize(size, Image.NEAREST if scale > 1 else Image.BILINEAR)
            sheet.paste(img, (x0 + j * (thumb + 2), y0))
        text, colour = _label_text(meta["label"], meta)
        draw.text((x0, y0 + thumb + 2), f"{meta['task']}/{meta['bag']}", fill=_WHITE, font=font)
        x_label = x0 + draw.textlength(f"{meta['task']}/{meta['bag']}   ", font=font)
        draw.text((x_label, y0 + thumb + 2), text, fill=colour, font=font)
        draw.text((x0, y0 + thumb + 2 + text_h // 2), _intent_text(meta), fill=_GREY, font=font)
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out_path)
    return out_path
