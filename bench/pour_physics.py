"""Raw MuJoCo stepping cost of one pour episode: today's compiled settings against the tuned ones.

    python bench/pour_physics.py                                   # Baxter, seed 0: compiled vs tuned
    python bench/pour_physics.py --seed 3 --failure collision
    python bench/pour_physics.py --candidate solver=Newton,iterations=20 --candidate wall_table_every=4

Each variant is a :class:`fino_sim.envs.pour.PourPhysics`: ``compiled`` (the settings the scene
compiles with: robosuite's options, every cup wall segment on the table), ``tuned`` (the
``TUNED_PHYSICS``) and any ``--candidate`` (``field=value`` pairs over the tuned
settings). For each variant the script runs one episode (``render=False, audio=False``,
``env.step(env.expert_action())``), saving the integration state just before every physics
substep's ``mj_step2`` (the controller has set ``ctrl`` by then). Then it times raw ``mujoco.mj_step``
from those states, the variants interleaved over ``--repeats`` rounds (the best round counts, so that
load on the other core shows less), and prints per control step: raw ms, contacts per geom-pair
class, constraint rows, solver iterations (summed over islands) and the split of a step into
position stage (kinematics, collision, constraint build), constraint solve and the rest; and per
episode: wall seconds of the env steps, raw seconds, the outcome and where the beads ended.
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

import fino_sim  # noqa: F401  (EGL before MuJoCo)
from fino_sim import FailureSpec
from fino_sim.config import ROBOTS
from fino_sim.envs.pour import COMPILED_PHYSICS, TUNED_PHYSICS, PourEnv, PourPhysics

STATE = mujoco.mjtState.mjSTATE_INTEGRATION


def parse_candidate(text: str) -> PourPhysics:
    """``solver=Newton,iterations=20`` -> the tuned settings with those fields replaced."""
    fields = {f.name: f.type for f in dataclasses.fields(PourPhysics)}
    changes = {}
    for item in filter(None, text.split(",")):
        key, sep, value = item.partition("=")
        if not sep or key not in fields:
            raise argparse.ArgumentTypeError(f"--candidate: expected field=value with field one of {sorted(fields)}, "
                                             f"got {item!r}")
        default = getattr(TUNED_PHYSICS, key)
        if value.lower() == "none":
            changes[key] = None
        elif isinstance(default, bool):
            changes[key] = value.lower() in ("1", "true", "yes", "on")
        elif isinstance(default, str):
            changes[key] = value
        else:
            changes[key] = float(value) if isinstance(default, float) or "." in value or "e" in value else int(value)
    return dataclasses.replace(TUNED_PHYSICS, **changes)


def geom_classes(env: PourEnv) -> np.ndarray:
    """A class name per geom: bead, src_wall/bottom/tab, dst_wall/bottom, table, floor, finger, robot, other."""
    m = env.scene.sim.model._model
    cls = np.array(["other"] * m.ngeom, dtype=object)
    for g in range(m.ngeom):
        b = int(m.geom_bodyid[g])
        name = m.body(b).name
        if name.startswith("bead"):
            cls[g] = "bead"
        elif name in ("src", "dst"):
            gname = m.geom(g).name
            cls[g] = f"{name}_" + ("bottom" if gname.endswith("bottom") else "tab" if gname.endswith("tab") else "wall")
        elif name == "table":
            cls[g] = "table"
        elif b == 0:
            cls[g] = "floor"
        elif b in set(env.finger_bodies.tolist()):
            cls[g] = "finger"
        elif b in set(env.robot_bodies.tolist()):
            cls[g] = "robot"
    return cls


def run_episode(env: PourEnv, seed: int, failure: FailureSpec | None) -> dict:
    """One episode; the state before every substep's mj_step2, contact classes and solver stats per substep."""
    m, d = env.scene.sim.model._model, env.scene.sim.data._data
    cls = geom_classes(env)
    states, pairs, nefc, niter, nisland = [], [], [], [], []
    sim = env.scene.sim
    step2 = type(sim).step2

    def recording_step2():
        state = np.empty(mujoco.mj_stateSize(m, STATE))
        mujoco.mj_getState(m, d, state, STATE)
        states.append(state)
        step2(sim)
        n = d.ncon
        a, b = cls[d.contact.geom1[:n]], cls[d.contact.geom2[:n]]
        pairs.append([f"{x}-{y}" if x <= y else f"{y}-{x}" for x, y in zip(a, b, strict=True)])
        nefc.append(d.nefc)
        k = max(d.nisland, 1)
        niter.append(int(d.solver_niter[:k].sum()))
        nisland.append(d.nisland)

    sim.step2 = recording_step2
    src = env.scene.body_ids["src"]
    grip_ref, grip_rot, grip_shift = None, 0.0, 0.0
    try:
        env.reset(seed=seed, options={"failure": failure})
        wall, steps = 0.0, 0
        while True:
            a = env.expert_action()
            t = time.perf_counter()
            _, _, term, trunc, info = env.step(a)
            wall += time.perf_counter() - t
            steps += 1
            # how far the cup turns and shifts in the fingers while they hold it (from the first held step)
            if env._finger_contact(src, env.bead_ids)[0]:
                r_eef = env.eef_rot()
                rel = (r_eef.inv() * Rotation.from_matrix(env.scene.body_xmat("src")),
                       r_eef.inv().apply(env.scene.body_pos("src") - env.eef_pos()))
                grip_ref = grip_ref or rel
                grip_rot = max(grip_rot, float(np.degrees((grip_ref[0].inv() * rel[0]).magnitude())))
                grip_shift = max(grip_shift, float(np.linalg.norm(rel[1] - grip_ref[1])))
            if term or trunc:
                break
    finally:
        del sim.step2
    return {"states": states, "pairs": pairs, "nefc": np.array(nefc), "niter": np.array(niter),
            "nisland": np.array(nisland), "wall_s": wall, "steps": steps, "info": info,
            "counts": dict(env.pour_counts) if hasattr(env, "pour_counts") else {},
            "dst": (round(env._dst.max_disp, 4), round(env._dst.max_tilt, 1)),
            "grip": (round(grip_rot, 1), round(1000 * grip_shift, 1))}


