"""Audio figures of the envs, run by hand:  python bench/check_audio.py --seeds 20 --robot Panda

Prints: drop-onset alignment, failure-vs-twin loudness per mode, gentle placement vs drop,
MFCC/clipping checks, and the cost of contact logging and synthesis measured in this run.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

import fino_sim  # noqa: F401  (EGL before MuJoCo)
from fino_sim import FailureSpec, run_episode
from fino_sim.rollout import make_env
from fino_sim.sensors import SAMPLE_RATE
from fino_sim.sensors import audio_checks as ac


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--robot", default="Panda")
    ap.add_argument("--modes", default="drop,collapse,spill,topple")
    ap.add_argument("--spill-seeds", type=int, default=None, help="seeds for spill (pour is slow; default --seeds)")
    a = ap.parse_args()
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
