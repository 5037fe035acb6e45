"""`fino-sim generate` with the real simulator: kill -9 then resume equals an uninterrupted run, and the
result reads through the FAILURE reference reading logic and FailureDataset."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from fake_producer import assert_dataset_readable, dataset_snapshot

from fino_sim.data import layout
from fino_sim.data.fixtures import check_reference_walk

pytestmark = pytest.mark.sim
ARGS = ["--task", "place", "--n", "3", "--robot", "Panda", "--size", "32", "--fps", "5", "--seed", "3",
        "--failure-rate", "0.67", "--workers", "1", "--no-progress"]


def _cli(root: Path) -> list[str]:
    return [sys.executable, "-m", "fino_sim.cli", "generate", *ARGS, "--out", str(root)]


def _n_complete(root: Path) -> int:
    return len(list((root / layout.META_DIR).glob(f"*/*{layout.META_EXT}")))


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("ref") / "data"
    out = subprocess.run(_cli(root), capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    assert str(root) in out.stdout  # the one-line summary says where the data is
    return root


def test_kill_9_mid_run_then_resume_matches(tmp_path, reference):
    root = tmp_path / "data"
    proc = subprocess.Popen(_cli(root), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 600
    while _n_complete(root) < 1 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, "generate finished before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done = assert_dataset_readable(root)
    assert 1 <= done < 3
    out = subprocess.run(_cli(root), capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert assert_dataset_readable(root) == 3
    assert dataset_snapshot(root) == dataset_snapshot(reference)


def test_reference_reading_logic_and_reader_find_every_episode(reference):
    rows = check_reference_walk(reference)
    assert len(rows) == 3
    from fino_sim.data import FailureDataset

    ds = FailureDataset(reference, split="all", check="content")
    assert len(ds) == 3 and not ds.skipped
    item = ds[0]
    assert item["rgb"].shape[0] == 8 and item["audio"].shape[0] == 20
