"""Cost of contact logging (ms per 20 Hz control step = 25 substeps) and synthesis (ms per episode second).

Run: python bench/bench_audio.py [--episodes push pour]
Scenes are raw MuJoCo (no robosuite): a box dropped on a table, and 64 beads poured into a cup
that stands on the table (10-70+ active contacts per substep once they settle). ``bench_stream``
runs real task episodes (Panda, expert) and times the offline render against the same signal
streamed in 50 ms blocks (one AudioStream.advance per 20 Hz control step; CPU time, best of 3).
"""
from __future__ import annotations

import time

import fino_sim  # noqa: F401  (sets MUJOCO_GL before mujoco loads)

# isort: split
import mujoco
import numpy as np

from fino_sim.sensors.audio import AudioStream, RobotSoundLog, synthesize
from fino_sim.sensors.contacts import ContactLogger

SUBSTEPS = 25  # 2 ms physics steps per 20 Hz control step


def bead_scene(n_beads: int = 64) -> tuple[mujoco.MjModel, dict]:
    walls = "".join(
        f'<geom type="box" size="{sx} {sy} .04" pos="{px} {py} .045" mass=".04"/>'
        for sx, sy, px, py in ((.045, .004, 0, .041), (.045, .004, 0, -.041),
                               (.004, .045, .041, 0), (.004, .045, -.041, 0)))
    beads = "".join(
        f'<body name="bead{i}" pos="{-.02 + .012 * (i % 4):.3f} {-.02 + .012 * ((i // 4) % 4):.3f} '
        f'{.12 + .012 * (i // 16):.3f}">'
        f'<freejoint/><geom type="sphere" size=".0045" mass=".0005" condim="1" solref=".004 1"/></body>'
        for i in range(n_beads))
    xml = f"""<mujoco><option timestep="0.002" solver="CG" cone="elliptic"/><worldbody>
      <geom type="plane" size="1 1 .1"/>
      <body name="cup" pos="0 0 0"><freejoint/>
        <geom type="box" size=".045 .045 .005" pos="0 0 .005" mass=".1"/>{walls}</body>
      {beads}</worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    mats = {0: "table", 1: "ceramic"}
    mats.update({b: "bead" for b in range(2, m.nbody)})
    return m, mats


def bench_logging(n_beads: int = 64, seconds: float = 4.0):
    m, mats = bead_scene(n_beads)
    d = mujoco.MjData(m)
    logger = ContactLogger(m, mats, rng=np.random.default_rng(0))
    steps = int(seconds / (SUBSTEPS * m.opt.timestep))
    t_phys = t_log = 0.0
    ncon = []
    for _ in range(steps):
        for _ in range(SUBSTEPS):
            t0 = time.perf_counter()
            mujoco.mj_step(m, d)
            t1 = time.perf_counter()
            logger.record(d)
            t2 = time.perf_counter()
            t_phys += t1 - t0
            t_log += t2 - t1
            ncon.append(d.ncon)
    t0 = time.perf_counter()
    log = logger.to_arrays()  # processes the last buffered substeps
    t_log += time.perf_counter() - t0
    print(f"contact logging, {n_beads} beads: {1e3 * t_log / steps:.2f} ms per control step ({SUBSTEPS} substeps), "
          f"raw mj_step {1e3 * t_phys / steps:.2f} ms (ratio {t_log / t_phys:.2f}); contacts per substep "
          f"mean {np.mean(ncon):.0f} max {max(ncon)}; {log.n_impacts} impacts, {log.n_slides} slide samples "
          f"in {seconds:.0f} s")
    return log


def bench_synthesis(log, seconds: float = 10.0, repeats: int = 3) -> None:
    robot = RobotSoundLog()
    for k in range(int(seconds * 20)):
        t = k * 0.05
        robot.append(t, 0.4 * np.abs(np.sin(np.arange(7) + t)), 0.05 if 3 < t < 3.5 else 0.0)
    best = np.inf
    for r in range(repeats):
        t0 = time.perf_counter()
        audio, events = synthesize(log, robot, seconds, np.random.default_rng(r))
        best = min(best, time.perf_counter() - t0)
    print(f"synthesis: {1e3 * best / seconds:.1f} ms per episode second ({seconds:.0f} s episode, "
          f"{log.n_impacts} impacts, {log.n_slides} slide samples, 7-joint robot log; best of {repeats})")


def bench_stream(task: str, repeats: int = 3) -> None:
    from fino_sim.rollout import make_env

    env = make_env(task, robot="Panda", render=False, audio=True)
    env.reset(seed=0)
    while not env.done:
        env.step(env.expert_action())
    log, robot, duration = env._contacts.to_arrays(), env._robot_sound, env.time
    ends = np.arange(1, int(round(duration / 0.05)) + 1) * 0.05
    offline = streamed = np.inf
    for r in range(repeats):
        t0 = time.process_time()
        ref = synthesize(log, robot, duration, np.random.default_rng(r))[0]
        offline = min(offline, time.process_time() - t0)
        t0 = time.process_time()
        s = AudioStream(np.random.default_rng(r))
        blocks = [s.advance(log, robot, t) for t in ends]
        audio = s.finish(duration)[0]
        streamed = min(streamed, time.process_time() - t0)
        # the stream runs a few ms behind the simulation clock, so its blocks are a prefix of the signal
        # and finish() returns the whole of it
        cat = np.concatenate(blocks)
        assert np.array_equal(cat, ref[:len(cat)]) and np.array_equal(audio, ref)
    print(f"{task} episode ({duration:.1f} s, {log.n_impacts} impacts, {log.n_slides} slide samples): synthesis "
          f"{1e3 * offline / duration:.1f} ms per episode second offline, {1e3 * streamed / duration:.1f} streamed "
          f"in 50 ms blocks (identical samples; the blocks end {len(ref) - len(cat)} samples before the offline "
          f"signal, which finish() delivers)")


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", nargs="*", default=["place", "push", "pour"])
    a = ap.parse_args()
    bench_logging(16)
    bench_synthesis(bench_logging(64))
    for task in a.episodes:
        bench_stream(task)
