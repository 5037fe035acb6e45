"""The :class:`Domain`: one field per quantity the generator randomizes, validated where it is made.

Field kinds (each field's ``metadata["kind"]``):

* ``range``: ``(lo, hi)`` with ``lo <= hi`` inside the field's ``bounds``; drawn uniformly per episode
  (``lo == hi`` is that value every episode).
* ``optional_range``: a ``range`` or None / ``"off"`` (the effect is off).
* ``choice``: a non-empty tuple of values from the field's ``choices``; one is drawn per episode.
* ``rgb_box``: None / ``"off"`` (the model's own colours) or ``((r, g, b), (r, g, b))``, the low and high corners
  of a colour box in [0, 1], drawn uniformly per channel.
* ``path``: None or a folder (of WAV files).

Ranges of quantities drawn before this package existed keep their draws where they were (the same rng
stage, the same call order), so the ``failure`` preset, whose ranges are those of the code before,
gives the same episodes bit for bit; every other draw comes from the episode's ``domain`` rng stage.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Optional, Union

Range = tuple[float, float]

#: The texture families a texture field may name: ``none`` (flat colour, today's look), MuJoCo's built-in
#: procedural textures (``checker``, ``gradient``, ``noise``: built at compile time from numbers) and the
#: image textures bundled in ``assets/textures/`` (``wood``, ``cloth``, ``print``; made by
#: ``assets/make_textures.py``).
TEXTURE_FAMILIES = ("none", "checker", "gradient", "noise", "wood", "cloth", "print")
ROBOT_FINISHES = ("original", "matte", "satin", "glossy")


def _f(default, kind: str, doc: str, bounds: tuple = (-math.inf, math.inf), choices: tuple = (), stage: str = "domain"):
    """A Domain field: ``stage`` is the rng stage its per-episode draw comes from."""
    return field(default=default, metadata={"kind": kind, "doc": doc, "bounds": bounds, "choices": choices,
                                            "stage": stage})


@dataclass(frozen=True)
class Domain:
    """What one dataset's episodes are drawn from. Make one with :func:`fino_sim.domains.load_domain` (a
    preset name or a TOML/JSON file); every field is checked here, and an error names the source, the
    field and the valid values. Frozen and hashable: an env is built (and cached) per domain.
    """

    name: str = "failure"
    # -- scene: drawn by the env's ``layout`` stage since before domains existed --------------------
    table_tint: Range = _f((-0.04, 0.02), "range", "added to each RGB channel of the table's colour",
                           (-0.5, 0.5), stage="layout")
    light_scale: Range = _f((0.75, 1.15), "range", "factor on the nominal light's diffuse intensity", (0.0, 3.0),
                            stage="layout")
    light_offset_m: Range = _f((-0.3, 0.3), "range", "offset of each light's position per axis (m)", (-2.0, 2.0),
                               stage="layout")
    # -- physics and expert (domain stage, applied on top of each task's own per-object ranges) ----
    object_mass_scale: Range = _f((1.0, 1.0), "range", "factor on every task object's mass (and inertia)",
                                  (0.2, 5.0))
    object_friction_scale: Range = _f((1.0, 1.0), "range", "factor on every task object's sliding friction",
                                      (0.2, 5.0))
    expert_speed_scale: Range = _f((1.0, 1.0), "range", "factor on the scripted expert's speeds (its "
                                   "parameters named *speed*)", (0.3, 2.0))
    # -- visual -----------------------------------------------------------------------------------
    table_rgb: Optional[tuple] = _f(None, "rgb_box", "the table's colour (None: the task's white table)")
    table_texture: tuple = _f(("none",), "choice", "texture family of the table top", choices=TEXTURE_FAMILIES)
    object_texture: tuple = _f(("none",), "choice", "texture family of the task objects (one per episode)",
                               choices=TEXTURE_FAMILIES)
    object_hue_shift_deg: Range = _f((0.0, 0.0), "range", "rotation of every task object's colour hue (deg)",
                                     (-180.0, 180.0))
    light_count: tuple = _f((1,), "choice", "lights on (the arena's own light first, then added ones)",
                            choices=(1, 2, 3))
    light_tilt_deg: Range = _f((0.0, 0.0), "range", "tilt of each light's direction away from nominal (deg; "
                               "azimuth drawn uniformly)", (0.0, 60.0))
    light_temperature_k: Range = _f((6500.0, 6500.0), "range", "colour temperature of the lights (K; 6500 K is "
                                    "the nominal white)", (2000.0, 12000.0))
    shadows: tuple = _f((False,), "choice", "shadow maps on or off", choices=(False, True))
    camera_pos_sigma_m: Range = _f((0.01, 0.01), "range", "std of the head camera's position jitter per axis (m)",
                                   (0.0, 0.1))
    camera_rot_sigma_deg: Range = _f((1.0, 1.0), "range", "std of the head camera's rotation jitter per axis (deg)",
                                     (0.0, 10.0))
    camera_fov_scale: Range = _f((1.0, 1.0), "range", "factor on the head camera's field of view (tangent of the "
                                 "half angle)", (0.5, 1.5))
    exposure_ev: Range = _f((0.0, 0.0), "range", "exposure offset in stops (RGB x 2**ev)", (-3.0, 3.0))
    white_balance: Range = _f((1.0, 1.0), "range", "red and blue gains of the white balance (each drawn)",
                              (0.5, 2.0))
    # -- robot appearance ---------------------------------------------------------------------------
    robot_rgb: Optional[tuple] = _f(None, "rgb_box", "paint colour of the robot's links (None: robosuite's)")
    gripper_rgb: Optional[tuple] = _f(None, "rgb_box", "paint colour of the gripper (None: robosuite's)")
    robot_finish: tuple = _f(("original",), "choice", "material of the robot and gripper: specular/shininess",
                             choices=ROBOT_FINISHES)
    # -- sensor noise -------------------------------------------------------------------------------
    rgb_shot_noise: Range = _f((0.0, 0.0), "range", "RGB shot noise: std = sqrt(k * I) with I in [0, 1]",
                               (0.0, 0.01))
    rgb_read_noise: Range = _f((0.0, 0.0), "range", "RGB read noise std (8-bit levels)", (0.0, 20.0))
    rgb_blur_px: Range = _f((0.0, 0.0), "range", "Gaussian blur std of the RGB image (pixels of the image)",
                            (0.0, 3.0))
    depth_sigma_px: Range = _f((0.07, 0.07), "range", "structured-light disparity noise std (sensor pixels)",
                               (0.0, 1.0))
    depth_dropout: Range = _f((0.002, 0.002), "range", "depth pixels dropped at random (share)", (0.0, 0.2))
    # -- acoustic (today's AudioConfig ranges, drawn by the ``audio`` stage) ------------------------
    mic_gain_db: Range = _f((-4.0, 4.0), "range", "microphone gain (dB)", (-30.0, 12.0), stage="audio")
    rt60_s: Range = _f((0.2, 0.7), "range", "room reverberation time RT60 (s)", (0.05, 3.0), stage="audio")
    drr_db: Range = _f((3.0, 10.0), "range", "direct-to-reverberant ratio (dB)", (-10.0, 30.0), stage="audio")
    mic_distance_m: Range = _f((0.4, 0.9), "range", "microphone to sources (m)", (0.1, 3.0), stage="audio")
    room_noise_dbfs: Range = _f((-66.0, -56.0), "range", "pink room noise (dBFS)", (-120.0, -20.0), stage="audio")
    fan_noise_dbfs: Range = _f((-62.0, -52.0), "range", "robot cooling fans (dBFS)", (-120.0, -20.0), stage="audio")
    hum_dbfs: Range = _f((-80.0, -64.0), "range", "mains hum (dBFS)", (-120.0, -20.0), stage="audio")
    self_noise_dbfs: Range = _f((-82.0, -74.0), "range", "microphone self-noise floor (dBFS)", (-120.0, -20.0),
                                stage="audio")
    # -- acoustic background (domain stage; None: off) ---------------------------------------------
    ventilation_dbfs: Optional[tuple] = _f(None, "optional_range", "ventilation: broadband air noise with a "
                                           "blade-pass hum (dBFS RMS)", (-120.0, -20.0))
    babble_dbfs: Optional[tuple] = _f(None, "optional_range", "distant babble of several talkers (dBFS RMS)",
                                      (-120.0, -20.0))
    background_dir: Optional[str] = _f(None, "path", "folder of WAV recordings mixed in as background "
                                       "(resampled to 16 kHz, looped)")
    background_dbfs: Range = _f((-60.0, -50.0), "range", "RMS level of the recorded background (dBFS)",
                                (-120.0, -20.0))
    #: where the domain came from (a preset name or a file), for error messages; not part of equality
    source: str = field(default="<preset>", compare=False)

    def __post_init__(self):
        for f in fields(self):
            if f.name in ("name", "source"):
                continue
            object.__setattr__(self, f.name, _check(self.source, f, getattr(self, f.name)))
        if not isinstance(self.name, str) or not self.name:
            raise DomainError(f"{self.source}: field 'name' must be a non-empty string, got {self.name!r}")

    # -- views ------------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """JSON-ready fields (tuples as lists), what ``dataset.json`` and episode meta record."""
        return {f.name: _jsonable(getattr(self, f.name)) for f in fields(self) if f.name != "source"}

    @classmethod
    def from_dict(cls, d: dict, source: str = "<dict>") -> "Domain":
        unknown = sorted(set(d) - set(field_names()) - {"source"})
        if unknown:
            raise DomainError(f"{source}: unknown field(s) {', '.join(unknown)}; valid fields: "
                              f"{', '.join(field_names())}")
        return cls(**{k: v for k, v in d.items() if k != "source"}, source=source)

    def replace(self, source: Optional[str] = None, **changes) -> "Domain":
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "source"}
        unknown = sorted(set(changes) - set(d))
        if unknown:
            raise DomainError(f"{source or self.source}: unknown field(s) {', '.join(unknown)}; valid fields: "
                              f"{', '.join(field_names())}")
        d.update(changes)
        return Domain(**d, source=source or self.source)

    @property
    def textured(self) -> bool:
        """Whether any texture family other than ``none`` can be drawn (textures are compiled into the model)."""
        return any(t != "none" for t in self.table_texture + self.object_texture)

    @property
    def max_lights(self) -> int:
        return max(self.light_count)

    @property
    def any_shadows(self) -> bool:
        return True in self.shadows


class DomainError(ValueError):
    """A domain that does not validate; the message names the source, the field and the valid values."""


def field_names() -> list[str]:
    return [f.name for f in fields(Domain) if f.name != "source"]


def field_kind(name: str) -> str:
    return {f.name: f.metadata.get("kind") for f in fields(Domain)}[name]


def _jsonable(v):
    if isinstance(v, tuple):
        return [_jsonable(x) for x in v]
    return v


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check(source: str, f, v):
    """The field's value, normalised (lists -> tuples, numbers -> float), or a DomainError."""
    kind, doc, (lo_b, hi_b), choices = f.metadata["kind"], f.metadata["doc"], f.metadata["bounds"], \
        f.metadata["choices"]
    where = f"{source}: field {f.name!r} ({doc})"
    if kind in ("optional_range", "rgb_box") and (v is None or v == "off"):
        return None     # "off": TOML has no null
    if kind in ("range", "optional_range"):
        if not isinstance(v, (list, tuple)) or len(v) != 2 or not all(_number(x) for x in v):
            off = ', or "off"' if kind != "range" else ""
            raise DomainError(f"{where} must be [lo, hi], two numbers{off}, got {v!r}")
        lo, hi = float(v[0]), float(v[1])
        if not lo <= hi:
            raise DomainError(f"{where} must have lo <= hi, got {v!r}")
        if lo < lo_b or hi > hi_b:
            raise DomainError(f"{where} must lie within [{lo_b:g}, {hi_b:g}], got {v!r}")
        return (lo, hi)
    if kind == "choice":
        if isinstance(v, (str, int, bool)):
            v = (v,)
        if not isinstance(v, (list, tuple)) or not v:
            raise DomainError(f"{where} must be a non-empty list of {list(choices)}, got {v!r}")
        out = []
        for x in v:
            ok = any(x == c and type(x) is type(c) for c in choices)
            if not ok:
                raise DomainError(f"{where}: {x!r} is not valid; valid values: {', '.join(map(repr, choices))}")
            if x not in out:
                out.append(x)
        return tuple(out)
    if kind == "rgb_box":
        ok = (isinstance(v, (list, tuple)) and len(v) == 2
              and all(isinstance(c, (list, tuple)) and len(c) == 3 and all(_number(x) and 0 <= x <= 1 for x in c)
                      for c in v))
        if not ok:
            raise DomainError(f"{where} must be \"off\" (the model's own colours) or [[r, g, b], [r, g, b]] (low "
                              f"and high corners, each in [0, 1]), got {v!r}")
        lo, hi = (tuple(float(x) for x in c) for c in v)
        if not all(a <= b for a, b in zip(lo, hi, strict=True)):
            raise DomainError(f"{where}: the low corner must be <= the high corner per channel, got {v!r}")
        return (lo, hi)
    if kind == "path":
        if v is None:
            return None
        if not isinstance(v, str) or not v:
            raise DomainError(f"{where} must be null or a folder path, got {v!r}")
        p = Path(v).expanduser()
        if not p.is_dir():
            raise DomainError(f"{where}: {v!r} is not a folder")
        if not any(q.suffix.lower() == ".wav" for q in p.iterdir()):
            raise DomainError(f"{where}: {v!r} holds no .wav file")
        return str(p)
    raise AssertionError(kind)  # pragma: no cover


