"""Write episodes in the FAILURE layout, atomically, and keep the dataset indexes consistent.

An episode is staged under ``<root>/.staging/<action>/<bag>/`` and moved into place piece by
piece, its meta json last: **an episode is complete iff its meta file exists**. Pieces of a bag
without a meta file are leftovers of an interrupted commit; :func:`remove_partial` deletes them.

The indexes (``annotation.txt`` per action, ``episodes.jsonl``, ``dataset.json``) are derived
from the meta files only and rewritten whole (temporary file + ``os.replace``), so a reader
never sees a half-written index, and a run killed at any moment leaves at worst a stale one
that the next run rebuilds.
"""
from __future__ import annotations

import json
import math
import os
import shutil
from pathlib import Path
from typing import Any, Iterable, Mapping, Optional

import numpy as np

from ..config import CROP_BOX, TASKS, SensorConfig
from ..episode import Episode
from . import layout
from .annotations import annotation_name

#: zlib level 1 with the horizontal predictor: ~2.5 ms and ~4x smaller than raw for a 224x224
#: depth frame (measured, tifffile 2026.3); Pillow/libtiff read it.
DEPTH_TIFF_ARGS = {"compression": "zlib", "compressionargs": {"level": 1}, "predictor": True}
#: PNG zlib level 3: as small as level 6 on rendered frames, ~25% faster to encode.
PNG_COMPRESS_LEVEL = 3
#: Pieces of a staged episode, as named inside its staging folder.
_STAGED_RGB, _STAGED_DEPTH, _STAGED_ARM, _STAGED_AUDIO, _STAGED_META = "rgb", "depth", "arm", "audio.wav", "meta.json"
LABEL_NAMES = {0: "success", 1: "failure"}


# ----------------------------------------------------------------------------- json helpers
def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "to_dict"):
        return obj.to_dict()
    raise TypeError(f"cannot store {type(obj).__name__} {obj!r} in an episode's meta json")


def dumps(obj, **kw) -> str:
    """JSON text with numpy scalars/arrays converted; NaN/inf refused (they are not JSON)."""
    return json.dumps(obj, default=_json_default, allow_nan=False, **kw)


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder + ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
    os.replace(tmp, path)


# ----------------------------------------------------------------------------- checks
def _check_episode(ep: Episode) -> None:
    if ep.invalid:
        raise ValueError(f"episode {ep.task} seed {ep.seed} is invalid ({ep.invalid_reason}); invalid episodes are "
                         "never written")
    if ep.task not in TASKS:
        raise ValueError(f"episode task {ep.task!r} is not a known action; expected one of {', '.join(TASKS)}")
    if ep.label not in (0, 1):
        raise ValueError(f"episode label must be 0 (success) or 1 (failure), got {ep.label!r}")
    rgb, depth, ts = np.asarray(ep.rgb), np.asarray(ep.depth), np.asarray(ep.timestamps)
    if rgb.ndim != 4 or rgb.shape[-1] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"episode.rgb must be T x H x W x 3 uint8, got shape {rgb.shape} dtype {rgb.dtype}")
    if depth.shape != rgb.shape[:3] or depth.dtype != np.uint16:
        raise ValueError(f"episode.depth must be {rgb.shape[:3]} uint16 (T x H x W like rgb), got shape {depth.shape} "
                         f"dtype {depth.dtype}")
    if ts.shape != (len(rgb),) or not np.all(np.isfinite(ts)):
        raise ValueError(f"episode.timestamps must be {len(rgb)} finite seconds (one per frame), got shape {ts.shape}")
    if len(rgb) == 0:
        raise ValueError("episode has no frames")
    if ep.arm_rgb is not None:
        arm = np.asarray(ep.arm_rgb)
        if arm.ndim != 4 or arm.shape[0] != len(rgb) or arm.shape[-1] != 3 or arm.dtype != np.uint8:
            raise ValueError(f"episode.arm_rgb must be {len(rgb)} x H x W x 3 uint8, got shape {arm.shape} dtype "
                             f"{arm.dtype}")
    if ep.audio is not None:
        audio = np.asarray(ep.audio)
        if audio.ndim != 1 or not np.all(np.isfinite(audio)):
            raise ValueError(f"episode.audio must be a finite mono signal (N,), got shape {audio.shape}")
        if int(ep.sample_rate) != layout.SAMPLE_RATE:
            raise ValueError(f"episode.sample_rate must be {layout.SAMPLE_RATE} Hz (the layout's WAV rate), got "
                             f"{ep.sample_rate}")


