"""Cost of the contact audio on a recorded episode: today's code against another commit's, in one run.

Run:
    python bench/bench_audio_stream.py [--task push] [--robot Baxter] [--seed 0] [--base COMMIT]
                                       [--repeats 3] [--log FILE] [--env]

The episode (expert, no rendering, audio on) is recorded once: its contact log, robot log,
duration and every state the contact logger was given are kept in ``--log`` (default: a file in the
temp folder named after task, robot and seed; ~130 MB for a 13 s Baxter push) and reused by later
runs. Then, for today's ``fino_sim.sensors`` and for the one at ``--base`` (its
``fino_sim/sensors/*.py`` read with ``git show`` and imported as a separate package), each timed in
CPU seconds, best of ``--repeats``, the two taking turns:

* offline: ``synthesize(log, robot, duration, rng)``;
* streamed: an ``AudioStream`` advanced once per 20 Hz control step, as the env does, with the log as
  it stood at each step (entries before the step's end) and the robot log growing step by step;
  the implementations take turns at every step, so that both see the same load.

It prints ms per episode second for each and the ratio base / today, and whether today's samples
equal the base's (bit for bit, or the largest difference of the float32 samples) and the stream
equals the offline render. The contact logger is replayed on the recorded states (``to_arrays``
after every control step, as the stream asks) and its logs compared. ``--env`` also runs the
episode in the env, with the base's and today's ContactLogger / AudioStream / RobotSoundLog, and
splits the CPU time into contact logging (``record``, ``prime``, ``to_arrays``) and synthesis
(``advance``, ``finish``, ``append``), after one warm-up episode, best of ``--repeats`` with the
implementations taking turns.
"""
from __future__ import annotations

import argparse
import dataclasses
import functools
import importlib
import pickle
import subprocess
import sys
import tempfile
import time
import types
from pathlib import Path

import fino_sim  # noqa: F401  (sets MUJOCO_GL before mujoco loads)

# isort: split
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CONTROL_DT = 0.05


# ---- the two implementations ---------------------------------------------------------------------
def today() -> types.SimpleNamespace:
    from fino_sim.sensors import audio, contacts
    return types.SimpleNamespace(name="today", audio=audio, contacts=contacts)


def at_commit(commit: str, folder: Path) -> types.SimpleNamespace:
    """``fino_sim/sensors`` at ``commit`` as the package ``_sensors_<commit>`` (imported from ``folder``)."""
    sha = subprocess.run(["git", "rev-parse", "--short", commit], cwd=ROOT, capture_output=True, text=True)
    if sha.returncode:
        raise SystemExit(f"bench_audio_stream: --base {commit!r} is not a commit of {ROOT}: {sha.stderr.strip()}")
    name = f"_sensors_{sha.stdout.strip()}"
    pkg = folder / name
    pkg.mkdir(parents=True, exist_ok=True)
    listing = subprocess.run(["git", "ls-tree", "--name-only", commit, "fino_sim/sensors/"], cwd=ROOT,
                             capture_output=True, text=True, check=True).stdout.split()
    for path in (p for p in listing if p.endswith(".py")):
        src = subprocess.run(["git", "show", f"{commit}:{path}"], cwd=ROOT, capture_output=True, text=True,
                             check=True)
        (pkg / Path(path).name).write_text(src.stdout)
    for mod in ("audio", "contacts"):
        if not (pkg / f"{mod}.py").exists():
            raise SystemExit(f"bench_audio_stream: {commit} has no fino_sim/sensors/{mod}.py")
    sys.path.insert(0, str(folder))
    mods = {m: importlib.import_module(f"{name}.{m}") for m in ("audio", "contacts")}
    return types.SimpleNamespace(name=f"base {sha.stdout.strip()}", **mods)


# ---- the recorded episode ------------------------------------------------------------------------
def snapshot(kind: str, data) -> tuple:
    """What ContactLogger.record / prime read of ``data``, copied."""
    d = getattr(data, "_data", data)
    c = d.contact
    return (kind, float(d.time), int(d.ncon), int(d.nefc), c.geom.copy(), c.pos.copy(), c.frame.copy(),
            c.efc_address.copy(), c.dim.copy(), d.efc_force.copy(), d.cvel.copy(), d.subtree_com.copy())


