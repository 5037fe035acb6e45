"""Digests of one episode per task and robot: a refactor that must not change behaviour prints the same lines.

For each (robot, task) it runs one injected episode (the task's first mode, severity 1.0) with rendering and
audio on and prints sha256 digests of rgb, depth, audio, proprio and the event list. Run it before and after
a change and diff the outputs::

    python bench/episode_digest.py > before.txt      # on the old commit
    python bench/episode_digest.py > after.txt       # on the new one
    diff before.txt after.txt                        # no output: identical episodes

``--domain NAME`` digests the episodes of another domain (a preset or a .toml/.json file; without it, the
env's default, the ``failure`` preset), e.g. to check that a change leaves ``randomized`` episodes as they
were too.

Every fino_sim module is imported before the first episode runs, so editing files while it runs does not
mix two versions of the code in one output.
"""
from __future__ import annotations

import argparse
import hashlib
import importlib
import json
import pkgutil

import numpy as np


def _import_all() -> None:
    import fino_sim

    for mod in pkgutil.walk_packages(fino_sim.__path__, "fino_sim."):
        if "detector" in mod.name or "testing" in mod.name:
            continue
        importlib.import_module(mod.name)


def _sha(array) -> str:
    if array is None:
        return "none"
    a = np.ascontiguousarray(array)
    return hashlib.sha256(str(a.dtype).encode() + str(a.shape).encode() + a.tobytes()).hexdigest()[:16]


def _events_sha(events) -> str:
    return hashlib.sha256(json.dumps(events, sort_keys=True, default=str).encode()).hexdigest()[:16]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--robots", nargs="+", default=["Panda", "Baxter"])
    parser.add_argument("--tasks", nargs="+", default=["push", "place", "pour", "put_in", "put_on"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--domain", default=None, help="domain of the episodes (default: the env's default)")
    args = parser.parse_args(argv)
    _import_all()
    from fino_sim import FailureSpec, run_episode
    from fino_sim.config import MODES

    for robot in args.robots:
        for task in args.tasks:
            spec = FailureSpec(next(iter(MODES[task])), severity=1.0)
            extra = {} if args.domain is None else {"domain": args.domain}
            ep = run_episode(task, seed=args.seed, failure=spec, robot=robot, size=args.size, **extra)
            print(f"{robot:6s} {task:6s} {spec.mode:11s} label={ep.label} types={'+'.join(ep.failure_types) or '-'} "
                  f"rgb={_sha(ep.rgb)} depth={_sha(ep.depth)} audio={_sha(ep.audio)} "
                  f"proprio={_sha(ep.proprio)} events={_events_sha(ep.events)}", flush=True)


if __name__ == "__main__":
    main()