def _check_bag(bag) -> int:
    if isinstance(bag, bool) or not isinstance(bag, (int, np.integer)) or int(bag) < 1:
        raise ValueError(f"bag must be a positive integer (the bag folder number), got {bag!r}")
    return int(bag)


# ----------------------------------------------------------------------------- staging
def staging_dir(root, action: str, bag: int) -> Path:
    return Path(root) / layout.STAGING_DIR / action / str(bag)


def _write_frames(folder: Path, frames: np.ndarray, timestamps: Optional[np.ndarray]) -> None:
    from PIL import Image

    folder.mkdir(parents=True)
    for i, frame in enumerate(frames):
        name = layout.frame_name(i)
        Image.fromarray(np.ascontiguousarray(frame)).save(folder / f"{name}{layout.RGB_EXT}", format="PNG",
                                                          compress_level=PNG_COMPRESS_LEVEL)
        if timestamps is not None:
            (folder / f"{name}{layout.STAMP_EXT}").write_text(f"{float(timestamps[i]):.6f}\n")


def _write_depth(folder: Path, depth: np.ndarray) -> None:
    import tifffile

    folder.mkdir(parents=True)
    for i, d in enumerate(depth):
        tifffile.imwrite(folder / f"{layout.frame_name(i)}{layout.DEPTH_EXT}", np.ascontiguousarray(d),
                         **DEPTH_TIFF_ARGS)


def _write_audio(path: Path, audio: np.ndarray) -> None:
    import soundfile

    samples = np.clip(np.asarray(audio, dtype=np.float32), -1.0, 1.0)
    soundfile.write(path, samples, layout.SAMPLE_RATE, subtype="PCM_16", format="WAV")


def _rel(path: Path, root: Path) -> str:
    return Path(path).relative_to(root).as_posix()


def build_meta(root, episode: Episode, bag: int, *, twin_of: Optional[int] = None,
               extra: Optional[Mapping] = None) -> dict:
    """The meta record of ``episode`` as bag ``bag``: ``Episode.summary()`` plus bag, files, audio events, twin link."""
    root, action = Path(root), episode.task
    meta = episode.summary()
    if meta.get("injection") is None and episode.spec is not None:
        meta["injection"] = {**episode.spec.to_dict(), "magnitude": episode.spec.magnitude(action)}
    meta["intent"] = episode.intent
    meta["action"] = action
    meta["bag"] = bag
    meta["audio_events"] = list(episode.audio_events)
    if twin_of is None:
        meta["twin"] = None
    else:   # the same link on both sides of the pair
        pair = (bag, _check_bag(twin_of)) if episode.spec is not None else (_check_bag(twin_of), bag)
        meta["twin"] = {"injected": pair[0], "clean": pair[1]}
    meta["files"] = {
        "rgb": _rel(layout.rgb_dir(root, action, bag), root),
        "depth": _rel(layout.depth_dir(root, action, bag), root),
        "audio": None if episode.audio is None else _rel(layout.audio_path(root, action, bag), root),
        "arm": None if episode.arm_rgb is None else _rel(layout.arm_dir(root, action, bag), root),
    }
    meta["extra"] = dict(extra or {})
    return meta