def record(task: str, robot: str, seed: int) -> dict:
    """The expert episode's logs, and every state the contact logger was given (to replay it)."""
    from fino_sim.rollout import make_env
    from fino_sim.sensors import contacts as contacts_mod

    env = make_env(task, robot=robot, render=False, audio=True)
    cls, states = contacts_mod.ContactLogger, []
    saved = cls.record, cls.prime
    cls.record = lambda self, data: (states.append(snapshot("record", data)), saved[0](self, data))[1]
    cls.prime = lambda self, data: (states.append(snapshot("prime", data)), saved[1](self, data))[1]
    try:
        env.reset(seed=seed)
        while not env.done:
            env.step(env.expert_action())
    finally:
        cls.record, cls.prime = saved
    log = env._contacts.to_arrays()
    t, q, g = env._robot_sound.to_arrays()
    return {"log": {f.name: getattr(log, f.name) for f in dataclasses.fields(log)},
            "robot": (t, q, g), "duration": float(env.time), "task": task, "robot_name": robot, "seed": seed,
            "model": env._contacts.model, "materials": dict(env._materials), "states": states,
            "substeps": int(round(env.dt / env._contacts.dt))}


def contact_log(impl, rec: dict, t_end: float = np.inf):
    """The recorded contact log as ``impl``'s ContactLog, without its entries at or after ``t_end``."""
    f = dict(rec["log"])
    i, s = f["impact_time"] < t_end, f["slide_time"] < t_end
    for k in list(f):
        if k.startswith("impact_"):
            f[k] = f[k][i]
        elif k.startswith("slide_"):
            f[k] = f[k][s]
    return impl.contacts.ContactLog(**f)


class LiveLog:
    """Stands for a live ContactLogger: one object whose ``to_arrays()`` is the log at the current step."""

    def __init__(self, logs: list):
        self.logs, self.k = logs, 0

    def to_arrays(self):
        return self.logs[self.k]


def offline(impl, rec: dict, seed: int):
    log = contact_log(impl, rec)
    robot = impl.audio.RobotSoundLog()
    for row in zip(*rec["robot"], strict=True):
        robot.append(*row)
    t0 = time.process_time()
    audio, events = impl.audio.synthesize(log, robot, rec["duration"], np.random.default_rng(seed))
    return time.process_time() - t0, audio, events


def streamed(impls: list, rec: dict, seed: int) -> list:
    """Each implementation's stream advanced once per control step; the implementations take turns
    at every step (so that both see the same load on a shared machine). Per implementation:
    (CPU seconds, audio, blocks)."""
    dur = rec["duration"]
    ends = np.arange(1, int(round(dur / CONTROL_DT)) + 1) * CONTROL_DT
    rt, rq, rg = rec["robot"]
    runs = []
    for impl in impls:
        live = LiveLog([contact_log(impl, rec, t) for t in ends])
        runs.append([impl, live, impl.audio.AudioStream(np.random.default_rng(seed)), impl.audio.RobotSoundLog(),
                     0, 0.0, []])
    for k, t in enumerate(ends):
        for run in runs if k % 2 else runs[::-1]:
            impl, live, stream, robot, n, _, blocks = run
            t0 = time.process_time()
            while n < len(rt) and rt[n] <= t + 1e-9:  # the env logs the step's speeds, then advances the stream
                robot.append(rt[n], rq[n], rg[n])
                n += 1
            live.k = k
            blocks.append(stream.advance(live, robot, t))
            run[4], run[5] = n, run[5] + time.process_time() - t0
    out = []
    for _, _, stream, _, _, spent, blocks in runs:
        t0 = time.process_time()
        audio = stream.finish(dur)[0]
        out.append((spent + time.process_time() - t0, audio, blocks))
    return out


def compare(a: np.ndarray, b: np.ndarray) -> str:
    if a.shape != b.shape:
        return f"different lengths ({len(a)} vs {len(b)})"
    if np.array_equal(a, b):
        return "identical"
    d = np.abs(a.astype(np.float64) - b.astype(np.float64))
    return f"max |difference| {d.max():.3g} ({np.count_nonzero(d)} of {len(a)} samples differ)"


