"""Where a physics-only episode's time goes (cProfile), run by hand:

    python bench/profile_episode.py --task place --robot Baxter --seed 0

Runs one episode with ``render=False, audio=False`` (``env.step(env.expert_action())`` until it ends) on a warm
env and prints the functions with the most own time. Under cProfile the seconds are inflated; read the shares.
"""
from __future__ import annotations

import argparse
import cProfile
import pstats

import fino_sim  # noqa: F401  (EGL before MuJoCo)
from fino_sim.config import ROBOTS, TASKS
from fino_sim.rollout import make_env


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="place", choices=list(TASKS))
    ap.add_argument("--robot", default="Baxter", choices=ROBOTS)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--top", type=int, default=18, help="functions to print")
    args = ap.parse_args(argv)
    env = make_env(args.task, robot=args.robot, render=False, audio=False)
    env.reset(seed=args.seed)                       # the first reset builds what is cached; not profiled
    prof = cProfile.Profile()
    prof.enable()
    env.reset(seed=args.seed)
    while True:
        _, _, term, trunc, _ = env.step(env.expert_action())
        if term or trunc:
            break
    prof.disable()
    stats = pstats.Stats(prof)
    stats.sort_stats("tottime").print_stats(args.top)
    stats.sort_stats("cumulative").print_stats(args.top)


if __name__ == "__main__":
    main()
