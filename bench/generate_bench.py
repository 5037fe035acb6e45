"""Where a generated episode's wall time goes, against what MuJoCo itself costs and against robosuite's camera path.

One command, one run; it prints markdown tables for the README:

    python bench/generate_bench.py                                     # Baxter and Panda, every task, seed 0
    python bench/generate_bench.py --tasks push --robots Panda --skip-workers     # a quick look (~1 min)
    python bench/generate_bench.py --skip-episodes --worker-tasks pour place --worker-n 2   # workers only
    python bench/generate_bench.py --robots Baxter --domain failure randomized shifted --skip-limit --skip-naive \
        --skip-workers                                                 # what a domain costs (docs/domains.md)

``--domain`` names one or more domains (presets or files; default ``failure``): every episode, and every
worker run, is measured once per domain, and with more than one the cost table gives each domain's
episode seconds over the first domain's, per robot and task.

**Episode** (per robot and task, 224x224 RGB-D at 10 fps, audio on, no injection, warm env): the wall
seconds of ``reset`` + ``step(expert_action())`` until the episode ends + assembling the Episode +
``data.writer.stage_episode`` (what a generate worker does per episode), split by wrapping, in this
process only, the methods that do each part (time spent in a nested wrapped call is counted once, in
the inner one):

- contacts: ``ContactLogger`` (the scene's substep hook calls ``record`` after every physics step;
  its batched pair logic runs in ``_flush``/``to_arrays``);
- render: ``RGBDCamera.render`` (render pass, read-back, depth noise, mm conversion);
- audio: ``AudioStream`` (``__init__``, ``advance``, ``finish``) and ``RobotSoundLog.append``;
- write: ``episode_from_env`` (frame lists stacked into arrays) and ``stage_episode`` (PNG, TIFF, WAV, meta);
- physics: the rest of reset and step: robosuite's controller at every substep, ``mj_step1/2``,
  the expert, the failure monitors, the recorder.

The bench's own bookkeeping (saving states, below) is timed too and left out of every figure.

**Limit** of the same episode, what MuJoCo itself costs for the same work:

- step: raw ``mujoco.mj_step`` for the same substeps from the same states. The scene's substep hook
  saves the state after every physics step (``mj_getState``: physics + warm start, and the inputs
  separately); substep k is replayed from the state after substep k-1 (the state after reset for the
  first) with the inputs (ctrl, applied forces) that substep k used, and only the ``mj_step`` calls
  are timed. The replayed step ends where the episode's did: ``replay err`` is the largest
  difference in qpos (0 up to rounding).
- render: the project's camera (an ``RGBDCamera`` with the env's settings on its own MjData) on the
  state of every frame, timing ``render_metric`` only (render pass and read-back; no depth noise);
- write: the same PNG/TIFF/WAV/txt files and the meta json written directly, without checks.

**Naive** baseline: the same episode with robosuite's own camera observation at every control step
(``MjSim.render(camera_name="head", width=224, height=224, depth=True)`` as its camera sensor calls
it) at its default render settings (full visual meshes, MSAA, shadows), on a model compiled from the
scene's own MJCF without the project's render settings. Its render time per control step is measured
on (at most ``--naive-samples``) states of the episode; naive episode = ours - our render + steps x
that.

**Workers**: ``fino_sim.data.generate`` (what ``fino-sim generate`` runs) in a subprocess, with 1 and
2 workers, ``--worker-n`` episodes per task into a temporary folder; episodes per minute from its
summary (wall time from start to the last commit, worker start-up and env builds included), and the
peak resident memory (VmHWM, polled from /proc every 0.2 s) of the generate process and of each worker.
"""
from __future__ import annotations

import argparse
import functools
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import xml.etree.ElementTree as ET
from collections import defaultdict
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import fino_sim  # noqa: F401  (EGL before MuJoCo)

# isort: split
import mujoco
import numpy as np

from fino_sim.config import CROP_BOX, DEFAULT_ROBOT, ROBOTS, TASKS
from fino_sim.data import layout, writer
from fino_sim.rollout import episode_from_env, make_env

CATEGORIES = ("physics", "contacts", "render", "audio", "write")
#: The state a substep starts from (time, qpos, qvel, act, ..., and the solver's warm start) ...
PHYS_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS | mujoco.mjtState.mjSTATE_WARMSTART
#: ... and what the controller sets during the substep (ctrl, applied forces, mocap, eq_active).
USER_SPEC = mujoco.mjtState.mjSTATE_USER