# -- comparing domains ---------------------------------------------------------------------------------
def disjoint(name: str, a, b) -> bool:
    """Whether field ``name`` of two domains can draw no common value.

    ``range``: the intervals do not meet (a point range counts); ``optional_range``: one is off and the other
    on, or both on and their ranges do not meet; ``choice``: no common value; ``rgb_box``: one is the model's
    own colours and the other a box, or the boxes are apart on some channel; ``path``: different folders.
    """
    kind = field_kind(name)
    if kind in ("range", "optional_range"):
        if a is None or b is None:
            return (a is None) != (b is None)
        return a[1] < b[0] or b[1] < a[0]
    if kind == "choice":
        return not set(a) & set(b)
    if kind == "rgb_box":
        if a is None or b is None:
            return (a is None) != (b is None)
        return any(a[1][c] < b[0][c] or b[1][c] < a[0][c] for c in range(3))
    return a != b


def outside(name: str, a, b) -> bool:
    """Whether field ``name`` of domain ``a`` draws only values that ``b`` never draws (for ranges and
    boxes: the same as :func:`disjoint`)."""
    return disjoint(name, a, b)


def load_file(path: Union[str, Path], presets: dict) -> Domain:
    """A user's domain file: TOML (``tomllib``) or JSON, ``base = "<preset>"`` and fields to override."""
    path = Path(path)
    src = str(path)
    try:
        text = path.read_bytes()
    except OSError as e:
        raise DomainError(f"{src}: cannot read the domain file ({e.strerror})") from None
    try:
        if path.suffix.lower() == ".toml":
            import tomllib

            data: Any = tomllib.loads(text.decode())
        elif path.suffix.lower() == ".json":
            data = json.loads(text)
        else:
            raise DomainError(f"{src}: a domain file must end in .toml or .json")
    except (ValueError, UnicodeDecodeError) as e:
        if isinstance(e, DomainError):
            raise
        raise DomainError(f"{src}: not valid {path.suffix[1:].upper()}: {e}") from None
    if not isinstance(data, dict):
        raise DomainError(f"{src}: the file must hold a table/object of fields, got {type(data).__name__}")
    base = data.pop("base", None)
    if base is None or base not in presets:
        raise DomainError(f"{src}: field 'base' must name the preset the file starts from; valid presets: "
                          f"{', '.join(presets)}, got {base!r}")
    data.setdefault("name", path.stem)
    return presets[base].replace(source=src, **data)