def stage_episode(root, episode: Episode, bag, *, twin_of=None, extra=None) -> dict:
    """Write every piece of ``episode`` into its staging folder; return the meta record (JSON round-tripped).

    Nothing outside ``<root>/.staging`` is touched, so this is safe to run in worker processes.
    """
    _check_episode(episode)
    bag = _check_bag(bag)
    root = Path(root)
    meta = build_meta(root, episode, bag, twin_of=twin_of, extra=extra)
    text = dumps(meta, indent=1) + "\n"
    stage = staging_dir(root, episode.task, bag)
    if stage.exists():
        shutil.rmtree(stage)
    stage.mkdir(parents=True)
    _write_frames(stage / _STAGED_RGB, np.asarray(episode.rgb), np.asarray(episode.timestamps))
    _write_depth(stage / _STAGED_DEPTH, np.asarray(episode.depth))
    if episode.arm_rgb is not None:
        _write_frames(stage / _STAGED_ARM, np.asarray(episode.arm_rgb), None)
    if episode.audio is not None:
        _write_audio(stage / _STAGED_AUDIO, episode.audio)
    (stage / _STAGED_META).write_text(text, encoding="utf-8")
    return json.loads(text)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def commit_staged(root, action: str, bag: int) -> Path:
    """Move a staged episode into place, meta json last (the commit marker); return the meta path.

    An existing meta file of the same bag is removed first, so the bag is incomplete (and
    cleaned on resume) for as long as its pieces are being replaced.
    """
    root, bag = Path(root), _check_bag(bag)
    stage = staging_dir(root, action, bag)
    staged_meta = stage / _STAGED_META
    if not staged_meta.is_file():
        raise FileNotFoundError(f"no staged episode to commit: {staged_meta} is missing")
    final_meta = layout.meta_path(root, action, bag)
    _remove(final_meta)
    pieces = [
        (stage / _STAGED_RGB, layout.rgb_dir(root, action, bag)),
        (stage / _STAGED_DEPTH, layout.depth_dir(root, action, bag)),
        (stage / _STAGED_ARM, layout.arm_dir(root, action, bag)),
        (stage / _STAGED_AUDIO, layout.audio_path(root, action, bag)),
    ]
    for src, dst in pieces:
        _remove(dst)
        if src.exists():
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, dst)
    final_meta.parent.mkdir(parents=True, exist_ok=True)
    os.replace(staged_meta, final_meta)
    shutil.rmtree(stage, ignore_errors=True)
    return final_meta


def write_episode(root, episode: Episode, bag, *, twin_of=None, extra=None) -> dict:
    """Stage and commit one episode as bag ``bag`` of its task's action folder; return its meta record.

    Writes ``imgs_awb/<action>/<bag>/<frame>.png`` + ``.txt``, ``depth_imgs/.../<frame>.tiff``,
    ``audio/<action>/<bag>.wav`` (none if ``episode.audio`` is None), ``arm_imgs/...`` (with an
    arm camera) and ``meta/<action>/<bag>.json``. ``twin_of`` is the bag of the episode's
    same-seed twin, ``extra`` any JSON-able generation details. The indexes are not touched:
    call :func:`rebuild_indexes` (``generate`` does it after each commit).
    """
    meta = stage_episode(root, episode, bag, twin_of=twin_of, extra=extra)
    commit_staged(root, episode.task, meta["bag"])
    return meta


# ----------------------------------------------------------------------------- resume helpers
def clear_staging(root) -> None:
    """Remove everything under ``<root>/.staging`` and temporary index files (leftovers of a killed run)."""
    root = Path(root)
    shutil.rmtree(root / layout.STAGING_DIR, ignore_errors=True)
    for tmp in list(root.glob(".*.tmp")) + list((root / layout.RGB_DIR).glob(f"*/.{layout.ANNOTATION_FILE}.tmp")):
        tmp.unlink(missing_ok=True)


def _meta_bags(root: Path, action: str) -> set[str]:
    folder = root / layout.META_DIR / action
    return {p.stem for p in folder.glob(f"*{layout.META_EXT}")} if folder.is_dir() else set()


def remove_partial(root, actions: Iterable[str] = layout.ACTIONS) -> list[Path]:
    """Delete every bag piece (frames folder, depth folder, arm folder, wav) whose meta file is missing.

    Only entries named like a bag (digits) are touched. Returns what was removed.
    """
    root, removed = Path(root), []
    for action in actions:
        done = _meta_bags(root, action)
        for top in (layout.RGB_DIR, layout.DEPTH_DIR, layout.ARM_DIR):
            folder = root / top / action
            for p in sorted(folder.iterdir()) if folder.is_dir() else []:
                if p.is_dir() and p.name.isdigit() and p.name not in done:
                    _remove(p)
                    removed.append(p)
        folder = root / layout.AUDIO_DIR / action
        for p in sorted(folder.glob(f"*{layout.AUDIO_EXT}")) if folder.is_dir() else []:
            if p.stem.isdigit() and p.stem not in done:
                _remove(p)
                removed.append(p)
    return removed