def time_raw(runs: list, stride: int, chunks: int = 50) -> dict:
    """CPU seconds (this thread's) of raw mj_step over each variant's saved states, scaled to all of them.

    The variants take turns chunk by chunk (the k-th fiftieth of every episode, then the next), so
    that a change of load on the machine falls on all of them alike; thread CPU time leaves out the
    time the process waits for a core.
    """
    work = []
    for name, _, env, ep in runs:
        m = env.scene.sim.model._model
        sel = ep["states"][::stride]
        work.append((name, m, mujoco.MjData(m), sel, len(ep["states"]) / len(sel)))
    total = {name: 0.0 for name, *_ in work}
    for k in range(chunks):
        for name, m, d, sel, _ in work:
            n = len(sel)
            for s in sel[k * n // chunks:(k + 1) * n // chunks]:
                mujoco.mj_setState(m, d, s, STATE)
                t = time.thread_time()
                mujoco.mj_step(m, d)
                total[name] += time.thread_time() - t
    return {name: total[name] * scale for name, _, _, _, scale in work}


def time_split(env: PourEnv, states: list, stride: int) -> dict:
    """Seconds per stage of mj_step, from the same states: position stage (of it: collision), solve, rest."""
    m = env.scene.sim.model._model
    d = mujoco.MjData(m)
    out = dict.fromkeys(("position", "collision", "solve", "step"), 0.0)
    for s in states[::stride]:
        mujoco.mj_setState(m, d, s, STATE)
        t0 = time.thread_time()
        mujoco.mj_fwdPosition(m, d)
        t1 = time.thread_time()
        mujoco.mj_fwdVelocity(m, d)
        mujoco.mj_fwdActuation(m, d)
        mujoco.mj_fwdAcceleration(m, d)
        t2 = time.thread_time()
        mujoco.mj_fwdConstraint(m, d)
        t3 = time.thread_time()
        out["position"] += t1 - t0
        out["solve"] += t3 - t2
        mujoco.mj_setState(m, d, s, STATE)
        t4 = time.thread_time()
        mujoco.mj_step(m, d)
        out["step"] += time.thread_time() - t4
        mujoco.mj_setState(m, d, s, STATE)
        mujoco.mj_kinematics(m, d)
        t5 = time.thread_time()
        mujoco.mj_collision(m, d)
        out["collision"] += time.thread_time() - t5
    scale = len(states) / len(states[::stride])
    return {k: v * scale for k, v in out.items()}


def contact_table(pairs: list, n_sub: int) -> dict:
    """Mean contacts per substep per pair class."""
    from collections import Counter

    c = Counter(p for step in pairs for p in step)
    return {k: v / max(len(pairs), 1) for k, v in sorted(c.items(), key=lambda kv: -kv[1])}


def describe(p: PourPhysics) -> str:
    base = dataclasses.asdict(COMPILED_PHYSICS)
    diff = {k: v for k, v in dataclasses.asdict(p).items() if base[k] != v}
    return ", ".join(f"{k}={v}" for k, v in diff.items()) or "as compiled"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robot", default="Baxter", choices=ROBOTS)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--failure", default=None, help="inject this mode at severity 1.0 (default: a clean pour)")
    ap.add_argument("--candidate", action="append", type=parse_candidate, default=[],
                    help="field=value,... over the tuned settings (repeatable)")
    ap.add_argument("--no-tuned", action="store_true", help="leave the tuned settings out (candidates only)")
    ap.add_argument("--repeats", type=int, default=1, help="timing rounds; the fastest counts")
    ap.add_argument("--stride", type=int, default=1, help="time every n-th substep (scaled to all)")
    args = ap.parse_args(argv)
    failure = FailureSpec(args.failure, 1.0) if args.failure else None

    variants = [("compiled", COMPILED_PHYSICS)]
    if not args.no_tuned:
        variants.append(("tuned", TUNED_PHYSICS))
    variants += [(f"cand{i}", c) for i, c in enumerate(args.candidate, 1)]
    runs = []
    for name, phys in variants:
        env = PourEnv(robot=args.robot, render=False, audio=False, physics=phys)
        ep = run_episode(env, args.seed, failure)
        runs.append((name, phys, env, ep))
        print(f"[{name}] {describe(phys)}: {ep['steps']} steps, {len(ep['states'])} substeps, episode "
              f"{ep['wall_s']:.1f} s, label {ep['info'].get('label')} {ep['info'].get('failure_types')}", flush=True)
    raw = {name: [] for name, *_ in runs}
    for _ in range(args.repeats):
        for name, sec in time_raw(runs, args.stride).items():
            raw[name].append(sec)
    print(f"\n{args.robot} seed {args.seed}, {args.failure or 'clean'}; raw mj_step CPU seconds, best of "
          f"{args.repeats} round(s), variants interleaved (stride {args.stride}); episode s = wall seconds of "
          "env.step\n")
    ref = min(raw["compiled"])
    head = ("| variant | settings | steps | raw s | raw ms/step | speed-up | episode s | rows/substep "
            "| solver iter/substep | position % | (collision %) | solve % | outcome | in target / on table | "
            "dst disp m, tilt deg | cup in fingers: turn deg, shift mm |")
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    splits = {}
    for name, phys, env, ep in runs:
        sp = time_split(env, ep["states"], max(args.stride, 4))
        splits[name] = sp
        best = min(raw[name])
        info = ep["info"]
        c = ep["counts"]
        print(f"| {name} | {describe(phys)} | {ep['steps']} | {best:.2f} | {1000 * best / ep['steps']:.1f} | "
              f"{ref / best:.2f}x | {ep['wall_s']:.1f} | {ep['nefc'].mean():.0f} | {ep['niter'].mean():.1f} | "
              f"{100 * sp['position'] / sp['step']:.0f} | {100 * sp['collision'] / sp['step']:.0f} | "
              f"{100 * sp['solve'] / sp['step']:.0f} | {info.get('label')} {info.get('failure_types')} | "
              f"{c.get('in_target')} / {c.get('on_table')} of {c.get('beads')} | {ep['dst']} | {ep['grip']} |")
    print("\nContacts per substep by geom-pair class (mean over the episode):\n")
    tables = {name: contact_table(ep["pairs"], len(ep["states"])) for name, _, _, ep in runs}
    keys = sorted({k for t in tables.values() for k in t}, key=lambda k: -tables["compiled"].get(k, 0.0))
    print("| pair | " + " | ".join(tables) + " |")
    print("|---|" + "---:|" * len(tables))
    for k in keys:
        print(f"| {k} | " + " | ".join(f"{t.get(k, 0.0):.1f}" for t in tables.values()) + " |")
    print("| all | " + " | ".join(f"{sum(t.values()):.1f}" for t in tables.values()) + " |")


if __name__ == "__main__":
    main()
