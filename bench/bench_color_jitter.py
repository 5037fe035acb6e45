"""color_jitter's HSV conversions against matplotlib's, on one training batch's frames.

    python bench/bench_color_jitter.py [--frames 10] [--size 224] [--repeat 5]

Prints the best of ``--repeat`` timings of ``matplotlib.colors.rgb_to_hsv`` / ``hsv_to_rgb`` and of
``fino_sim.data.preprocess._rgb_to_hsv`` / ``_hsv_to_rgb`` on T x S x S x 3 float32 frames, their ratio, and
whether the outputs are the same bytes (they must be: the augmentation of the committed Table I runs went
through matplotlib's).
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from matplotlib.colors import hsv_to_rgb, rgb_to_hsv

from fino_sim.data.preprocess import _hsv_to_rgb, _rgb_to_hsv


def best_of(fn, x, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn(x)
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--size", type=int, default=224)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)
    x = np.random.default_rng(0).random((args.frames, args.size, args.size, 3), dtype=np.float32)
    hsv = rgb_to_hsv(x)
    pairs = (("rgb_to_hsv", rgb_to_hsv, _rgb_to_hsv, x), ("hsv_to_rgb", hsv_to_rgb, _hsv_to_rgb, hsv))
    for name, ref, ours, arg in pairs:
        same = ref(arg).tobytes() == ours(arg).tobytes()
        t_ref, t_ours = best_of(ref, arg, args.repeat), best_of(ours, arg, args.repeat)
        print(f"{name}: matplotlib {1000 * t_ref:.1f} ms, fino_sim {1000 * t_ours:.1f} ms, "
              f"{t_ref / t_ours:.2f}x; same bytes: {same}")


if __name__ == "__main__":
    main()