def bench_replay(impls: list, rec: dict, repeats: int) -> None:
    dur = rec["duration"]
    log = rec["log"]
    print(f"{rec['task']} {rec['robot_name']} seed {rec['seed']}: {dur:.2f} s, {len(log['impact_time'])} impacts, "
          f"{len(log['slide_time'])} slide entries, {len(rec['robot'][0])} robot steps; CPU time, best of {repeats}")
    best = {(i.name, kind): np.inf for i in impls for kind in ("offline", "streamed")}
    out = {}
    for r in range(repeats):
        offlines = [offline(impl, rec, seed=r) for impl in impls]
        for impl, (t_off, audio, events), (t_str, audio_s, blocks) in zip(impls, offlines, streamed(impls, rec, r),
                                                                           strict=True):
            best[impl.name, "offline"] = min(best[impl.name, "offline"], t_off)
            best[impl.name, "streamed"] = min(best[impl.name, "streamed"], t_str)
            cat = np.concatenate(blocks)
            ok = np.array_equal(audio_s, audio) and np.array_equal(cat, audio[:len(cat)])
            out.setdefault(impl.name, []).append((audio, events, ok))
    for kind in ("offline", "streamed"):
        row = "  ".join(f"{i.name}: {1e3 * best[i.name, kind] / dur:7.1f}" for i in impls)
        ratio = (f"  (base / today {best[impls[0].name, kind] / best[impls[-1].name, kind]:.2f}x)"
                 if len(impls) > 1 else "")
        print(f"  {kind:9s} ms per episode second  {row}{ratio}")
    for impl in impls:
        print(f"  {impl.name}: stream == offline bit for bit for every seed: {all(x[2] for x in out[impl.name])}")
    if len(impls) > 1:
        base, now = out[impls[0].name], out[impls[-1].name]
        for r, (b, n) in enumerate(zip(base, now, strict=True)):
            print(f"  seed {r}: today vs base samples {compare(b[0], n[0])}; events equal: {b[1] == n[1]}")


# ---- the contact logger, replayed ----------------------------------------------------------------
class State:
    """A stand-in for MjData with the fields the contact logger reads, from a :func:`snapshot`."""

    def __init__(self, snap: tuple):
        (_, self.time, self.ncon, self.nefc, geom, pos, frame, addr, dim, self.efc_force, self.cvel,
         self.subtree_com) = snap
        self.contact = types.SimpleNamespace(geom=geom, pos=pos, frame=frame, efc_address=addr, dim=dim)


def replay_logger(impl, rec: dict, states: list):
    """The logger fed the recorded states, ``to_arrays`` after every control step (as the stream asks)."""
    logger = impl.contacts.ContactLogger(rec["model"], rec["materials"], rng=np.random.default_rng(0))
    t0, n = time.process_time(), 0
    for kind, state in states:
        if kind == "prime":
            logger.prime(state)
            continue
        logger.record(state)
        n += 1
        if n % rec["substeps"] == 0:
            logger.to_arrays()
    log = logger.to_arrays()
    return time.process_time() - t0, log


def same_log(a, b) -> bool:
    return all(np.array_equal(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))


def bench_logger(impls: list, rec: dict, repeats: int) -> None:
    states = [(s[0], State(s)) for s in rec["states"]]
    n_rec = sum(kind == "record" for kind, _ in states)
    best, logs = {}, {}
    for _ in range(repeats):
        for impl in impls:
            t, logs[impl.name] = replay_logger(impl, rec, states)
            best[impl.name] = min(best.get(impl.name, np.inf), t)
    dur = rec["duration"]
    row = "  ".join(f"{name}: {1e3 * t / dur:7.1f}" for name, t in best.items())
    ratio = f"  (base / today {best[impls[0].name] / best[impls[-1].name]:.2f}x)" if len(impls) > 1 else ""
    print(f"  contact logger, replayed ({n_rec} substeps, to_arrays per control step): ms per episode second  "
          f"{row}{ratio}")
    if len(impls) > 1:
        print(f"  contact logs equal: {same_log(logs[impls[0].name], logs[impls[-1].name])}")


# ---- in the env ----------------------------------------------------------------------------------
class Clock:
    """CPU seconds per category of the wrapped methods; a wrapped call inside another is its own category's."""

    def __init__(self):
        self.totals: dict[str, float] = {}
        self.stack: list[list] = []

    def wrap(self, cat: str, fn):
        @functools.wraps(fn)
        def timed(*args, **kwargs):
            self.stack.append([time.process_time(), 0.0])
            try:
                return fn(*args, **kwargs)
            finally:
                t0, inner = self.stack.pop()
                dt = time.process_time() - t0
                self.totals[cat] = self.totals.get(cat, 0.0) + dt - inner
                if self.stack:
                    self.stack[-1][1] += dt
        return timed


