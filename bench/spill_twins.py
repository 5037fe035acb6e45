"""Why a spill is (or is not) 10 dB louder than its clean twin, run by hand:

    python bench/spill_twins.py --seeds $(seq 0 19) --robot Panda

Per seed, the injected spill (severity 1.0) and its clean twin: the onset (the first control step
with a bead at table level outside both cups), the energy of both in the 300 ms after it and their
difference, what the clean twin's expert is doing then (stage, and whether the arm moves), and the
logged contact events of each in that window by kind and body pair (beads are one name). Both
episodes' logs are then re-rendered offline with one rng per seed, once as they are and once with the
arm's whine and motor noise muted (what "compare while the twin's arm is still" would give). Ends
with the share of seeds at >= 10 dB and the gaps' median, for each of the three.
"""
from __future__ import annotations

import argparse
from collections import Counter

import numpy as np

import fino_sim  # noqa: F401  (EGL before MuJoCo)
from fino_sim import FailureSpec, run_episode
from fino_sim.rollout import make_env
from fino_sim.sensors import SAMPLE_RATE as SR
from fino_sim.sensors import audio_checks as ac
from fino_sim.sensors.audio import AudioConfig, synthesize

WINDOW_S = 0.3
ARM_MUTED = AudioConfig(whine_dbfs_range=(-300.0, -300.0))  # the arm's whine and broadband motor noise scale with it


def stage_at(episode, t: float) -> str:
    stage = "-"
    for t0, name, _ in episode.config["stages"]:
        if t0 <= t:
            stage = name
    return stage


def arm_speed(episode, t0: float, t1: float) -> float:
    """Mean summed joint speed (rad/s) of the arm over [t0, t1), from the proprio log (control rate)."""
    q = np.asarray(episode.proprio, float)
    dt = 1.0 / episode.config["control_freq"]
    i0, i1 = int(t0 / dt), max(int(t0 / dt) + 2, int(t1 / dt) + 1)
    seg = q[i0:i1, :-2]  # the last two columns are the fingers
    return float(np.abs(np.diff(seg, axis=0)).sum(axis=1).mean() / dt) if len(seg) > 1 else 0.0


def events_in(episode, t0: float, t1: float) -> Counter:
    c = Counter()
    for e in episode.audio_events:
        if t0 <= e["time"] < t1:
            bodies = sorted("bead" if "bead" in str(b) else str(b) for b in (e.get("body1"), e.get("body2")))
            c[f"{e.get('kind')}:{'-'.join(bodies)}"] += 1
    return c


def logs_of_last(robot: str):
    """The contact and robot-sound logs of the episode the pour env just ran."""
    env = make_env("pour", robot=robot, render=False)
    return env._contacts.to_arrays(), env._robot_sound, env.time


def resynth_gap(logs_ep, logs_twin, t: float, seed: int, config: AudioConfig) -> float:
    """Gap (dB) when both logs are re-rendered offline with one rng (same room, gain and levels)."""
    db = [ac.window_db(synthesize(*lg, np.random.default_rng(1000 + seed), config)[0], SR, t, WINDOW_S)
          for lg in (logs_ep, logs_twin)]
    return db[0] - db[1]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--robot", default="Panda")
    a = ap.parse_args()
    gaps, resynth = [], []
    for s in a.seeds:
        ep = run_episode("pour", s, FailureSpec("spill", 1.0), robot=a.robot, render=False)
        logs_ep = logs_of_last(a.robot)
        twin = run_episode("pour", s, None, robot=a.robot, render=False)
        logs_twin = logs_of_last(a.robot)
        if ep.label != 1 or ep.onset is None:
            print(f"seed {s}: no spill (label {ep.label}, types {ep.failure_types})")
            continue
        t = float(ep.onset)
        db_ep, db_twin = ac.window_db(ep.audio, SR, t, WINDOW_S), ac.window_db(twin.audio, SR, t, WINDOW_S)
        gaps.append(db_ep - db_twin)
        print(f"seed {s}: onset {t:.2f} s; spill {db_ep:.1f} dBFS, twin {db_twin:.1f} dBFS, "
              f"gap {db_ep - db_twin:.1f} dB; "
              f"stage then: spill '{stage_at(ep, t)}', twin '{stage_at(twin, t)}'; arm speed (sum of joints) "
              f"spill {arm_speed(ep, t, t + WINDOW_S):.2f}, twin {arm_speed(twin, t, t + WINDOW_S):.2f} rad/s")
        print(f"  spill events: {dict(events_in(ep, t, t + WINDOW_S))}")
        print(f"  twin events:  {dict(events_in(twin, t, t + WINDOW_S))}")
        r = [resynth_gap(logs_ep, logs_twin, t, s, c) for c in (AudioConfig(), ARM_MUTED)]
        resynth.append(r)
        print(f"  re-rendered offline with one rng: gap {r[0]:.1f} dB; arm's whine and motor muted: gap {r[1]:.1f} dB",
              flush=True)
    for name, g in (("episodes", gaps), ("offline", [r[0] for r in resynth]),
                    ("offline, arm muted", [r[1] for r in resynth])):
        if g:
            g = np.array(g)
            print(f"{name}: {int((g >= 10).sum())}/{len(g)} spills >= 10 dB above their twin; gap median "
                  f"{np.median(g):.1f} dB, quartiles {np.percentile(g, 25):.1f}..{np.percentile(g, 75):.1f}, "
                  f"range {g.min():.1f}..{g.max():.1f}")


if __name__ == "__main__":
    main()
