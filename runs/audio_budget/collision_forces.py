"""Largest contact normal force per expert stage, by body pair, in one episode (physics only).

python runs/audio_budget/collision_forces.py --robot Panda --seed 4 [--task pour --mode collision]
Prints per stage the stage's start time and its three largest normal forces (N) with their body
pairs and times, and the episode's label: where a collision's force peaks come from.
"""
import argparse
from collections import defaultdict

import mujoco
import numpy as np

from fino_sim import FailureSpec
from fino_sim.rollout import make_env

ap = argparse.ArgumentParser()
ap.add_argument("--robot", default="Panda")
ap.add_argument("--task", default="pour")
ap.add_argument("--mode", default="collision")
ap.add_argument("--seed", type=int, default=4)
a = ap.parse_args()
env = make_env(a.task, robot=a.robot, render=False, audio=False)
env.reset(seed=a.seed, options={"failure": FailureSpec(a.mode, 1.0) if a.mode != "none" else None})
m, d = env.scene.sim.model._model, env.scene.sim.data._data
f6 = np.zeros(6)
peaks = defaultdict(dict)   # stage -> pair -> (force, time)
starts = {}
while True:
    _, _, term, trunc, info = env.step(env.expert_action())
    st = f"{len(env.expert.stage_log):02d} {env.expert.stage_log[-1][1]}"
    starts.setdefault(st, env.expert.stage_log[-1][0])
    for i in range(d.ncon):
        c = d.contact[i]
        b1, b2 = (m.body(int(m.geom_bodyid[g])).name for g in (c.geom1, c.geom2))
        if b1.startswith("bead") or b2.startswith("bead"):
            continue
        mujoco.mj_contactForce(m, d, i, f6)
        pair = tuple(sorted((b1, b2)))
        if f6[0] > peaks[st].get(pair, (0.0, 0.0))[0]:
            peaks[st][pair] = (float(f6[0]), env.time)
    if term or trunc:
        break
for st in sorted(peaks):
    top = sorted(peaks[st].items(), key=lambda kv: -kv[1][0])[:3]
    print(f"{st:12s} from {starts[st]:6.2f} s: "
          + "; ".join(f"{p[0]}-{p[1]} {f:.0f} N at {t:.2f}" for p, (f, t) in top))
print("label", info.get("label"), info.get("failure_types"), "dst moved", round(env._dst.max_disp, 3),
      "tilt", round(env._dst.max_tilt, 1))
