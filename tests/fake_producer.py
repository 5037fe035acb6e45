"""A fake episode producer for the writer/generate tests: small deterministic Episodes from the seed.

Same signature as ``fino_sim.run_episode``. 32x32 frames, 1 s at 10 fps, 1 s of audio. An
injected failure fails unless its severity is below 0.4 (a near miss). About one seed in seven
gives an invalid episode (the clean twin of a seed is invalid on other seeds than the injected
run), so retries are exercised. Importable by name, so 'spawn' workers can use it.
"""
from __future__ import annotations

import os
import time

import numpy as np

from fino_sim.config import MODES
from fino_sim.episode import Episode


def fake_episode(task, seed, failure=None, robot="Baxter", size=32, fps=10.0, render=True, arm_camera=False):
    rng = np.random.default_rng(seed)
    t = int(round(fps))                     # 1 s of frames
    yy, xx = np.mgrid[0:size, 0:size]
    base = np.stack([(xx * 7 + seed) % 256, (yy * 5) % 256, np.full_like(xx, seed % 200)], -1)
    rgb = np.stack([(base + 9 * i) % 256 for i in range(t)]).astype(np.uint8)
    rgb[:, : size // 4, : size // 4] = rng.integers(0, 256, (t, size // 4, size // 4, 3), dtype=np.uint8)
    depth = (600 + 10 * yy[None] + 3 * np.arange(t)[:, None, None]
             + rng.integers(0, 5, (t, size, size))).astype(np.uint16)
    depth[:, 0, 0] = 0                      # a pixel without a depth reading
    stamps = np.arange(t, dtype=np.float64) / fps
    audio = (0.3 * np.sin(np.arange(16000) * (0.01 + (seed % 13) * 1e-3))
             + 0.01 * rng.standard_normal(16000)).astype(np.float32)
    failed = failure is not None and failure.severity >= 0.4
    invalid = (seed + (failure is None)) % 7 == 0
    n_steps = 20
    return Episode(
        task=task, seed=int(seed), spec=failure, rgb=rgb, depth=depth, timestamps=stamps,
        proprio=np.zeros((n_steps, 4), np.float32), actions=np.zeros((n_steps, 2), np.float32),
        phases={"approach": (0.0, 0.3), "manipulate": (0.3, 0.7), "retreat": (0.7, 1.0)},
        events=[{"t": np.float64(0.55), "kind": "contact", "force": np.float32(1.5)}] if failed else [],
        label=None if invalid else int(failed),
        failure_types=[MODES[task][failure.mode]] if failed else [],
        onset=round(0.5 + 0.04 * (seed % 5), 4) if failed else None,
        near_miss=failure is not None and not failed, invalid=invalid,
        config={"robot": robot, "size": size, "fps": fps},
        injection=(None if failure is None
                   else {**failure.to_dict(), "magnitude": failure.magnitude(task), "start": 0.4}),
        randomization={"object_x": round(float(rng.uniform(-0.05, 0.05)), 6)},
        invalid_reason="fake runaway body" if invalid else None, duration=1.0,
        arm_rgb=rgb[:, ::-1].copy() if arm_camera else None, audio=audio,
        audio_events=([{"time": 0.55, "kind": "impact", "body1": "pick", "body2": "table", "impulse": 0.04}]
                      if failed else []),
    )


def slow_episode(task, seed, **kwargs):
    """fake_episode after a pause (FAKE_EPISODE_SLEEP seconds, default 0.15), so a run can be killed mid-way."""
    time.sleep(float(os.environ.get("FAKE_EPISODE_SLEEP", "0.15")))
    return fake_episode(task, seed, **kwargs)


def dataset_snapshot(root) -> dict:
    """Every file of a dataset as {relative path: bytes}, dataset.json without its wall-clock "runs".

    Two runs with the same config must give equal snapshots whatever was killed and resumed.
    """
    import json
    from pathlib import Path

    root, snap = Path(root), {}
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root).as_posix()
        if p.is_dir() or rel == ".generate.lock":
            continue
        data = p.read_bytes()
        if rel == "dataset.json":
            info = json.loads(data)
            info.pop("runs")
            data = json.dumps(info, sort_keys=True).encode()
        snap[rel] = data
    return snap


def assert_dataset_readable(root) -> int:
    """Every complete episode (meta file present) has all its files, readable; the indexes parse. Returns the count."""
    import json
    from pathlib import Path

    import soundfile
    import tifffile
    from PIL import Image

    from fino_sim.data import layout, writer

    root = Path(root)
    metas = writer.load_metas(root)
    for (task, bag), meta in metas.items():
        pngs = sorted(layout.rgb_dir(root, task, bag).glob(f"*{layout.RGB_EXT}"))
        assert len(pngs) == meta["n_frames"] > 0, (task, bag)
        for p in pngs:
            Image.open(p).load()
            float(p.with_suffix(layout.STAMP_EXT).read_text())
            tifffile.imread(layout.depth_dir(root, task, bag) / f"{p.stem}{layout.DEPTH_EXT}")
        if meta["files"]["audio"]:
            soundfile.read(root / meta["files"]["audio"])
    if (root / layout.DATASET_FILE).exists():
        json.loads((root / layout.DATASET_FILE).read_text())
    if (root / layout.EPISODES_FILE).exists():
        for line in (root / layout.EPISODES_FILE).read_text().splitlines():
            json.loads(line)
    return len(metas)