# ----------------------------------------------------------------------------- exclusive timers
class Clock:
    """Exclusive wall time per category: a call timed inside another timed call counts only for its own."""

    def __init__(self):
        self.totals: dict[str, float] = defaultdict(float)
        self._stack: list[list] = []

    def reset(self) -> None:
        self.totals.clear()
        self._stack.clear()

    @contextmanager
    def section(self, cat: str):
        self._stack.append([cat, time.perf_counter(), 0.0])
        try:
            yield
        finally:
            name, t0, inner = self._stack.pop()
            dt = time.perf_counter() - t0
            self.totals[name] += dt - inner
            if self._stack:
                self._stack[-1][2] += dt

    def wrap(self, cat: str, fn):
        @functools.wraps(fn)
        def timed(*args, **kwargs):
            with self.section(cat):
                return fn(*args, **kwargs)
        return timed


CLOCK = Clock()


def install_probes() -> None:
    """Wrap (in this process) the methods that do each part of an episode; see the module docstring."""
    from fino_sim.sensors import audio as audio_mod
    from fino_sim.sensors import camera as camera_mod
    from fino_sim.sensors import contacts as contacts_mod

    targets = [
        (contacts_mod.ContactLogger, ("__init__", "record", "prime", "_flush", "to_arrays"), "contacts"),
        (audio_mod.AudioStream, ("__init__", "advance", "finish"), "audio"),
        (audio_mod.RobotSoundLog, ("append",), "audio"),
    ]
    for cls, names, cat in targets:
        for name in names:
            if hasattr(cls, name):
                setattr(cls, name, CLOCK.wrap(cat, getattr(cls, name)))
    render = camera_mod.RGBDCamera.render

    @functools.wraps(render)
    def timed_render(self, *args, **kwargs):
        if RECORDER.active and self.data is RECORDER.data:
            with CLOCK.section("bench"):
                RECORDER.frames.append(_get_state(RECORDER.model, self.data, PHYS_SPEC))
        with CLOCK.section("render"):
            return render(self, *args, **kwargs)

    camera_mod.RGBDCamera.render = timed_render


def _get_state(m, d, spec) -> np.ndarray:
    out = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, out, spec)
    return out


# ----------------------------------------------------------------------------- state recording
@dataclass
class StateRecorder:
    """States of one episode: before the first substep, after every substep, at every frame and control step."""

    active: bool = False
    model: object = None
    data: object = None
    start: np.ndarray | None = None
    phys: list = field(default_factory=list)
    user: list = field(default_factory=list)
    frames: list = field(default_factory=list)
    controls: list = field(default_factory=list)

    def begin(self, env) -> None:
        """Before reset: frames are saved from now on (reset renders the first one)."""
        self.model, self.data = env.scene.sim.model._model, env.scene.sim.data._data
        self.start, self.phys, self.user, self.frames, self.controls = None, [], [], [], []
        self.active = True

    def after_reset(self, env) -> None:
        """Save the state the first substep starts from and hook the scene's substep hook."""
        scene, m, d = env.scene, self.model, self.data
        with CLOCK.section("bench"):
            self.start = _get_state(m, d, PHYS_SPEC)
        inner = scene.substep_hook
        inner = getattr(inner, "bench_inner", inner)   # an env that keeps its hook across resets: wrap it once

        def hook():
            if inner is not None:
                inner()
            with CLOCK.section("bench"):
                self.phys.append(_get_state(m, d, PHYS_SPEC))
                self.user.append(_get_state(m, d, USER_SPEC))

        hook.bench_inner = inner
        scene.substep_hook = hook

    def control_step(self) -> None:
        with CLOCK.section("bench"):
            self.controls.append(_get_state(self.model, self.data, PHYS_SPEC))

    def end(self) -> None:
        self.active = False


RECORDER = StateRecorder()


