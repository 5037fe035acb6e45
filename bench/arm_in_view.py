"""How much of the head camera's crop the robot covers in an episode's first and last frames, run by hand:

    python bench/arm_in_view.py --robot Baxter --tasks place push --seeds 1 2

FAILURE's arm enters the crop from one edge during the manipulation and leaves again, so the first
and last frames (those the reference preprocessing samples from) should show the table. Covered
pixels: depth nearer than 0.9 m (the table lies ~1.0 m below the camera; the top of push's tall box
counts too, ~5 %) or no reading (nearer than the Xtion's 0.5 m limit); the depth noise model is off.
Also: the share of frames the reference occluded-frame filter (mean depth <= 500 mm) would drop.
"""
from __future__ import annotations

import argparse

import numpy as np

import fino_sim  # noqa: F401  (EGL before MuJoCo)
from fino_sim import run_episode
from fino_sim.config import ROBOTS, TASKS

NEAR_MM = 900
OCCLUDED_MEAN_MM = 500


def covered(depth: np.ndarray) -> float:
    return float(((depth == 0) | (depth < NEAR_MM)).mean())


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robot", default="Baxter", choices=ROBOTS)
    ap.add_argument("--tasks", nargs="+", default=["place", "push"], choices=list(TASKS))
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    a = ap.parse_args()
    for task in a.tasks:
        for seed in a.seeds:
            ep = run_episode(task, seed, None, robot=a.robot, render=True, audio=False, depth_noise=False)
            dropped = np.mean([d.mean() <= OCCLUDED_MEAN_MM for d in ep.depth])
            print(f"{a.robot} {task} seed {seed}: robot covers {covered(ep.depth[0]):.0%} of the crop in the first "
                  f"frame, {covered(ep.depth[-1]):.0%} in the last; occluded-frame filter drops {dropped:.0%} of "
                  f"{len(ep.depth)} frames", flush=True)


if __name__ == "__main__":
    main()
