"""ms per control step (physics only) per robot and task, and ms per head-camera frame.

Run by hand (numbers for the README / issue 2's closing note):

    python bench/bench_step.py                                  # Baxter and Panda, every task, 3 episodes
    python bench/bench_step.py --robots Panda --tasks push place --episodes 2
    python bench/bench_step.py --skip-physics --render-task put_on   # frames only (full and decimated meshes)

Physics: a control step is ``env.step(env.expert_action())`` with ``render=False, audio=False``
(the scripted expert, the controller at every substep, the failure detectors), timed over whole
episodes without injection; the env build is timed separately. Render: the env's own head
camera, timed inside an episode at 224x224 (the FAILURE crop, rendered directly) and 640x480
(full frame), with the depth noise model on (as generated) and off.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

import fino_sim  # noqa: F401  (EGL before MuJoCo)
from fino_sim.config import ROBOTS, TASKS
from fino_sim.rollout import make_env


def run_physics(robot: str, task: str, episodes: int) -> dict:
    t0 = time.perf_counter()
    env = make_env(task, robot=robot, render=False, audio=False)
    build = time.perf_counter() - t0
    step_s, n_steps, ep_s, labels = 0.0, 0, [], []
    for seed in range(episodes):
        t_ep = time.perf_counter()
        env.reset(seed=seed)
        while True:
            t = time.perf_counter()
            _, _, term, trunc, info = env.step(env.expert_action())
            step_s += time.perf_counter() - t
            n_steps += 1
            if term or trunc:
                break
        ep_s.append(time.perf_counter() - t_ep)
        labels.append(info.get("label"))
    ms = 1000 * step_s / n_steps
    return {"robot": robot, "task": task, "build_s": build, "ms_step": ms, "steps_ep": n_steps / episodes,
            "s_ep": float(np.mean(ep_s)), "realtime": 1000 * env.dt / ms, "labels": labels}


def run_render(robot: str, task: str, size: int, frames: int, mesh_fraction: float) -> dict:
    """ms per frame of the env's head camera, sampled along an episode (so the arm and objects move)."""
    env = make_env(task, robot=robot, size=size, render=True, audio=False, depth_noise=True,
                   mesh_fraction=mesh_fraction)
    env.reset(seed=0)
    cam, rng = env._camera, np.random.default_rng(0)
    noisy, clean = [], []
    while len(noisy) < frames:
        _, _, term, trunc, _ = env.step(env.expert_action())
        t = time.perf_counter()
        cam.render(rng)
        noisy.append(time.perf_counter() - t)
        t = time.perf_counter()
        cam.render(None)
        clean.append(time.perf_counter() - t)
        if term or trunc:
            env.reset(seed=len(noisy))
    h, w = env.recorder.frame_shape
    faces = int(env.scene.sim.model._model.mesh_facenum.sum())
    return {"robot": robot, "size": f"{w}x{h}", "faces": faces, "ms_frame": 1000 * float(np.median(noisy)),
            "ms_frame_clean": 1000 * float(np.median(clean)), "frames": len(noisy)}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robots", nargs="+", default=list(ROBOTS), choices=ROBOTS)
    ap.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    ap.add_argument("--episodes", type=int, default=3, help="episodes per (robot, task) for ms/step")
    ap.add_argument("--render-task", default="push", choices=list(TASKS), help="scene used for ms/frame")
    ap.add_argument("--frames", type=int, default=40, help="frames per (robot, size) for ms/frame")
    ap.add_argument("--fps", type=float, default=10.0, help="camera rate for the render share of a step")
    ap.add_argument("--mesh-fractions", type=float, nargs="+", default=[1.0, 0.1],
                    help="visual-mesh face shares to time (1.0 = full meshes; 0.1 = the envs' default)")
    ap.add_argument("--skip-physics", action="store_true")
    ap.add_argument("--skip-render", action="store_true")
    args = ap.parse_args(argv)
    if args.episodes < 1 or args.frames < 1:
        ap.error("--episodes and --frames must be >= 1")

    phys = {}
    if not args.skip_physics:
        print("physics only (render=False, audio=False), scripted expert, no injection")
        print(f"{'robot':<7} {'task':<7} {'build s':>8} {'ms/step':>8} {'x realtime':>10} {'steps/ep':>9} "
              f"{'s/ep':>7}  labels")
        for robot in args.robots:
            for task in args.tasks:
                r = run_physics(robot, task, args.episodes)
                phys[(robot, task)] = r["ms_step"]
                print(f"{robot:<7} {task:<7} {r['build_s']:8.1f} {r['ms_step']:8.1f} {r['realtime']:10.2f} "
                      f"{r['steps_ep']:9.0f} {r['s_ep']:7.1f}  {r['labels']}", flush=True)
        for robot in args.robots:
            mean = np.mean([phys[(robot, t)] for t in args.tasks])
            print(f"{robot:<7} {'mean':<7} {'':>8} {mean:8.1f}")
        if len(args.robots) == 2:
            a, b = args.robots
            ratio = np.mean([phys[(a, t)] / phys[(b, t)] for t in args.tasks])
            print(f"ms/step ratio {a}/{b}: {ratio:.2f}")

    if not args.skip_render:
        print(f"\nhead camera ({args.render_task} scene), median ms per frame; RGB + z-depth from one pass")
        print(f"{'robot':<7} {'frame':<8} {'meshes':>6} {'faces':>7} {'ms/frame':>9} {'no noise':>9} "
              f"{'frames/step':>12} {'render share':>13}")
        for robot in args.robots:
            base = phys.get((robot, args.render_task))
            per_step = args.fps * make_env(args.render_task, robot=robot, render=False, audio=False).dt
            for size in (224, 640):
                ms = {}
                for mf in args.mesh_fractions:
                    r = run_render(robot, args.render_task, size, args.frames, mf)
                    ms[mf] = r["ms_frame"]
                    render_ms = r["ms_frame"] * per_step
                    share = "" if base is None else f"{render_ms / (base + render_ms):12.0%}"
                    print(f"{robot:<7} {r['size']:<8} {mf:6g} {r['faces']:7d} {r['ms_frame']:9.1f} "
                          f"{r['ms_frame_clean']:9.1f} {per_step:12.2f} {share:>13}", flush=True)
                if len(ms) > 1:
                    lo, hi = min(ms), max(ms)
                    print(f"{robot:<7} {f'{size}':<8} ms/frame ratio meshes {hi:g}/{lo:g}: {ms[hi] / ms[lo]:.2f}")
        print(f"render share = frame cost / (physics step + frame cost) per control step at {args.fps:g} Hz")


if __name__ == "__main__":
    main()