def load_metas(root, actions: Iterable[str] = layout.ACTIONS) -> dict[tuple[str, int], dict]:
    """Every complete episode's meta record, keyed by (action, bag)."""
    root, metas = Path(root), {}
    for action in actions:
        for bag in sorted(_meta_bags(root, action)):
            path = layout.meta_path(root, action, bag)
            if not bag.isdigit():
                raise ValueError(f"{path}: meta file name must be a bag number")
            try:
                meta = json.loads(path.read_text(encoding="utf-8"))
            except (OSError, ValueError) as e:
                raise ValueError(f"{path}: unreadable episode meta file ({e}); "
                                 "delete it to regenerate the episode") from e
            if meta.get("bag") != int(bag) or meta.get("task") != action:
                raise ValueError(f"{path}: records task {meta.get('task')!r} bag {meta.get('bag')!r}, expected "
                                 f"{action!r} bag {bag}")
            metas[(action, int(bag))] = meta
    return metas


# ----------------------------------------------------------------------------- indexes
#: Fields of a meta record that no index reads: left out of :func:`index_view`.
_NOT_INDEXED = ("audio_events",)


def index_view(meta: Mapping[str, Any]) -> dict:
    """The part of a meta record the indexes are built from (:func:`write_indexes`): all but the audio
    events, which a pour fills with thousands of bead clicks (~0.5 MB of JSON) and stay in the meta file."""
    return {k: v for k, v in meta.items() if k not in _NOT_INDEXED}


def episode_record(meta: Mapping[str, Any]) -> dict:
    """One ``episodes.jsonl`` line: the per-episode facts, without the event lists."""
    extra = meta.get("extra") or {}
    return {
        "task": meta["task"],
        "bag": meta["bag"],
        "index": extra.get("index"),
        "seed": meta["seed"],
        "plan_seed": extra.get("plan_seed"),
        "attempts": extra.get("attempts", 1),
        "label": meta["label"],
        "failure_types": meta["failure_types"],
        "onset": meta["onset"],
        "intent": meta.get("intent"),
        "injection": meta.get("injection"),
        "near_miss": meta["near_miss"],
        "phases": meta["phases"],
        "randomization": meta.get("randomization", {}),
        "duration": meta.get("duration"),
        "n_frames": meta.get("n_frames"),
        "audio": (meta.get("files") or {}).get("audio"),
        "meta": f"{layout.META_DIR}/{meta['task']}/{meta['bag']}{layout.META_EXT}",
        "twin": meta.get("twin"),
        "twin_of": _partner(meta),
    }


def _partner(meta: Mapping[str, Any]) -> Optional[int]:
    """The other bag of the episode's twin pair (None without a twin)."""
    twin = meta.get("twin")
    if not twin:
        return None
    return twin["clean"] if twin["injected"] == meta["bag"] else twin["injected"]


def annotation_text(metas: Iterable[Mapping]) -> str:
    """``name,label,start`` rows sorted by bag; start = onset seconds, -1 on success rows (and unknown onsets).

    ``name`` is ``<bag>_<seed>`` (the episode's simulator seed): the reference FINO-Net code parses names
    with ``.str.split("_")`` and takes ``int()`` of the first part, so a plain number breaks it.
    """
    lines = ["name,label,start"]
    for m in sorted(metas, key=lambda m: m["bag"]):
        onset = m.get("onset")
        start = "-1" if m["label"] == 0 or onset is None or not math.isfinite(onset) else f"{float(onset):.6f}"
        lines.append(f"{annotation_name(m['bag'], m['seed'])},{m['label']},{start}")
    return "\n".join(lines) + "\n"


