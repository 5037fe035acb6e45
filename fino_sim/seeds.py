"""Per-stage randomness of an episode: one generator per stage, each from its own child of the seed."""
from __future__ import annotations

import numpy as np

#: Randomness stages of an episode, in ``SeedSequence.spawn`` order (append new stages at the end:
#: inserting one renumbers the children after it): robosuite's samplers, the scene (table, lights,
#: objects, injected magnitudes drawn by the task), the scripted expert, the head camera's pose jitter,
#: the depth noise, the audio (contact sounds, robot noise, room), the domain's draws
#: (:func:`fino_sim.domains.draw_episode`: textures, lights, robot colours, RGB noise, acoustic background ...).
RNG_STAGES = ("scene", "layout", "expert", "camera", "depth_noise", "audio", "domain")


def stage_rngs(seed: int) -> dict[str, np.random.Generator]:
    """Stage name (``RNG_STAGES``) -> a generator on that stage's child of ``SeedSequence(seed)``."""
    children = np.random.SeedSequence(seed).spawn(len(RNG_STAGES))
    return {name: np.random.default_rng(c) for name, c in zip(RNG_STAGES, children, strict=True)}
