"""Render time of one 224x224 Baxter put_in frame (seed 0, after 30 control steps) under ``failure``, under
``shifted``, and under ``shifted`` with its visual effects taken away one at a time; and the RGB effects
(exposure, white balance, noise, blur) per frame. ``docs/domains.md`` cites the run in ``render_probe.txt``::

    python runs/domains/render_probe.py
"""
from __future__ import annotations

import time

import fino_sim.sensors.camera as camera
from fino_sim import rollout
from fino_sim.domains import FAILURE, load_domain


def measure(domain, label: str, n: int = 25) -> None:
    env = rollout.make_env("put_in", robot="Baxter", size=224, audio=False, domain=domain)
    env.reset(seed=0)
    for _ in range(30):
        env.step(env.expert_action())
    cam = env._camera
    cam.render(None)
    t = time.perf_counter()
    for _ in range(n):
        cam.render(None)
    render_ms = (time.perf_counter() - t) / n * 1000
    img = env.recorder.rgb[-1]
    t = time.perf_counter()
    for _ in range(n):
        env._rgb_effects.apply(img, env._rgb_rng)
    effects_ms = (time.perf_counter() - t) / n * 1000
    print(f"{label:40s} render {render_ms:6.1f} ms  effects {effects_ms:5.1f} ms", flush=True)
    env.close()
    rollout._ENV_CACHE.clear()


def main() -> None:
    shifted = load_domain("shifted")
    measure(FAILURE, "failure")
    measure(shifted, "shifted (shadows 1024, 2-3 lights, tex)")
    measure(shifted.replace(shadows=(False,)), "shifted no shadows")
    measure(shifted.replace(shadows=(False,), light_count=(1,)), "shifted no shadows 1 light")
    measure(shifted.replace(shadows=(False,), light_count=(1,), table_texture=("none",), object_texture=("none",)),
            "shifted no shadows 1 light no tex")
    camera.SHADOW_MAP_SIZE = 256
    measure(shifted, "shifted shadows 256")


if __name__ == "__main__":
    main()
