"""ms per RGB-D frame of fino_sim.sensors.camera.RGBDCamera, 224x224 FAILURE crop and 640x480.

    python bench/bench_render.py                          # raw MuJoCo table scene (tests/test_camera.py)
    python bench/bench_render.py --robosuite Panda        # robosuite Lift (TwoArmLift for Baxter)
    python bench/bench_render.py --robosuite Baxter --decimate 0.1   # visual meshes at 10% faces
    python bench/bench_render.py --env fino_sim/Push-v0 --camera head
"""
from __future__ import annotations

import argparse
import pathlib
import sys
import time

import fino_sim  # noqa: F401  (EGL before MuJoCo)

# isort: split
import mujoco
import numpy as np

from fino_sim.config import CROP_BOX
from fino_sim.envs.meshes import decimate_visual_meshes
from fino_sim.sensors.camera import RGBDCamera


def raw_scene():
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))
    from test_camera import make_scene
    return (*make_scene(), "head", None)


def robosuite_scene(robot: str, camera: str, decimate: float | None):
    import robosuite
    task = "TwoArmLift" if robot == "Baxter" else "Lift"
    env = robosuite.make(task, robots=robot, has_renderer=False, has_offscreen_renderer=False,
                         use_camera_obs=False, hard_reset=False)
    env.reset()
    model, data = env.sim.model._model, env.sim.data._data
    if decimate:
        model = mujoco.MjModel.from_xml_string(decimate_visual_meshes(env.model.get_xml(), decimate))
        qpos = data.qpos.copy()
        data = mujoco.MjData(model)
        data.qpos[:] = qpos
        mujoco.mj_forward(model, data)
    return model, data, camera, env


def gym_scene(env_id: str, camera: str):
    import gymnasium
    env = gymnasium.make(env_id)
    env.reset(seed=0)
    inner = env.unwrapped
    sim = getattr(inner, "sim", None) or getattr(getattr(inner, "env", None), "sim", None)
    if sim is None:
        raise SystemExit(f"{env_id}: cannot find a robosuite sim on env.unwrapped(.env)")
    return sim.model._model, sim.data._data, camera, env


def visual_triangles(model: mujoco.MjModel, group: int = 1) -> int:
    ids = [model.geom_dataid[g] for g in range(model.ngeom)
           if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and model.geom_group[g] == group]
    return int(sum(model.mesh_facenum[i] for i in ids))


def time_camera(cam: RGBDCamera, frames: int, noise: bool) -> float:
    rng = np.random.default_rng(0) if noise else None
    cam.render(rng)  # warm-up
    times = []
    for _ in range(frames):
        t0 = time.perf_counter()
        cam.render(rng)
        times.append(time.perf_counter() - t0)
    return float(np.median(times)) * 1e3  # median: robust to other processes on the machine


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robosuite", choices=["Panda", "Baxter"], help="robosuite Lift/TwoArmLift scene")
    p.add_argument("--env", help="Gymnasium id of a robosuite-based env")
    p.add_argument("--camera", default=None, help="camera name (default head; frontview for --robosuite)")
    p.add_argument("--decimate", type=float, default=None, metavar="FRACTION",
                   help="with --robosuite: keep this fraction of visual mesh faces")
    p.add_argument("--frames", type=int, default=50)
    args = p.parse_args(argv)
    if args.robosuite:
        model, data, cam_name, _keep = robosuite_scene(args.robosuite, args.camera or "frontview",
                                                        args.decimate)
        label = f"robosuite {args.robosuite}" + (f", meshes decimated to {args.decimate}" if args.decimate else "")
    elif args.env:
        model, data, cam_name, _keep = gym_scene(args.env, args.camera or "head")
        label = args.env
    else:
        model, data, cam_name, _keep = raw_scene()
        label = "raw table scene"
    print(f"{label}: camera {cam_name!r}, {model.ngeom} geoms, "
          f"{visual_triangles(model)} visual mesh triangles, {args.frames} frames")
    for name, (h, w, crop) in {"224x224 crop": (224, 224, CROP_BOX), "640x480 full": (480, 640, None)}.items():
        with RGBDCamera(model, data, cam_name, h, w, crop=crop, noise=True) as cam:
            clean = time_camera(cam, args.frames, noise=False)
            noisy = time_camera(cam, args.frames, noise=True)
        print(f"  {name}: {clean:6.1f} ms/frame clean, {noisy:6.1f} ms/frame with depth noise (median)")


if __name__ == "__main__":
    main()