def bench_env(impls: list, task: str, robot: str, seed: int, repeats: int) -> None:
    """The episode run in the env with each implementation's logger and stream: CPU seconds per part."""
    from fino_sim.rollout import make_env
    from fino_sim.sensors import audio as audio_mod
    from fino_sim.sensors import contacts as contacts_mod

    env = make_env(task, robot=robot, render=False, audio=True)
    saved = (audio_mod.AudioStream, audio_mod.RobotSoundLog, contacts_mod.ContactLogger)

    def episode(impl) -> tuple:
        clock = Clock()
        logger = type("ContactLogger", (impl.contacts.ContactLogger,), {})
        for name in ("record", "prime", "to_arrays"):
            setattr(logger, name, clock.wrap("contacts", getattr(logger, name)))
        stream = type("AudioStream", (impl.audio.AudioStream,), {})
        for name in ("__init__", "advance", "finish"):
            setattr(stream, name, clock.wrap("audio", getattr(stream, name)))
        robot_log = type("RobotSoundLog", (impl.audio.RobotSoundLog,), {})
        robot_log.append = clock.wrap("audio", robot_log.append)
        audio_mod.AudioStream, audio_mod.RobotSoundLog, contacts_mod.ContactLogger = stream, robot_log, logger
        try:
            t0 = time.process_time()
            env.reset(seed=seed)
            while not env.done:
                env.step(env.expert_action())
            total = time.process_time() - t0
        finally:
            audio_mod.AudioStream, audio_mod.RobotSoundLog, contacts_mod.ContactLogger = saved
        return total, clock.totals, env.recorder.audio.copy(), env.time

    episode(impls[-1])  # warm-up: the env's first episode after it is built is slower
    results: dict = {}
    for _ in range(repeats):
        for impl in impls:
            total, parts, audio, t = episode(impl)
            best = results.get(impl.name)
            results[impl.name] = (min(total, best[0]) if best else total,
                                  {k: min(v, best[1].get(k, v)) if best else v for k, v in parts.items()}, audio, t)
    print(f"in the env ({task} {robot} seed {seed}, no rendering; CPU seconds, best of {repeats}):")
    for name, (total, parts, _, t) in results.items():
        audio_s, contacts_s = parts.get("audio", 0.0), parts.get("contacts", 0.0)
        print(f"  {name}: episode {total:.2f} s for {t:.2f} s simulated; contact logging {contacts_s:.2f} s, "
              f"audio synthesis {audio_s:.2f} s ({1e3 * audio_s / t:.1f} ms per episode second)")
    if len(results) > 1:
        (_, a), (_, b) = list(results.items())[:2]
        print(f"  today vs base samples: {compare(a[2], b[2])}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="push")
    ap.add_argument("--robot", default="Baxter")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--base", default=None, help="a git commit to compare with (e.g. HEAD~3); none: today's only")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--log", type=Path, default=None, help="recorded episode (written when missing)")
    ap.add_argument("--env", action="store_true", help="also run the episode in the env with each implementation")
    a = ap.parse_args()
    if a.repeats < 1:
        ap.error(f"--repeats must be >= 1, got {a.repeats}")
    path = a.log or Path(tempfile.gettempdir()) / f"fino_audio_episode_{a.task}_{a.robot}_{a.seed}.pkl"
    rec = pickle.loads(path.read_bytes()) if path.exists() else None
    if rec is None or "states" not in rec:
        print(f"recording {a.task} {a.robot} seed {a.seed} into {path} ...", flush=True)
        rec = record(a.task, a.robot, a.seed)
        path.write_bytes(pickle.dumps(rec))
    with tempfile.TemporaryDirectory() as tmp:
        impls = ([at_commit(a.base, Path(tmp))] if a.base else []) + [today()]
        bench_replay(impls, rec, a.repeats)
        bench_logger(impls, rec, a.repeats)
        if a.env:
            bench_env(impls, a.task, a.robot, a.seed, a.repeats)


if __name__ == "__main__":
    main()
