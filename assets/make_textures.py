"""Writes the bundled image textures ``assets/textures/{wood,cloth,print}.png`` (64x64 RGB, a few kB each).

Procedural and seeded (``numpy.random.default_rng(31)``), so re-running writes the same files. They are
light (mostly 0.6-1.0 of full scale): the renderer multiplies a texture by the geom's colour, so a
textured object keeps the colour the task gave it. ``python assets/make_textures.py`` rewrites them.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

SIZE = 64
OUT = Path(__file__).resolve().parent / "textures"


def wood(rng: np.random.Generator) -> np.ndarray:
    """Growth rings around an off-image centre, bent by low-frequency noise, with fine grain streaks."""
    y, x = np.mgrid[0:SIZE, 0:SIZE] / SIZE
    warp = sum(rng.uniform(0.01, 0.03) * np.sin(2 * np.pi * (k * y + rng.random())) for k in (1, 2, 3))
    r = np.hypot(x - 1.6 + warp, (y - 0.5) * 0.25)
    rings = 0.5 + 0.5 * np.sin(2 * np.pi * 9 * r)
    grain = rng.normal(0, 1, (SIZE, 1)) * 0.04 + rng.normal(0, 1, (SIZE, SIZE)) * 0.015
    v = 0.72 + 0.2 * rings + grain
    return np.stack([v, 0.86 * v, 0.68 * v], -1)


def cloth(rng: np.random.Generator) -> np.ndarray:
    """A plain weave: alternating warp and weft threads, each thread's shade jittered."""
    y, x = np.mgrid[0:SIZE, 0:SIZE]
    warp_shade = 0.85 + rng.normal(0, 0.03, SIZE)[x]
    weft_shade = 0.78 + rng.normal(0, 0.03, SIZE)[y]
    over = ((x // 2 + y // 2) % 2) == 0
    v = np.where(over, warp_shade, weft_shade) - 0.06 * ((x % 2 == 1) | (y % 2 == 1))
    v = v + rng.normal(0, 0.015, (SIZE, SIZE))
    return np.repeat(v[..., None], 3, -1)


def printed(rng: np.random.Generator) -> np.ndarray:
    """A printed carton: a coloured band, a logo block and rows of 'text' dashes on a light ground."""
    img = np.full((SIZE, SIZE, 3), 0.95)
    band = rng.uniform(0.45, 0.9, 3)
    img[8:22] = band
    img[28:44, 6:26] = rng.uniform(0.5, 0.9, 3)
    for row in range(28, 60, 5):
        x = 32
        while x < SIZE - 4:
            w = int(rng.integers(2, 7))
            img[row:row + 2, x:min(x + w, SIZE - 3)] = 0.55
            x += w + int(rng.integers(1, 3))
    return img


def main() -> None:
    from PIL import Image

    rng = np.random.default_rng(31)
    OUT.mkdir(exist_ok=True)
    for name, fn in (("wood", wood), ("cloth", cloth), ("print", printed)):
        img = (np.clip(fn(rng), 0, 1) * 255).round().astype(np.uint8)
        Image.fromarray(img, "RGB").save(OUT / f"{name}.png", optimize=True)
        print(OUT / f"{name}.png")


if __name__ == "__main__":
    main()
