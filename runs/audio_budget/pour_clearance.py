"""Per stage, the smallest height of each robot link's collision geoms above the table top.

python runs/audio_budget/pour_clearance.py --robot Baxter --seed 0 [--task pour] [--mode collision]
Prints, per expert stage, each link's lowest point over that stage (cm above the table top; negative:
in the table) for links that come within ``--near`` of it, and the episode's label. Boxes, spheres,
capsules and cylinders are bounded exactly; mesh geoms are skipped.
"""
import argparse
from collections import defaultdict

import mujoco
import numpy as np

from envs.scene import TABLE_TOP_Z
from fino_sim import FailureSpec
from fino_sim.rollout import make_env

ap = argparse.ArgumentParser()
ap.add_argument("--robot", default="Baxter")
ap.add_argument("--task", default="pour")
ap.add_argument("--mode", default=None)
ap.add_argument("--seed", type=int, default=0)
ap.add_argument("--near", type=float, default=0.05, help="report links lower than this above the table (m)")
a = ap.parse_args()
env = make_env(a.task, robot=a.robot, render=False, audio=False)
env.reset(seed=a.seed, options={"failure": FailureSpec(a.mode, 1.0) if a.mode else None})
m, d = env.scene.sim.model._model, env.scene.sim.data._data
G = mujoco.mjtGeom
robot = [g for g in range(m.ngeom) if m.body(int(m.geom_bodyid[g])).name.startswith(("robot0", "gripper0"))
         and m.geom_contype[g] | m.geom_conaffinity[g] and m.geom_type[g] != G.mjGEOM_MESH]


def lowest(g: int) -> float:
    """World z of geom ``g``'s lowest point."""
    t, s, z = m.geom_type[g], m.geom_size[g], d.geom_xpos[g][2]
    rz = d.geom_xmat[g].reshape(3, 3)[2]          # world z row: the local axes' z components
    if t == G.mjGEOM_BOX:
        return z - np.abs(rz) @ s
    if t == G.mjGEOM_SPHERE:
        return z - s[0]
    if t == G.mjGEOM_CAPSULE:
        return z - abs(rz[2]) * s[1] - s[0]
    if t == G.mjGEOM_CYLINDER:
        return z - abs(rz[2]) * s[1] - s[0] * np.sqrt(max(0.0, 1 - rz[2] ** 2))
    return z - m.geom_rbound[g]


best = defaultdict(lambda: defaultdict(lambda: np.inf))
order = []
while True:
    _, _, term, trunc, info = env.step(env.expert_action())
    st = env.expert.stage_log[-1][1] if env.expert.stage_log else "-"
    if st not in order:
        order.append(st)
    for g in robot:
        h = lowest(g) - TABLE_TOP_Z
        if h < a.near:
            b = m.body(int(m.geom_bodyid[g])).name
            best[st][b] = min(best[st][b], h)
    if term or trunc:
        break
for st in order:
    print(f"{st:9s} " + ", ".join(f"{b} {v * 100:.1f}" for b, v in sorted(best[st].items(), key=lambda kv: kv[1])))
print("label", info.get("label"), info.get("failure_types"), "t", env.time)
