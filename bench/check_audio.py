"""Audio figures of the envs, run by hand:  python bench/check_audio.py --seeds 20 --robot Panda

Prints: drop-onset alignment, failure-vs-twin loudness per mode, gentle placement vs drop,
MFCC/clipping checks, and the cost of contact logging and synthesis measured in this run.

``--pairs`` instead runs every (task, intent) pair (clean and every mode at severity 1, pour collision
included) over ``--seeds`` seeds and prints per pair: clipped episodes, episodes over the acoustic
energy budget, the loudest 300 ms window (median, range), impacts per episode, the acceptance
checks of the audio levels, and per (robot, task) the clean episodes with a robot-contact violation
(validate's rule; records without the field are counted as not logged). ``--log FILE`` keeps one
JSON line per episode and resumes from it:

    python bench/check_audio.py --pairs --seeds 20 --robot Panda --log runs/audio_budget/pairs_panda.jsonl
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

import fino_sim  # noqa: F401  (EGL before MuJoCo)
from fino_sim import FailureSpec, run_episode
from fino_sim.config import MODES, TASKS
from fino_sim.rollout import make_env
from fino_sim.sensors import SAMPLE_RATE
from fino_sim.sensors import audio_checks as ac
from fino_sim.validate import robot_contact_violations

#: An episode clips too much above this share of its samples (|mix| > 1 before the clip).
MAX_CLIP_SHARE = 1e-4
#: No pair's median loudest 300 ms may stand more than this above the median place drop's.
MAX_ABOVE_DROP_DB = 10.0


def pair_record(task: str, mode, seed: int, robot: str) -> dict:
    """One episode's audio figures (physics and audio, no rendering)."""
    t0 = time.perf_counter()
    ep = run_episode(task, seed, None if mode is None else FailureSpec(mode, 1.0), robot=robot, render=False)
    au = ep.randomization.get("audio", {})
    db, t_loud = ac.loudest_window_db(ep.audio, ep.sample_rate) if ep.audio is not None else (None, None)
    return {"task": task, "mode": mode or "none", "seed": seed, "robot": robot, "label": ep.label,
            "failure_types": list(ep.failure_types), "invalid": bool(ep.invalid),
            "n_impacts": au.get("n_impacts"), "peak_dbfs": au.get("peak_dbfs"),
            "clipped_samples": au.get("clipped_samples"), "clip_fraction": au.get("clip_fraction"),
            "loudest_300ms_dbfs": db, "loudest_at_s": t_loud,
            "radiated_energy_j": au.get("radiated_energy_j"), "dissipated_energy_j": au.get("dissipated_energy_j"),
            "over_budget": au.get("over_budget"),
            # clean episodes only: the robot contacts a clean episode should not have (validate's rule)
            "robot_contact_violations": None if mode is not None else [
                {k: e[k] for k in ("link", "body", "impulse_ns", "first_s", "last_s")}
                for e in robot_contact_violations(task, ep.robot_contacts)],
            "wall_s": round(time.perf_counter() - t0, 2)}


def run_pairs(robot: str, seeds: int, tasks, log) -> list[dict]:
    """Every (task, intent) pair x seeds 0..seeds-1, records reused from and appended to ``log``."""
    done = {}
    if log and os.path.exists(log):
        with open(log) as f:
            for line in f:
                if line.strip():
                    r = json.loads(line)
                    done[(r["task"], r["mode"], r["seed"], r["robot"])] = r
    out = []
    for s in range(seeds):          # seed-major: a stopped run has every pair's first seeds
        for task in tasks:
            for mode in [None, *MODES[task]]:
                key = (task, mode or "none", s, robot)
                if key not in done:
                    done[key] = pair_record(task, mode, s, robot)
                    if log:
                        with open(log, "a") as f:
                            f.write(json.dumps(done[key]) + "\n")
                    r = done[key]
                    print(f"{robot} {task}/{key[1]} seed {s}: {r['n_impacts']} impacts, peak {r['peak_dbfs']:.1f} "
                          f"dBFS, loudest 300 ms {r['loudest_300ms_dbfs']:.1f}, clipped {r['clipped_samples']}, "
                          f"over budget {r['over_budget']}, {r['wall_s']:.0f} s", flush=True)
                out.append(done[key])
    return out


