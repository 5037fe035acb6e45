"""The named domains: ``failure`` (the default), ``randomized`` (wide, for pretraining) and ``shifted`` (the
stand-in target domain).

``failure`` is the generator as it was before domains: every range is the one the code used, every new
effect is off or the identity, so its episodes are those of the code before bit for bit
(``bench/episode_digest.py``).

``shifted`` is disjoint from ``failure`` on every field (``tests/test_domains.py`` checks it). Where it also
lies outside ``randomized``, so that a detector pretrained on ``randomized`` meets values it never saw there
(generalisation rather than coverage):

* visual axes outside ``randomized``: the robot's colour (a dark grey, as the real Baxter seen from its
  head camera; ``randomized`` paints the robot only in light and mid colours), the texture families
  (``shifted`` draws ``cloth`` and ``gradient``, which ``randomized`` never draws), the table colour (a
  teal cloth, below ``randomized``'s red channel);
* acoustic axes outside ``randomized``: the room's reverberation (RT60 0.8-1.2 s against at most 0.7 s)
  and the distant babble (-50..-45 dBFS, louder than ``randomized``'s at most -55 dBFS);
* every other field of ``shifted`` lies inside or overlaps ``randomized``'s range (coverage).

``shifted``'s light scale and exposure sit just above ``failure``'s: higher, its two or three lights turn light
objects white (the first contact sheets, docs/domains.md). Physics and expert ranges of ``shifted`` stay close
to ``failure``'s (objects 5-12 % lighter and 5-12 % grippier, the expert 5-15 % slower): its labels must stay
outcomes (``fino-sim validate --domain shifted``).
"""
from __future__ import annotations

from .domain import Domain

FAILURE = Domain(name="failure", source="preset failure")

RANDOMIZED = Domain(
    name="randomized", source="preset randomized",
    table_tint=(-0.06, 0.04), light_scale=(0.6, 1.3), light_offset_m=(-0.4, 0.4),
    object_mass_scale=(0.85, 1.15), object_friction_scale=(0.9, 1.15), expert_speed_scale=(0.85, 1.1),
    table_rgb=((0.45, 0.4, 0.35), (1.0, 1.0, 1.0)),
    table_texture=("none", "checker", "noise", "wood", "print"),
    object_texture=("none", "checker", "noise", "wood", "print"),
    object_hue_shift_deg=(-30.0, 30.0),
    light_count=(1, 2, 3), light_tilt_deg=(0.0, 25.0), light_temperature_k=(3500.0, 8000.0),
    shadows=(False, True),
    camera_pos_sigma_m=(0.005, 0.02), camera_rot_sigma_deg=(0.5, 2.0), camera_fov_scale=(0.93, 1.07),
    exposure_ev=(-0.5, 0.5), white_balance=(0.85, 1.15),
    robot_rgb=((0.45, 0.45, 0.45), (1.0, 1.0, 1.0)), gripper_rgb=((0.4, 0.4, 0.4), (1.0, 1.0, 1.0)),
    robot_finish=("original", "matte", "satin"),
    rgb_shot_noise=(0.0, 0.0015), rgb_read_noise=(0.0, 3.0), rgb_blur_px=(0.0, 0.6),
    depth_sigma_px=(0.04, 0.12), depth_dropout=(0.0, 0.006),
    mic_gain_db=(-8.0, 4.0), rt60_s=(0.15, 0.7), drr_db=(2.0, 12.0), mic_distance_m=(0.35, 1.0),
    room_noise_dbfs=(-70.0, -52.0), fan_noise_dbfs=(-66.0, -50.0), hum_dbfs=(-84.0, -62.0),
    self_noise_dbfs=(-86.0, -72.0),
    ventilation_dbfs=(-70.0, -52.0), babble_dbfs=(-75.0, -55.0),
)

SHIFTED = Domain(
    name="shifted", source="preset shifted",
    table_tint=(0.025, 0.05), light_scale=(1.16, 1.22), light_offset_m=(0.32, 0.45),
    object_mass_scale=(0.88, 0.95), object_friction_scale=(1.05, 1.12), expert_speed_scale=(0.85, 0.95),
    table_rgb=((0.12, 0.42, 0.42), (0.2, 0.55, 0.55)),               # visual, outside randomized: teal cloth
    table_texture=("cloth", "gradient"),                             # visual, outside randomized
    object_texture=("cloth", "gradient"),                            # visual, outside randomized
    object_hue_shift_deg=(10.0, 25.0),
    light_count=(2, 3), light_tilt_deg=(10.0, 20.0), light_temperature_k=(4000.0, 5000.0),
    shadows=(True,),
    camera_pos_sigma_m=(0.012, 0.018), camera_rot_sigma_deg=(1.2, 1.8), camera_fov_scale=(1.02, 1.06),
    exposure_ev=(0.05, 0.15), white_balance=(1.05, 1.12),
    robot_rgb=((0.12, 0.12, 0.13), (0.22, 0.22, 0.24)),              # visual, outside randomized: dark grey
    gripper_rgb=((0.08, 0.08, 0.08), (0.16, 0.16, 0.17)),            # visual, outside randomized
    robot_finish=("satin", "glossy"),
    rgb_shot_noise=(0.0005, 0.0012), rgb_read_noise=(1.0, 2.5), rgb_blur_px=(0.2, 0.5),
    depth_sigma_px=(0.09, 0.11), depth_dropout=(0.003, 0.005),
    mic_gain_db=(-8.0, -4.5), rt60_s=(0.8, 1.2),                     # acoustic, outside randomized: RT60
    drr_db=(0.0, 2.5), mic_distance_m=(0.95, 1.1),
    room_noise_dbfs=(-55.0, -52.0), fan_noise_dbfs=(-51.0, -48.0), hum_dbfs=(-63.0, -60.0),
    self_noise_dbfs=(-73.5, -72.0),
    ventilation_dbfs=(-58.0, -50.0), babble_dbfs=(-50.0, -45.0),     # acoustic, outside randomized: babble
    background_dbfs=(-48.0, -45.0),
)

PRESETS: dict[str, Domain] = {"failure": FAILURE, "randomized": RANDOMIZED, "shifted": SHIFTED}

#: The axes of ``shifted`` that lie outside ``randomized`` (see the module docstring), by kind.
OUTSIDE_RANDOMIZED = {"visual": ("robot_rgb", "gripper_rgb", "table_texture", "object_texture", "table_rgb"),
                      "acoustic": ("rt60_s", "babble_dbfs")}