def reference_crop(size) -> dict:
    """dataset.json's ``reference_crop``: does the original FINO-Net code's fixed crop fit this dataset's frames?

    That code crops the box :data:`~fino_sim.config.CROP_BOX` from every frame whatever its size, so it reads
    only 640x480 frames (``--size 640``) as meant; of a smaller frame it gets mostly black padding.
    """
    from .preprocess import crop_padding

    height, width = SensorConfig(size=size).resolution
    padding = crop_padding(width, height, CROP_BOX)
    return {"box": list(CROP_BOX), "frame": [width, height], "applies": padding == 0.0, "padding": round(padding, 4)}


def is_clean_twin(meta: Mapping) -> bool:
    """True for the no-injection twin of an injected episode (its pair's second bag)."""
    return (meta.get("twin") or {}).get("clean") == meta.get("bag")


def counts(metas: Iterable[Mapping], actions: Iterable[str]) -> dict:
    """{task: {"success": k, "failure": k, "near_miss": k, "twins": k, "retries": k}} plus a "total" row."""
    rows = {a: {"success": 0, "failure": 0, "near_miss": 0, "twins": 0, "retries": 0} for a in actions}
    for m in metas:
        row = rows.setdefault(m["task"], {"success": 0, "failure": 0, "near_miss": 0, "twins": 0, "retries": 0})
        row[LABEL_NAMES[m["label"]]] += 1
        row["near_miss"] += bool(m["near_miss"])
        row["twins"] += is_clean_twin(m)
        if not is_clean_twin(m):   # a twin pair shares its attempts; count them once
            row["retries"] += int((m.get("extra") or {}).get("attempts", 1)) - 1
    total = {k: sum(r[k] for r in rows.values()) for k in ("success", "failure", "near_miss", "twins", "retries")}
    return {**rows, "total": total}


def write_indexes(root, metas: Mapping[tuple[str, int], Mapping], header: Mapping[str, Any], actions: Iterable[str],
                  changed: Optional[Iterable[str]] = None) -> None:
    """Rewrite annotation.txt per action, episodes.jsonl and dataset.json from ``metas`` (each atomically).

    ``header`` goes into dataset.json as is (config, runs, planned ...); schema and generator
    versions, the counts and (with ``config.size``) :func:`reference_crop` are added here.
    ``changed`` limits the annotation files rewritten to those actions (default: all).
    """
    from .. import __version__

    root, actions = Path(root), list(actions)
    by_action: dict[str, list] = {a: [] for a in actions}
    for (action, _), m in metas.items():
        by_action.setdefault(action, []).append(m)
    info = {"schema_version": layout.SCHEMA_VERSION, "generator_version": __version__, **header,
            "episodes": len(metas), "counts": counts(metas.values(), by_action)}
    size = (header.get("config") or {}).get("size")
    if size is not None:
        info["reference_crop"] = reference_crop(size)
    # dataset.json first: a folder with episodes but no dataset.json is never one this writer made
    atomic_write_text(root / layout.DATASET_FILE, dumps(info, indent=1) + "\n")
    for action, ms in by_action.items():
        if changed is not None and action not in changed:
            continue
        atomic_write_text(layout.annotation_path(root, action), annotation_text(ms))
    ordered = [metas[k] for k in sorted(metas, key=lambda k: (k[0], k[1]))]
    atomic_write_text(root / layout.EPISODES_FILE, "".join(dumps(episode_record(m)) + "\n" for m in ordered))


def read_dataset_info(root) -> Optional[dict]:
    """The parsed dataset.json, or None when there is none."""
    path = Path(root) / layout.DATASET_FILE
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except ValueError as e:
        raise ValueError(f"{path}: unreadable dataset file ({e})") from e


def rebuild_indexes(root, actions: Optional[Iterable[str]] = None) -> dict:
    """Re-derive every index from the meta files on disk (keeps dataset.json's config and runs); return the metas."""
    root = Path(root)
    info = read_dataset_info(root) or {}
    if actions is None:
        tasks = (info.get("config") or {}).get("tasks")
        actions = tasks or [a for a in layout.ACTIONS if (root / layout.META_DIR / a).is_dir()]
    metas = load_metas(root, actions)
    derived = ("schema_version", "generator_version", "episodes", "counts", "reference_crop")
    header = {k: v for k, v in info.items() if k not in derived}
    write_indexes(root, metas, header, actions)
    return metas