def format_pairs(records: list[dict]) -> str:
    """The per-pair table and the acceptance checks of issue-30's audio levels."""
    groups: dict[tuple, list[dict]] = {}
    for r in records:
        if not r["invalid"]:
            groups.setdefault((r["robot"], r["task"], r["mode"]), []).append(r)
    lines = ["| robot | task | intent | n | clipped | clipped > 0.01 % | over budget | loudest 300 ms dBFS median "
             "(range) | impacts median (range) | radiated / dissipated median |",
             "|---|---|---|---:|---:|---:|---:|---|---|---:|"]
    checks = []
    for robot in dict.fromkeys(k[0] for k in groups):
        drop = groups.get((robot, "place", "drop"), [])
        drop_med = float(np.median([r["loudest_300ms_dbfs"] for r in drop])) if drop else None
        for (rb, task, mode), rs in groups.items():
            if rb != robot:
                continue
            loud = np.array([r["loudest_300ms_dbfs"] for r in rs])
            imp = np.array([r["n_impacts"] for r in rs])
            ratio = np.array([r["radiated_energy_j"] / max(r["dissipated_energy_j"], 1e-30) for r in rs])
            n_clip = sum(r["clipped_samples"] > 0 for r in rs)
            n_clip_bad = sum(r["clip_fraction"] > MAX_CLIP_SHARE for r in rs)
            n_over = sum(bool(r["over_budget"]) for r in rs)
            lines.append(f"| {robot} | {task} | {mode} | {len(rs)} | {n_clip} | {n_clip_bad} | {n_over} | "
                         f"{np.median(loud):.1f} ({loud.min():.1f}..{loud.max():.1f}) | "
                         f"{np.median(imp):.0f} ({imp.min()}..{imp.max()}) | {np.median(ratio):.1e} |")
            if n_clip_bad:
                checks.append(f"FAIL {robot} {task}/{mode}: {n_clip_bad} episodes clip > 0.01 % of samples")
            if n_over:
                checks.append(f"FAIL {robot} {task}/{mode}: {n_over} episodes over the energy budget")
            if drop_med is not None and np.median(loud) > drop_med + MAX_ABOVE_DROP_DB:
                checks.append(f"FAIL {robot} {task}/{mode}: median loudest 300 ms {np.median(loud):.1f} dBFS is "
                              f"{np.median(loud) - drop_med:.1f} dB above the median place drop's ({drop_med:.1f})")
        pours = groups.get((robot, "pour", "none"), [])
        if pours and drop_med is not None:
            gaps = np.array([drop_med - r["loudest_300ms_dbfs"] for r in pours])
            share = float(np.mean(gaps > 0))
            checks.append(f"{'ok' if share >= 0.9 else 'FAIL'} {robot} clean pours below the median place drop "
                          f"({drop_med:.1f} dBFS) in {int((gaps > 0).sum())}/{len(gaps)} ({100 * share:.0f} %); "
                          f"gap median {np.median(gaps):.1f} dB (range {gaps.min():.1f}..{gaps.max():.1f})")
    for (robot, task, mode), rs in groups.items():
        if mode != "none":
            continue
        logged = [r for r in rs if r.get("robot_contact_violations") is not None]
        bad = [r for r in logged if r["robot_contact_violations"]]
        if not logged:
            checks.append(f"-- {robot} {task}/none: robot contacts not logged in these records")
            continue
        links = sorted({f"{v['link']}->{v['body']}" for r in bad for v in r["robot_contact_violations"]})
        checks.append(f"{'FAIL' if bad else 'ok'} {robot} {task}/none: robot-contact violations in {len(bad)} of "
                      f"{len(logged)} clean episodes" + (f" (seeds {sorted(r['seed'] for r in bad)}: "
                                                         f"{', '.join(links)})" if bad else "")
                      + (f"; {len(rs) - len(logged)} records without the log" if len(logged) < len(rs) else ""))
    n_bad = sum(c.startswith("FAIL") for c in checks)
    return "\n".join(lines + [""] + checks + [f"{len(records)} episodes; {n_bad} checks failed"])


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--robot", default="Panda")
    ap.add_argument("--pairs", action="store_true", help="every (task, intent) pair's levels (see above)")
    ap.add_argument("--tasks", default=",".join(TASKS), help="with --pairs: the tasks")
    ap.add_argument("--log", default=None, help="with --pairs: JSON-lines record file, resumed")
    ap.add_argument("--report", nargs="+", default=None, metavar="LOG",
                    help="print the --pairs table of these record files (no episodes run)")
    ap.add_argument("--modes", default="drop,collapse,spill,topple")
    ap.add_argument("--spill-seeds", type=int, default=None, help="seeds for spill (pour is slow; default --seeds)")
    a = ap.parse_args()
    if a.report:
        records = [json.loads(line) for path in a.report for line in open(path) if line.strip()]
        print(format_pairs(records))
        return
    if a.pairs:
        records = run_pairs(a.robot, a.seeds, [t for t in TASKS if t in a.tasks.split(",")], a.log)
        print(format_pairs(records))
        return
    opts = dict(robot=a.robot, render=False)
    sr = SAMPLE_RATE
    modes = a.modes.split(",")
    memo = {}

    def run(task, seed, mode):   # each episode once: the drop pairs serve the alignment and the twins
        key = (task, seed, mode)
        if key not in memo:
            memo[key] = run_episode(task, seed, None if mode is None else FailureSpec(mode, 1.0), **opts)
        return memo[key]

    errs = []
    gentle = []
    for s in range(a.seeds if "drop" in modes else 0):
        ep, twin = run("place", s, "drop"), run("place", s, None)
        t_land = ac.first_landing(ep)
        e = None if t_land is None else ac.onset_error(ep.audio, sr, t_land)
        errs.append(e)
        t_place = ac.placement_contact(twin)
        if t_land is not None and t_place is not None:
            # 100 ms: the impact itself; over 300 ms the robot's whine, the same in both, dominates
            gentle.append(ac.window_db(ep.audio, sr, t_land, 0.1) - ac.window_db(twin.audio, sr, t_place, 0.1))
    ok = [e is not None and abs(e) <= 0.020 for e in errs]
    if errs:
        print(f"drop onset alignment (place, {a.robot}): {sum(ok)}/{len(ok)} within 20 ms; "
              f"errors ms: {[None if e is None else round(1000 * e, 1) for e in errs]}")
    if gentle:
        print(f"drop vs gentle placement of the same cube (100 ms after contact): "
              f"median {np.median(gentle):.1f} dB louder, {sum(g >= 10 for g in gentle)}/{len(gentle)} >= 10 dB")

    for mode in modes:
        task = ac.TWIN_MODES[mode]
        diffs = []
        n_seeds = a.spill_seeds if mode == "spill" and a.spill_seeds is not None else a.seeds
        for s in range(n_seeds):
            ep, twin = run(task, s, mode), run(task, s, None)
            if ep.label != 1 or ep.onset is None:
                diffs.append(None)
                continue
            diffs.append(ac.window_db(ep.audio, sr, ep.onset) - ac.window_db(twin.audio, sr, ep.onset))
        good = [d is not None and d >= 10 for d in diffs]
        print(f"twins {task}/{mode}: {sum(good)}/{len(good)} seeds >= 10 dB louder in the 300 ms after onset; "
              f"dB: {[None if d is None else round(d, 1) for d in diffs]}")

    all_eps = list(memo.values())
    finite = sum(ac.mfcc_ok(e.audio, sr) for e in all_eps)
    clip = max(ac.clip_fraction(e.audio) for e in all_eps)
    print(f"MFCC finite: {finite}/{len(all_eps)} episodes; worst clipped share {100 * clip:.3f}%")

    per_step = {}
    for audio in (False, True):
        env = make_env("push", robot=a.robot, render=False, audio=audio)
        env.reset(seed=0)
        t = time.perf_counter()
        n = 0
        while not env.done:
            env.step(env.expert_action())
            n += 1
        per_step[audio] = (time.perf_counter() - t) / n * 1000
    from fino_sim.sensors.audio import synthesize
    t = time.perf_counter()
    synthesize(env._contacts, env._robot_sound, env.time, np.random.default_rng(0))
    synth_s = time.perf_counter() - t
    # the env synthesizes as it steps (AudioStream), so the difference holds logging and streamed synthesis
    audio_ms = per_step[True] - per_step[False]
    print(f"push episode ({a.robot}, {n} control steps, one run): {per_step[False]:.1f} ms/step without audio, "
          f"{per_step[True]:.1f} with; contact + robot logging + streamed synthesis ~{audio_ms:.2f} ms "
          f"per control step; "
          f"offline synthesis of the same logs {synth_s * 1000 / env.time:.1f} ms per episode second "
          f"({synth_s:.2f} s for {env.time:.1f} s)")


if __name__ == "__main__":
    main()
