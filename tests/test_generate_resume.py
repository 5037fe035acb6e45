"""Nothing lost, nothing half-written: a generate run killed at any moment, then resumed, equals an uninterrupted run.

The producer is the fake one (tests/fake_producer.py); the real-simulator variant reuses
``dataset_snapshot`` and ``assert_dataset_readable``.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from fake_producer import assert_dataset_readable, dataset_snapshot, fake_episode
from proc_util import alive, children, sigint_as_in_a_terminal

from fino_sim.data import layout, writer
from fino_sim.data.generate import GenerateConfig, generate

TESTS = Path(__file__).resolve().parent
# 4 fps: the fake producer's 1 s episodes hold 4 frames, so each episode writes few files (what is renamed, and when,
# does not depend on the number of frames: a bag's frames move as one folder)
CONFIG = dict(tasks="pour,put_on", n=8, size=32, fps=4, seed=11, twins=True, failure_rate=0.6)
#: The crash-at-every-rename run: 4 episodes, the twin (bag 4) committed before bag 3, 34 renames.
CRASH = dict(tasks="pour", n=3, size=32, fps=4, seed=2, twins=True, failure_rate=0.7, workers=1)
_RUN = ("import json, sys; from fake_producer import slow_episode; "
        "from fino_sim.data.generate import GenerateConfig, generate; "
        "generate(GenerateConfig(**json.loads(sys.argv[1])), episode_fn=slow_episode, progress=False)")
_CLI = ("import sys; from fake_producer import slow_episode; from fino_sim import cli; "
        "from fino_sim.data import generate as gen; real = gen.generate; "
        "gen.generate = lambda config, progress=True: real(config, episode_fn=slow_episode, progress=False); "
        "sys.exit(cli.main(sys.argv[1:]))")


class Crash(BaseException):
    """Stands for kill -9 in the in-process test: nothing catches it, nothing cleans up."""


def _wait_gone(pids: list[int], limit_s: float = 20.0) -> list[int]:
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline and any(alive(p) for p in pids):
        time.sleep(0.05)
    return [p for p in pids if alive(p)]


def _n_complete(root: Path) -> int:
    return len(list((root / layout.META_DIR).glob(f"*/*{layout.META_EXT}")))


def _env() -> dict:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]),
            "FAKE_EPISODE_SLEEP": "0.1"}


def _start(root: Path, workers: int) -> subprocess.Popen:
    cfg = json.dumps({**CONFIG, "out": str(root), "workers": workers})
    return subprocess.Popen([sys.executable, "-c", _RUN, cfg], env=_env(), cwd=TESTS, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)


def _kill_when(proc: subprocess.Popen, root: Path, at_least: int) -> int:
    """SIGKILL ``proc`` once ``at_least`` episodes are complete; return how many were complete then."""
    while _n_complete(root) < at_least:
        if proc.poll() is not None:
            pytest.fail(f"generate ended before it could be killed (rc {proc.returncode}): "
                        f"{proc.stdout.read().decode()[-2000:]}")
        time.sleep(0.01)
    kids = children(proc.pid)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    proc.stdout.close()
    assert not _wait_gone(kids), "worker processes outlived their killed parent"
    return _n_complete(root)


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("reference") / "data"
    summary = generate(GenerateConfig(**CONFIG, out=str(root), workers=1), episode_fn=fake_episode, progress=False)
    assert summary["complete"] == summary["planned"] > 2 * CONFIG["n"]
    return {"snapshot": dataset_snapshot(root), "planned": summary["planned"]}


def test_kill_9_then_resume_equals_an_uninterrupted_run(tmp_path, reference):
    root = tmp_path / "data"
    seen = []
    for at_least in (1, 6, 13):                                   # three kills, at growing progress
        seen.append(_kill_when(_start(root, workers=2), root, at_least))
        assert assert_dataset_readable(root) == seen[-1] < reference["planned"]
    summary = generate(GenerateConfig(**CONFIG, out=str(root), workers=1), episode_fn=fake_episode, progress=False)
    assert summary["kept"] == seen[-1] and summary["complete"] == reference["planned"]
    assert seen == sorted(seen) and seen[0] >= 1
    snap = dataset_snapshot(root)
    assert sorted(snap) == sorted(reference["snapshot"])
    assert snap == reference["snapshot"]
    assert not (root / layout.STAGING_DIR).exists()
    runs = json.loads((root / layout.DATASET_FILE).read_text())["runs"]
    assert len(runs) == 4 and [r["finished"] for r in runs] == [False, False, False, True]


def test_ctrl_c_says_how_to_resume_and_the_resumed_run_equals_an_uninterrupted_one(tmp_path, reference):
    """SIGINT (Ctrl-C) on ``fino-sim generate`` with workers: the message, exit status 130, no worker left."""
    from fino_sim.cli import EXIT_INTERRUPTED

    root = tmp_path / "data"
    argv = ["generate", "--task", CONFIG["tasks"], "--n", str(CONFIG["n"]), "--size", str(CONFIG["size"]),
            "--fps", str(CONFIG["fps"]), "--seed", str(CONFIG["seed"]), "--twins",
            "--failure-rate", str(CONFIG["failure_rate"]), "--workers", "2", "--no-progress", "--out", str(root)]
    proc = subprocess.Popen([sys.executable, "-c", _CLI, *argv], env=_env(), cwd=TESTS, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=sigint_as_in_a_terminal)
    while _n_complete(root) < 3:
        if proc.poll() is not None:
            pytest.fail(f"generate ended before it could be interrupted (rc {proc.returncode}): "
                        f"{proc.stderr.read()[-2000:]}")
        time.sleep(0.01)
    kids = children(proc.pid)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == EXIT_INTERRUPTED, f"{_n_complete(root)} complete; stdout {out[-500:]!r}; {err[-2000:]}"
    assert "interrupted; re-run the same command to resume" in err and "Traceback" not in err
    assert not _wait_gone(kids), "worker processes outlived the interrupted run"
    done = assert_dataset_readable(root)
    assert 3 <= done < reference["planned"]
    summary = generate(GenerateConfig(**CONFIG, out=str(root), workers=1), episode_fn=fake_episode, progress=False)
    assert summary["kept"] == done and summary["complete"] == reference["planned"]
    assert dataset_snapshot(root) == reference["snapshot"]


def test_multiprocess_run_equals_in_process_run(tmp_path, reference):
    root = tmp_path / "data"
    generate(GenerateConfig(**CONFIG, out=str(root), workers=2), episode_fn=fake_episode, progress=False)
    assert dataset_snapshot(root) == reference["snapshot"]


def _count_replaces(root: Path, monkeypatch) -> int:
    calls = []
    real = os.replace
    monkeypatch.setattr(os, "replace", lambda a, b: (calls.append(a), real(a, b))[1])
    generate(GenerateConfig(**CRASH, out=str(root)), episode_fn=fake_episode, progress=False)
    monkeypatch.setattr(os, "replace", real)
    return len(calls)


def test_crash_at_every_rename_then_resume(tmp_path, monkeypatch):
    """Crash before each os.replace of a run in turn (every commit piece, meta marker, index rewrite)."""
    cfg = CRASH
    ref_root = tmp_path / "ref"
    total = _count_replaces(ref_root, monkeypatch)
    ref = dataset_snapshot(ref_root)
    real = os.replace
    assert total > 15
    for k in range(total):
        root = tmp_path / f"crash{k}"
        calls = []

        def crashing(a, b, k=k, calls=calls):
            calls.append(a)
            if len(calls) > k:
                raise Crash(f"crash before rename {k}")
            return real(a, b)

        monkeypatch.setattr(os, "replace", crashing)
        with pytest.raises(Crash):
            generate(GenerateConfig(**cfg, out=str(root)), episode_fn=fake_episode, progress=False)
        monkeypatch.setattr(os, "replace", real)
        assert_dataset_readable(root)
        generate(GenerateConfig(**cfg, out=str(root)), episode_fn=fake_episode, progress=False)
        assert dataset_snapshot(root) == ref, f"crash before rename {k} changed the dataset"


def test_crash_while_staging_then_resume(tmp_path, monkeypatch):
    cfg = dict(tasks="put_in", n=3, size=32, seed=4, workers=1, failure_rate=1.0)
    generate(GenerateConfig(**cfg, out=str(tmp_path / "ref")), episode_fn=fake_episode, progress=False)
    real, calls = writer._write_depth, []

    def crashing(folder, depth):
        calls.append(folder)
        if len(calls) == 2:
            (folder).mkdir(parents=True)
            (folder / "000000.tiff").write_bytes(b"torn")         # a half-written frame
            raise Crash("crash mid-staging")
        return real(folder, depth)

    monkeypatch.setattr(writer, "_write_depth", crashing)
    with pytest.raises(Crash):
        generate(GenerateConfig(**cfg, out=str(tmp_path / "data")), episode_fn=fake_episode, progress=False)
    monkeypatch.setattr(writer, "_write_depth", real)
    assert (tmp_path / "data" / layout.STAGING_DIR).exists() and assert_dataset_readable(tmp_path / "data") == 1
    generate(GenerateConfig(**cfg, out=str(tmp_path / "data")), episode_fn=fake_episode, progress=False)
    assert dataset_snapshot(tmp_path / "data") == dataset_snapshot(tmp_path / "ref")