# ----------------------------------------------------------------------------- the limit
def replay_steps(m, rec: StateRecorder) -> tuple[float, float]:
    """(seconds in mj_step, largest |qpos| difference to the episode) for the recorded substeps."""
    d = mujoco.MjData(m)
    nq, total, err = m.nq, 0.0, 0.0
    before = rec.start
    for after, user in zip(rec.phys, rec.user, strict=True):
        mujoco.mj_setState(m, d, before, PHYS_SPEC)
        mujoco.mj_setState(m, d, user, USER_SPEC)
        t0 = time.perf_counter()
        mujoco.mj_step(m, d)
        total += time.perf_counter() - t0
        err = max(err, float(np.max(np.abs(d.qpos - after[1:1 + nq]))))   # FULLPHYSICS: time, qpos, ...
        before = after
    return total, err


class LimitCamera:
    """The env's head camera settings on a separate MjData: renders saved states without touching the env."""

    def __init__(self, env):
        from fino_sim.sensors.camera import RGBDCamera

        self.model = env.scene.sim.model._model
        self.data = mujoco.MjData(self.model)
        h, w = env.recorder.frame_shape
        crop = None if env.sensors.size == 640 else CROP_BOX
        self.camera = RGBDCamera(self.model, self.data, "head", h, w, crop=crop, noise=False)

    def time_frames(self, states) -> float:
        total = 0.0
        for k, s in enumerate([states[0]] + list(states)):   # the first, again, untimed: a warm-up render
            mujoco.mj_setState(self.model, self.data, s, PHYS_SPEC)
            mujoco.mj_forward(self.model, self.data)
            t0 = time.perf_counter()
            self.camera.render_metric()
            if k > 0:
                total += time.perf_counter() - t0
        return total

    def close(self) -> None:
        self.camera.close()


def write_raw(folder: Path, ep) -> float:
    """Seconds to write the episode's files directly (same formats and settings as the writer)."""
    import soundfile
    import tifffile
    from PIL import Image

    t0 = time.perf_counter()
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    for i, (rgb, depth, t) in enumerate(zip(ep.rgb, ep.depth, ep.timestamps, strict=True)):
        name = layout.frame_name(i)
        Image.fromarray(rgb).save(folder / "rgb" / f"{name}.png", format="PNG",
                                  compress_level=writer.PNG_COMPRESS_LEVEL)
        (folder / "rgb" / f"{name}.txt").write_text(f"{float(t):.6f}\n")
        tifffile.imwrite(folder / "depth" / f"{name}.tiff", depth, **writer.DEPTH_TIFF_ARGS)
    if ep.audio is not None:
        soundfile.write(folder / "audio.wav", np.clip(ep.audio, -1, 1), layout.SAMPLE_RATE, subtype="PCM_16",
                        format="WAV")
    (folder / "meta.json").write_text(writer.dumps(ep.summary(), indent=1))
    return time.perf_counter() - t0


