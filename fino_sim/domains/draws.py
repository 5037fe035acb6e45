"""One episode's draws from its ``domain`` rng stage.

Every draw is made for every domain in the same order and number (a field whose range is one value, or an
effect that is off, still consumes its draw), so the stage's sequence never depends on the domain, and it
is drawn whether or not the episode renders or records audio: physics-only and rendered runs of one seed
and domain are the same episode. Each value is ``lo + (hi - lo) * u`` with ``u`` uniform in [0, 1): a
one-value range gives that value exactly (the identity values of ``failure``: 1.0, 0.0 ...).
"""
from __future__ import annotations

import numpy as np

from .domain import Domain

#: Lights a domain can switch on (the arena's own light plus the added ones).
MAX_LIGHTS = 3


def _u(rng: np.random.Generator, r, n: int = 1):
    u = rng.random(n)
    if r is None:
        return None
    v = r[0] + (r[1] - r[0]) * u
    return float(v[0]) if n == 1 else [float(x) for x in v]


def _choice(rng: np.random.Generator, options: tuple):
    u = float(rng.random())
    return options[min(int(u * len(options)), len(options) - 1)]


def _rgb(rng: np.random.Generator, box):
    u = rng.random(3)
    if box is None:
        return None
    lo, hi = np.asarray(box[0]), np.asarray(box[1])
    return [float(x) for x in lo + (hi - lo) * u]


def draw_episode(domain: Domain, rng: np.random.Generator) -> dict:
    """The episode's domain-stage draws (JSON-ready; recorded in its meta under ``randomization.domain``).

    ``seeds`` holds the seeds of child generators for what is drawn per frame or per sample (RGB noise,
    the acoustic background), so that how many frames are rendered changes nothing else.
    """
    d = domain
    out = {
        "object_mass_scale": _u(rng, d.object_mass_scale),
        "object_friction_scale": _u(rng, d.object_friction_scale),
        "expert_speed_scale": _u(rng, d.expert_speed_scale),
        "table_rgb": _rgb(rng, d.table_rgb),
        "table_texture": _choice(rng, d.table_texture),
        "object_texture": _choice(rng, d.object_texture),
        "object_hue_shift_deg": _u(rng, d.object_hue_shift_deg),
        "light_count": _choice(rng, d.light_count),
        "light_tilt_deg": _u(rng, d.light_tilt_deg, MAX_LIGHTS),
        "light_azimuth_deg": _u(rng, (0.0, 360.0), MAX_LIGHTS),
        "extra_light_offset_m": _u(rng, d.light_offset_m, 3 * (MAX_LIGHTS - 1)),
        "light_temperature_k": _u(rng, d.light_temperature_k),
        "shadows": _choice(rng, d.shadows),
        "camera_pos_sigma_m": _u(rng, d.camera_pos_sigma_m),
        "camera_rot_sigma_deg": _u(rng, d.camera_rot_sigma_deg),
        "camera_fov_scale": _u(rng, d.camera_fov_scale),
        "exposure_ev": _u(rng, d.exposure_ev),
        "white_balance_rb": _u(rng, d.white_balance, 2),
        "robot_rgb": _rgb(rng, d.robot_rgb),
        "gripper_rgb": _rgb(rng, d.gripper_rgb),
        "robot_finish": _choice(rng, d.robot_finish),
        "rgb_shot_noise": _u(rng, d.rgb_shot_noise),
        "rgb_read_noise": _u(rng, d.rgb_read_noise),
        "rgb_blur_px": _u(rng, d.rgb_blur_px),
        "depth_sigma_px": _u(rng, d.depth_sigma_px),
        "depth_dropout": _u(rng, d.depth_dropout),
        "ventilation_dbfs": _u(rng, d.ventilation_dbfs),
        "babble_dbfs": _u(rng, d.babble_dbfs),
        "background_dbfs": _u(rng, d.background_dbfs),
        "background_pick": float(rng.random()),
        "seeds": {k: int(s) for k, s in zip(("rgb_noise", "acoustic_background", "textures"),
                                             rng.integers(0, 2 ** 63 - 1, size=3), strict=True)},
    }
    if d.background_dir is None:
        out["background_dbfs"] = None
    return out


def is_identity(draws: dict) -> dict:
    """Which effects are off/identity in these draws (the ``failure`` preset's are all True): the env skips
    those, so that nothing it computes differs from the code before domains existed."""
    return {
        "mass": draws["object_mass_scale"] == 1.0,
        "friction": draws["object_friction_scale"] == 1.0,
        "speed": draws["expert_speed_scale"] == 1.0,
        "hue": draws["object_hue_shift_deg"] == 0.0,
        "lights": (draws["light_count"] == 1 and all(t == 0.0 for t in draws["light_tilt_deg"])
                   and draws["light_temperature_k"] == 6500.0),
        "fov": draws["camera_fov_scale"] == 1.0,
        "rgb": (draws["exposure_ev"] == 0.0 and draws["white_balance_rb"] == [1.0, 1.0]
                and draws["rgb_shot_noise"] == 0.0 and draws["rgb_read_noise"] == 0.0 and draws["rgb_blur_px"] == 0.0),
        "robot": draws["robot_rgb"] is None and draws["gripper_rgb"] is None and draws["robot_finish"] == "original",
    }
