"""A small generate-like dataset whose labels can be learned, for the training and Table I tests."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from fino_sim.data import layout as L


def make_labelled_dataset(root, tasks=("place",), per_label=6, size=48, n_frames=24, fps=10.0, audio_s=0.4, seed=0,
                          square=(10, 20), failure_types=False, generator="tests"):
    """A generate-like dataset with a visible and audible difference between labels.

    Each task gets ``per_label`` successes and failures (6, the fewest that leave each label a validation bag: 3 train,
    1 val and 2 test bags under the reference split). Failures show a red square (rows and columns ``square``) in
    their last third and a click in their audio. With ``failure_types`` episodes.jsonl also gives each failure its
    types (pour: spill, spill, drop in turn; other tasks: drop) and its onset.
    """
    import soundfile as sf
    import tifffile
    from PIL import Image

    root = Path(root)
    rng = np.random.default_rng(seed)
    lines, counts = [], {}
    times = np.arange(n_frames) / fps
    third = n_frames // 3
    phases = {"approach": [0.0, float(times[third - 1])],
              "manipulate": [float(times[third]), float(times[2 * third - 1])],
              "retreat": [float(times[2 * third]), float(times[-1])]}
    lo, hi = square
    for task in tasks:
        rows = ["name,label,start"]
        for bag in range(1, 2 * per_label + 1):
            label = bag % 2
            rgb_dir, depth_dir = L.rgb_dir(root, task, bag), L.depth_dir(root, task, bag)
            rgb_dir.mkdir(parents=True)
            depth_dir.mkdir(parents=True)
            for i, t in enumerate(times):
                img = np.full((size, size, 3), 220, np.uint8) + rng.integers(0, 20, (size, size, 3), dtype=np.uint8)
                if label and i >= 2 * third:
                    img[lo:hi, lo:hi] = (200, 30, 30)
                Image.fromarray(img).save(rgb_dir / f"{L.frame_name(i)}{L.RGB_EXT}", compress_level=1)
                (rgb_dir / f"{L.frame_name(i)}{L.STAMP_EXT}").write_text(f"{t:.6f}\n")
                depth = (1000 + rng.integers(0, 30, (size, size))).astype(np.uint16)
                tifffile.imwrite(depth_dir / f"{L.frame_name(i)}{L.DEPTH_EXT}", depth)
            n = int(audio_s * L.SAMPLE_RATE)
            wav = 300 * rng.standard_normal(n)
            if label:
                wav[n // 2:n // 2 + 400] += 20000 * np.exp(-np.arange(400) / 80)
            path = L.audio_path(root, task, bag)
            path.parent.mkdir(parents=True, exist_ok=True)
            sf.write(str(path), np.clip(wav, -32768, 32767).astype(np.int16), L.SAMPLE_RATE, subtype="PCM_16")
            start = round(float(times[2 * third]), 6) if label else -1.0
            rows.append(f"{bag},{label},{start}")
            line = {"task": task, "bag": bag, "seed": len(lines), "label": label, "phases": phases}
            if failure_types:
                pour_types = [["spill"], ["spill"], ["drop"]][(bag // 2) % 3]
                types = (pour_types if task == "pour" else ["drop"]) if label else []
                line.update(failure_types=types, onset=start if label else None)
            lines.append(json.dumps(line))
            counts.setdefault(task, {"0": 0, "1": 0})[str(label)] += 1
        L.annotation_path(root, task).write_text("\n".join(rows) + "\n")
    (root / L.EPISODES_FILE).write_text("\n".join(lines) + "\n")
    (root / L.DATASET_FILE).write_text(json.dumps({"schema_version": L.SCHEMA_VERSION, "generator": generator,
                                                   "config": {"size": size, "fps": fps}, "counts": counts}))
    return root