# ----------------------------------------------------------------------------- the naive baseline
class NaiveCamera:
    """robosuite's camera observation (``MjSim.render``) at its default render settings on the scene's MJCF."""

    def __init__(self, env, size: int):
        from robosuite.utils.binding_utils import MjRenderContextOffscreen, MjSim

        root = ET.fromstring(env.scene.model.get_xml())
        for q in root.iter("quality"):     # the project's offsamples=0 removed: MuJoCo's default MSAA
            q.attrib.pop("offsamples", None)
        self.sim = MjSim(mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode")))
        self.env_model = env.scene.sim.model._model
        self.model, self.data = self.sim.model._model, self.sim.data._data
        if (self.model.nq, self.model.nv, self.model.ngeom) != (self.env_model.nq, self.env_model.nv,
                                                                 self.env_model.ngeom):
            raise RuntimeError("naive model differs from the env's model (nq, nv, ngeom)")
        MjRenderContextOffscreen(self.sim, device_id=-1)
        self.size = size

    def close(self) -> None:
        """Free the GL context now: robosuite's EGL module terminates the display at exit, before later frees."""
        self.sim.free()

    def _sync_visuals(self) -> None:
        """Per-episode looks of the env's model (table tint, lights, camera jitter, resized boxes)."""
        src, dst = self.env_model, self.model
        for name in ("geom_rgba", "geom_matid", "light_diffuse", "light_pos", "cam_pos", "cam_quat"):
            getattr(dst, name)[:] = getattr(src, name)
        prim = src.geom_type != mujoco.mjtGeom.mjGEOM_MESH
        dst.geom_size[prim] = src.geom_size[prim]

    def time_steps(self, states) -> float:
        """Mean seconds of one camera observation (RGB + depth) over ``states``."""
        self._sync_visuals()
        total = 0.0
        for k, s in enumerate([states[0]] + list(states)):   # the first, again, untimed: a warm-up render
            mujoco.mj_setState(self.model, self.data, s, PHYS_SPEC)
            mujoco.mj_forward(self.model, self.data)
            t0 = time.perf_counter()
            rgb, depth = self.sim.render(camera_name="head", width=self.size, height=self.size, depth=True)
            rgb, depth = rgb[::-1], np.expand_dims(depth[::-1], -1)    # as robosuite's camera sensor returns them
            if k > 0:
                total += time.perf_counter() - t0
        return total / len(states)


# ----------------------------------------------------------------------------- one episode
_HELPERS: dict = {}


def close_all() -> None:
    """Free every GL context this bench made (its cameras, the envs') while EGL is still up."""
    from fino_sim import rollout

    for helper in _HELPERS.values():
        helper.close()
    _HELPERS.clear()
    for env in rollout._ENV_CACHE.values():
        env.close()
    rollout._ENV_CACHE.clear()


def _helper(kind: str, env, factory):
    key = (kind, id(env))
    if key not in _HELPERS:
        _HELPERS[key] = factory()
    return _HELPERS[key]


def measure_episode(robot: str, task: str, seed: int, out: Path, limit: bool, naive: bool,
                    naive_samples: int, domain: str = "failure") -> dict:
    env = make_env(task, robot=robot, size=224, fps=10.0, audio=True, domain=domain)
    env.reset(seed=seed)              # warm: the camera's GL context is made on the first reset
    CLOCK.reset()
    RECORDER.begin(env)
    t0 = time.perf_counter()
    with CLOCK.section("physics"):
        env.reset(seed=seed)
        RECORDER.after_reset(env)
        steps = 0
        while True:
            _, _, terminated, truncated, info = env.step(env.expert_action())
            RECORDER.control_step()
            steps += 1
            if terminated or truncated:
                break
    RECORDER.end()
    with CLOCK.section("write"):
        ep = episode_from_env(env, task, seed, None, info)
        if not ep.invalid:
            writer.stage_episode(out, ep, 1)
    wall = time.perf_counter() - t0
    parts = {c: CLOCK.totals.get(c, 0.0) for c in CATEGORIES}
    bench = CLOCK.totals.get("bench", 0.0)
    row = {"robot": robot, "task": task, "domain": env.domain.name, "seed": seed, "steps": steps,
           "frames": len(ep.timestamps),
           "label": ep.label, "invalid": ep.invalid, "episode_s": wall - bench, "bench_overhead_s": bench,
           **{f"{c}_s": v for c, v in parts.items()}}
    audio = (ep.randomization or {}).get("audio", {})
    row.update(audio_clipped_samples=audio.get("clipped_samples"), audio_over_budget=audio.get("over_budget"),
               audio_peak_dbfs=audio.get("peak_dbfs"))
    n_sub = int(round(env.dt / env.scene.model_timestep))
    row["substeps"] = len(RECORDER.phys)
    row["substeps_expected"] = steps * n_sub
    if limit:
        m = env.scene.sim.model._model
        step_s, err = replay_steps(m, RECORDER)
        cam = _helper("limit_cam", env, lambda: LimitCamera(env))
        render_s = cam.time_frames(RECORDER.frames)
        write_s = write_raw(out / "raw", ep)
        total = step_s + render_s + write_s
        row.update(limit_step_s=step_s, limit_render_s=render_s, limit_write_s=write_s, limit_s=total,
                   replay_err=err, ratio=row["episode_s"] / total)
    if naive:
        cam = _helper("naive_cam", env, lambda: NaiveCamera(env, 224))
        idx = np.unique(np.linspace(0, len(RECORDER.controls) - 1, min(naive_samples, len(RECORDER.controls)))
                        .astype(int))
        per_step = cam.time_steps([RECORDER.controls[i] for i in idx])
        naive_s = row["episode_s"] - parts["render"] + steps * per_step
        row.update(naive_ms_per_step=1000 * per_step, naive_s=naive_s, naive_ratio=naive_s / row["episode_s"])
    shutil.rmtree(out, ignore_errors=True)
    return row


# ----------------------------------------------------------------------------- workers
_CHILD = r"""
import json, sys
from fino_sim.data.generate import GenerateConfig, generate
summary = generate(GenerateConfig(**json.loads(sys.argv[1])), progress=False)
print("BENCH_SUMMARY " + json.dumps(summary))
"""


def _status(pid: int) -> dict:
    out = {}
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key in ("VmHWM", "VmRSS", "PPid"):
                    out[key] = int(value.split()[0])
    except OSError:
        pass
    return out


def _cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def _descendants(root: int) -> list[int]:
    parent = {}
    for name in os.listdir("/proc"):
        if name.isdigit():
            ppid = _status(int(name)).get("PPid")
            if ppid is not None:
                parent[int(name)] = ppid
    found, frontier = [], [root]
    while frontier:
        p = frontier.pop()
        kids = [c for c, pp in parent.items() if pp == p]
        found += kids
        frontier += kids
    return found


def run_generate(config: dict, env_vars: dict) -> dict:
    """Run generate in a subprocess; return its summary, wall time and the peak RSS (MB) of it and its workers."""
    proc = subprocess.Popen([sys.executable, "-c", _CHILD, json.dumps(config)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env_vars)
    peaks: dict[int, int] = {}
    roles: dict[int, str] = {}
    stop = threading.Event()

    def poll():
        while not stop.is_set():
            for pid in [proc.pid] + _descendants(proc.pid):
                hwm = _status(pid).get("VmHWM")
                if hwm is not None:
                    peaks[pid] = max(peaks.get(pid, 0), hwm)
                    if roles.get(pid) != "worker":   # a child shows its parent's command line until its exec
                        roles[pid] = ("generate" if pid == proc.pid else "worker" if "spawn_main" in _cmdline(pid)
                                      else "other")
            stop.wait(0.2)

    t0 = time.perf_counter()
    thread = threading.Thread(target=poll, daemon=True)
    thread.start()
    stdout, stderr = proc.communicate()
    wall = time.perf_counter() - t0
    stop.set()
    thread.join()
    if proc.returncode != 0:
        raise RuntimeError(f"generate {config} failed ({proc.returncode}):\n{stderr[-3000:]}")
    line = next(ln for ln in stdout.splitlines() if ln.startswith("BENCH_SUMMARY "))
    summary = json.loads(line.split(" ", 1)[1])
    workers = sorted((peaks[p] / 1024 for p, r in roles.items() if r == "worker"), reverse=True)
    return {"summary": summary, "process_wall_s": wall, "generate_mb": peaks.get(proc.pid, 0) / 1024,
            "worker_mb": workers}


def measure_workers(robot: str, tasks: list[str], n: int, counts: list[int], domain: str = "failure") -> list[dict]:
    rows = []
    env_vars = dict(os.environ, OMP_NUM_THREADS="1")
    for w in counts:
        out = Path(tempfile.mkdtemp(prefix=f"gen_bench_{robot}_{w}w_"))
        try:
            cfg = {"tasks": tasks, "n": n, "out": str(out), "workers": w, "robot": robot, "seed": 0, "domain": domain}
            r = run_generate(cfg, env_vars)
        finally:
            shutil.rmtree(out, ignore_errors=True)
        s = r["summary"]
        # with 1 worker generate runs the episodes in its own process: that process is the worker
        worker_mb = r["worker_mb"] or [r["generate_mb"]]
        rows.append({"robot": robot, "tasks": tasks, "domain": domain, "episodes": s["generated"], "workers": w,
                     "wall_s": s["wall_s"], "process_wall_s": r["process_wall_s"],
                     "episodes_per_min": s["episodes_per_min"], "generate_mb": r["generate_mb"],
                     "worker_mb": worker_mb})
    base = next((r["episodes_per_min"] for r in rows if r["workers"] == 1), None)
    for r in rows:
        r["speedup"] = r["episodes_per_min"] / base if base else math.nan
    return rows


# ----------------------------------------------------------------------------- tables
def _f(v, fmt="{:.2f}") -> str:
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else fmt.format(v)


def episode_table(rows: list[dict]) -> str:
    head = ("| robot | task | domain | steps | frames | episode s | physics | contacts | render | audio | write | "
            "limit s (step + render + write) | episode / limit | naive s | naive / ours |")
    lines = [head, "|" + "---|" * 3 + "---:|" * (head.count("|") - 4)]
    for r in rows:
        limit = ("n/a" if "limit_s" not in r else
                 f"{r['limit_s']:.2f} ({r['limit_step_s']:.2f} + {r['limit_render_s']:.2f} + {r['limit_write_s']:.2f})")
        lines.append(
            f"| {r['robot']} | {r['task']} | {r['domain']} | {r['steps']} | {r['frames']} | {r['episode_s']:.2f} | "
            f"{r['physics_s']:.2f} | {r['contacts_s']:.2f} | {r['render_s']:.2f} | {r['audio_s']:.2f} | "
            f"{r['write_s']:.2f} | {limit} | {_f(r.get('ratio'), '{:.1f}x')} | {_f(r.get('naive_s'))} | "
            f"{_f(r.get('naive_ratio'), '{:.1f}x')} |")
    return "\n".join(lines)


def worker_table(rows: list[dict]) -> str:
    lines = ["| robot | tasks | domain | episodes | workers | wall s | episodes / min | episodes / h per worker | "
             "vs 1 worker | peak RSS generate process (MB) | peak RSS per worker (MB) |",
             "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        per_worker = ", ".join(f"{v:.0f}" for v in r["worker_mb"])
        lines.append(f"| {r['robot']} | {','.join(r['tasks'])} | {r['domain']} | {r['episodes']} | {r['workers']} | "
                     f"{r['wall_s']:.1f} | {r['episodes_per_min']:.2f} | "
                     f"{60 * r['episodes_per_min'] / r['workers']:.0f} | {_f(r['speedup'], '{:.2f}x')} | "
                     f"{r['generate_mb']:.0f} | {per_worker} |")
    return "\n".join(lines)


def cost_table(rows: list[dict], domains: list[str]) -> str:
    """Per (robot, task): each domain's episode seconds and its ratio to the first domain's."""
    by = {(r["robot"], r["task"], r["domain"]): r for r in rows}
    names = list(dict.fromkeys(r["domain"] for r in rows))
    ref = names[0]
    head = "| robot | task | " + " | ".join(f"{d} s" for d in names) + " | " + " | ".join(
        f"{d} / {ref}" for d in names[1:]) + " |"
    lines = [head, "|---|---|" + "---:|" * (2 * len(names) - 1)]
    for robot, task in dict.fromkeys((r["robot"], r["task"]) for r in rows):
        cells = [by.get((robot, task, d)) for d in names]
        secs = [_f(c["episode_s"]) if c else "n/a" for c in cells]
        base = cells[0]["episode_s"] if cells[0] else None
        ratios = [_f(c["episode_s"] / base, "{:.2f}x") if c and base else "n/a" for c in cells[1:]]
        lines.append(f"| {robot} | {task} | " + " | ".join(secs) + " | " + " | ".join(ratios) + " |")
    return "\n".join(lines)


def _mean_rows(rows: list[dict]) -> list[dict]:
    """One row per (robot, task, domain): numeric fields averaged over seeds."""
    groups: dict = defaultdict(list)
    for r in rows:
        groups[(r["robot"], r["task"], r["domain"])].append(r)
    out = []
    for (robot, task, domain), rs in groups.items():
        row = {"robot": robot, "task": task, "domain": domain}
        for k in rs[0]:
            if k in ("robot", "task", "domain"):
                continue
            vals = [r[k] for r in rs if k in r]
            if vals and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
                row[k] = float(np.mean(vals)) if k not in ("steps", "frames") else int(round(np.mean(vals)))
            else:
                row[k] = vals[0] if len(vals) == 1 else vals
        out.append(row)
    return out


# ----------------------------------------------------------------------------- main
def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robots", nargs="+", default=list(ROBOTS), choices=ROBOTS)
    ap.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0], help="episode seeds per (robot, task), averaged")
    ap.add_argument("--skip-episodes", action="store_true", help="no per-episode split (workers only)")
    ap.add_argument("--skip-limit", action="store_true", help="no raw mj_step / render / write replay")
    ap.add_argument("--skip-naive", action="store_true", help="no robosuite camera baseline")
    ap.add_argument("--naive-samples", type=int, default=60,
                    help="control-step states rendered for the naive baseline's time per step")
    ap.add_argument("--skip-workers", action="store_true", help="no 1- vs 2-worker generate runs")
    ap.add_argument("--worker-robots", nargs="+", choices=ROBOTS,
                    help=f"robots of the worker runs (default: {DEFAULT_ROBOT} if in --robots, else the first)")
    ap.add_argument("--worker-tasks", nargs="+", choices=list(TASKS),
                    help="tasks of the worker runs (default: --tasks)")
    ap.add_argument("--worker-n", type=int, default=3,
                    help="episodes per task in each worker run (each worker also builds every task's env once)")
    ap.add_argument("--workers", nargs="+", type=int, default=[1, 2], help="worker counts to run")
    ap.add_argument("--domain", nargs="+", default=["failure"], metavar="NAME",
                    help="domains to measure (presets or .toml/.json files); with several, a cost table vs the first")
    ap.add_argument("--json", help="also write every measured figure to this JSON file")
    args = ap.parse_args(argv)
    if args.worker_n < 1 or args.naive_samples < 2:
        ap.error("--worker-n must be >= 1 and --naive-samples >= 2")
    report: dict = {"load_avg_start": os.getloadavg(), "cpus": os.cpu_count()}
    print(f"load average at start: {', '.join(f'{v:.2f}' for v in os.getloadavg())} ({os.cpu_count()} cores)",
          flush=True)
    try:
        _run(args, report)
    finally:
        close_all()
    report["load_avg_end"] = os.getloadavg()
    print(f"\nload average at end: {', '.join(f'{v:.2f}' for v in os.getloadavg())}")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1, default=float) + "\n")


def _run(args, report: dict) -> None:
    if not args.skip_episodes:
        install_probes()
        rows = []
        for robot in args.robots:
            for task in args.tasks:
                for domain in args.domain:
                    for seed in args.seeds:
                        out = Path(tempfile.mkdtemp(prefix="gen_bench_ep_"))
                        r = measure_episode(robot, task, seed, out, not args.skip_limit, not args.skip_naive,
                                            args.naive_samples, domain)
                        rows.append(r)
                        print(f"  {robot} {task} {r['domain']} seed {seed}: {r['episode_s']:.2f} s, "
                              f"{r['steps']} steps"
                              + (f", limit {r['limit_s']:.2f} s" if "limit_s" in r else ""), flush=True)
                    close_all()   # one env (and its bench cameras) alive at a time
        report["episodes"] = rows
        table = _mean_rows(rows)
        print(f"\nEpisode wall seconds (224x224 RGB-D at 10 fps + audio, no injection, seeds "
              f"{','.join(map(str, args.seeds))}, warm env, one process):\n")
        print(episode_table(table))
        if len(args.domain) > 1:
            print(f"\nCost of each domain against {table[0]['domain']} (episode seconds, same seeds, one run):\n")
            print(cost_table(table, args.domain))
        over = max(r["bench_overhead_s"] for r in rows)
        err = max((r.get("replay_err", 0.0) for r in rows), default=0.0)
        odd = [f"{r['robot']} {r['task']}" for r in rows if r["substeps"] != r["substeps_expected"]]
        print(f"\nbench bookkeeping left out: at most {over:.2f} s per episode; replayed mj_step vs the episode: "
              f"max |qpos| difference {err:.1e}"
              + (f"; WARNING: the substep hook did not run at every substep in {', '.join(odd)} "
                 "(the step limit covers only the substeps it saw)" if odd else ""))
    if not args.skip_workers:
        wrows = []
        robots = args.worker_robots or [DEFAULT_ROBOT if DEFAULT_ROBOT in args.robots else args.robots[0]]
        for robot in robots:
            tasks = args.worker_tasks or args.tasks
            print(f"\ngenerate {robot} {','.join(tasks)}, {args.worker_n} per task, workers {args.workers} ...",
                  flush=True)
            for domain in args.domain:
                wrows += measure_workers(robot, tasks, args.worker_n, args.workers, domain)
        report["workers"] = wrows
        print(f"\nfino_sim.data.generate ({args.worker_n} episodes per task, 224x224, audio, cold start: worker "
              "start-up and env builds included):\n")
        print(worker_table(wrows))


if __name__ == "__main__":
    main()
