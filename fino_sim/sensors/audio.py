"""Contact audio: what a microphone on the robot's lower torso hears, synthesized from physics logs.

Sources (each driven by the logged simulation, never by the injected intent):

* impacts: modal synthesis (van den Doel & Pai, FoleyAutomatic 2001; Traer et al., PyImpact 2019).
  Every body that sounds gets a bank of damped sinusoids from its material table
  (``assets/materials.json``), jittered per object (frequencies +-``freq_jitter``, gains, RT60s).
  An impact drives both bodies with a half-sine force pulse of area J and Hertz width tau, so a
  slow or soft contact (long tau) is dull and a fast hard one bright. A body's response is the
  velocity change J/m (m = its mass, or the material's ``static_modal_mass_kg`` for bodies
  welded to the world) times a radiation factor sqrt(size/5 cm) clipped to 0.3..1.5, times the
  material's ``loudness_db``; ``click_db`` adds the pulse itself (rigid-body acceleration noise).
* sliding: a 1/f^beta profile read along the travelled distance (a "phonograph needle"), scaled
  by normal force and (v/v_ref)^exponent, through the same resonators.
* beads: every bead contact is an impact of material ``"bead"`` (short bright clicks) that also
  rings the body it hits (cup vs table sound different through that body's modes).
* robot: gear/motor whine per joint at frequency c_j·|qdot_j| (3 harmonics, tooth-mesh model) and a
  broadband motor noise, both following joint speed; the gripper motor while its fingers move,
  with a click when they start and stop.
* room and microphone: a room impulse response (direct path after d/343 s, a few early
  reflections, exponentially decaying noise tail with RT60 from ``rt60_range_s`` at a
  direct-to-reverberant ratio from ``drr_db_range``), room noise (pink), robot cooling fans,
  mains hum, microphone self-noise, a per-episode gain and the microphone's band limits.

Level calibration (dBFS re full scale 1.0 = int16 32767; ``to_int16`` writes that scale). A real
16-bit recording has its background far above the quantization floor and loud events just below
clipping; the defaults place them so (figures measured with ``AudioConfig()`` over 6-10 seeds on
the raw MuJoCo scenes of ``tests/test_audio.py``; reproduce with the calls there):

* int16 quantization: 1 LSB = -90.3 dBFS, quantization noise ~ -101 dBFS RMS.
* background (robot still): room noise -66..-56, fans -62..-52, hum -80..-64, mic self-noise
  -82..-74 dBFS RMS, gain +-4 dB: measured -62..-52 dBFS RMS (median -56, ~50 LSB RMS), i.e.
  40-50 dB above the quantization floor, like a USB webcam microphone in a lab next to a
  powered robot.
* robot whine: ``whine_dbfs_range`` -52..-42 dBFS RMS with every joint at 1 rad/s (all 7 joints at
  0.3 rad/s: about -54..-42, median -49, 8 dB below the -46..-34 measured with the earlier
  -44..-34 range): the dominant background while the arm moves, above the room's -62..-52 and
  ~10-15 dB under a 6 cm wooden cube dropped 5-12 cm (300 ms RMS -30..-23 dBFS); with the earlier
  range a drop's 300 ms stood only 4-9 dB above the same episode without the drop.
* gripper: ``gripper_dbfs_range`` -62..-52 dBFS RMS at ``gripper_ref_speed`` (0.05, summed finger
  speed); the fingers open at 0.10-0.14 (Baxter, Panda), 6-8 dB above that, so a gripper motor
  opening or closing sounds at about -55..-44 dBFS: as loud as the arm moving at typical speeds,
  a small gear motor's share of the robot's noise. It was -46..-36, which put the opening gripper
  at -39..-28 dBFS, louder than the arm and than a 3 cm cube falling 3 cm off a tower
  (300 ms RMS about -42 dBFS): the gripper, which opens right before a collapse, was then the
  loudest thing in the 300 ms after it (collapse twins 3/20 at >= 10 dB).
* impacts: ``level_dbfs`` = -14 dBFS is the peak of a 5 cm, 0-dB-loudness body ringing after a
  1 m/s velocity change. A 0.2 kg wooden box dropped 15 cm on the table peaks at -7 dBFS
  (median; max -3), 30 cm at -3 (max 0, clipping < 0.01 % of a 0.8 s clip); ceramic and metal
  are ~1-3 dB quieter than wood, plastics and cardboard 5-12 dB. The same box placed at 3 cm/s
  is 13-33 dB quieter over the 300 ms after contact (robot moving at 0.1-0.3 rad/s in both).
  Clipped samples are clipped (never wrapped) and counted (``return_info=True``).
* scraping: ``scrape_db`` = +15 makes a 0.3 kg hard-plastic box pushed at 0.12 m/s scrape at
  -45..-36 dBFS RMS (median -40): audible over a slowly moving arm, far below a drop.

Streaming (:class:`AudioStream`; :func:`synthesize` is one stream advanced once). Every source is
causal and computed in 5 ms frames on a fixed grid with its state carried (resonator states, IIR
filter states, the room response's partitioned convolution, each sliding pair's surface profile
and travelled distance), so the samples of each control step can be emitted as it ends and the
concatenated blocks equal the offline signal bit for bit. Noise levels are set by analytic scale
factors (the RMS of each noise filter for unit white noise) instead of the signal's own RMS; room
noise is pink from ~11 Hz (it was pink from 1/duration, so long episodes were quieter). The stream
delivers samples 113 samples (7 ms at 2 ms substeps) behind the simulation clock (the contact
logger dates contacts up to a substep late), every sound at its physical time in the signal; robot
speeds follow the log one control step late (see :class:`AudioStream`). A sliding run is heard once it
has travelled ``min_slide_distance_m``, from the slide entries whose power reaches
``min_slide_power_w``; its envelope is smoothed over ``scrape_smooth_s`` (no fades at run ends).
Re-measured with the stream (24 seeds, same scenes): 15 cm drop peak median -7 dBFS (quartiles
-10..-4; before: -7.5, -10..-4), 30 cm -3 (quartiles -7..-1, max 0; 5 of 24 clips clip, worst
0.5 % of a 0.8 s clip; before 4 of 24, worst 0.09 %); placement 18-33 dB quieter; background
(0.8 s clips) and scraping unchanged within 1 dB.

FINO-Net's front end reads ``to_int16(audio).astype(np.float32)`` without normalization, so these
absolute levels set its first MFCC.
"""
from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Optional

import numpy as np
from scipy import signal

from fino_sim.assets import ASSETS_DIR

MATERIALS_FILE = ASSETS_DIR / "materials.json"
SPEED_OF_SOUND = 343.0       # m/s, air at 20 C
RADIATION_REF_M = 0.05       # bounding radius of the body whose radiation factor is 1
INT16_FULL_SCALE = 32767


# ---------------------------------------------------------------------------------------------
# Materials
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Material:
    name: str
    density_kg_m3: float
    youngs_pa: float
    poisson: float
    restitution: float
    loudness_db: float
    ref_size_m: float
    size_exponent: float
    modes: tuple                  # ((freq_hz, gain_db, rt60_s), ...) at ref_size_m
    roughness_db: float
    roughness_beta: float
    click_db: float
    voices: int
    static_modal_mass_kg: float
    source: tuple = ()
    notes: str = ""

    @property
    def hertz_compliance(self) -> float:
        """(1 - nu^2)/E, the material's share of 1/E*."""
        return (1.0 - self.poisson ** 2) / self.youngs_pa


_POSITIVE = ("density_kg_m3", "youngs_pa", "ref_size_m", "static_modal_mass_kg")


def _parse_material(name: str, raw: dict, path: Path, sources: dict) -> Material:
    where = f"{path}: materials.{name}"
    known = {f.name for f in fields(Material)} - {"name"}
    extra = set(raw) - known
    missing = {f.name for f in fields(Material) if f.name not in ("name", "source", "notes")} - set(raw)
    if extra or missing:
        raise ValueError(f"{where}: unexpected fields {sorted(extra)} / missing fields {sorted(missing)}")
    for key in _POSITIVE:
        if not float(raw[key]) > 0:
            raise ValueError(f"{where}.{key} must be > 0, got {raw[key]!r}")
    if not 0 <= float(raw["restitution"]) <= 1:
        raise ValueError(f"{where}.restitution must be in [0, 1], got {raw['restitution']!r}")
    if not 0 <= float(raw["poisson"]) < 0.5:
        raise ValueError(f"{where}.poisson must be in [0, 0.5), got {raw['poisson']!r}")
    modes = raw["modes"]
    if not modes or any(len(m) != 3 or not (m[0] > 0 and m[2] > 0) for m in modes):
        raise ValueError(f"{where}.modes must be a non-empty list of [freq_hz > 0, gain_db, rt60_s > 0]")
    for s in raw.get("source", ()):
        if s not in sources:
            raise ValueError(f"{where}.source names {s!r}, which is not in the file's 'sources'")
    if int(raw["voices"]) < 0:
        raise ValueError(f"{where}.voices must be >= 0, got {raw['voices']!r}")
    vals = {k: raw[k] for k in raw}
    vals["modes"] = tuple(tuple(float(x) for x in m) for m in modes)
    vals["source"] = tuple(raw.get("source", ()))
    vals["voices"] = int(raw["voices"])
    return Material(name=name, **vals)


@functools.lru_cache(maxsize=8)
def _load(path: str) -> dict:
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"cannot read material table {p}: {err}") from err
    if "materials" not in doc or "sources" not in doc:
        raise ValueError(f"{p}: expected top-level 'materials' and 'sources' fields")
    mats = {k: _parse_material(k, v, p, doc["sources"]) for k, v in doc["materials"].items()}
    pairs = {}
    for key, gain in doc.get("pair_gain_db", {}).items():
        names = key.split("+")
        if len(names) != 2 or any(x not in mats for x in names):
            raise ValueError(f"{p}: pair_gain_db key {key!r} must be 'material+material' with known materials")
        pairs[frozenset(names)] = float(gain)
    return {"materials": mats, "pairs": pairs}


def load_materials(path: Optional[str | Path] = None) -> dict[str, Material]:
    """Material name -> :class:`Material`, from ``assets/materials.json`` unless ``path`` is given."""
    return dict(_load(str(Path(path or MATERIALS_FILE).resolve()))["materials"])


def pair_gain_db(a: str, b: str, path: Optional[str | Path] = None) -> float:
    """Extra level (dB) of impacts between materials ``a`` and ``b`` (``pair_gain_db`` in the table)."""
    return _load(str(Path(path or MATERIALS_FILE).resolve()))["pairs"].get(frozenset((a, b)), 0.0)


# ---------------------------------------------------------------------------------------------
# Robot log and configuration
# ---------------------------------------------------------------------------------------------
class RobotSoundLog:
    """Per control step: time (s, sim clock), joint velocities of the working arm (rad/s), gripper.

    ``gripper`` is the finger joint velocity (scalar or vector, any sign; magnitudes are summed),
    e.g. ``data.qvel[gripper_dof_ids]``. The gripper sound follows the fingers' actual motion.
    """

    def __init__(self):
        self._t: list[float] = []
        self._q: list[np.ndarray] = []
        self._g: list[float] = []

    def append(self, t: float, qvel, gripper=0.0) -> None:
        q = np.abs(np.asarray(qvel, np.float64).ravel())
        if self._q and q.shape != self._q[0].shape:
            raise ValueError(f"RobotSoundLog.append: qvel has {q.size} joints, earlier steps had {self._q[0].size}")
        if self._t and t < self._t[-1]:
            raise ValueError(f"RobotSoundLog.append: time {t} is before the previous step {self._t[-1]}")
        if not np.all(np.isfinite(q)):
            raise ValueError(f"RobotSoundLog.append: qvel at t={t} is not finite: {q}")
        self._t.append(float(t))
        self._q.append(q)
        self._g.append(float(np.abs(np.asarray(gripper, np.float64)).sum()))

    def __len__(self) -> int:
        return len(self._t)

    def to_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if not self._t:
            return np.zeros(0), np.zeros((0, 0)), np.zeros(0)
        return np.asarray(self._t), np.stack(self._q), np.asarray(self._g)


Range = tuple[float, float]


@dataclass
class AudioConfig:
    """Synthesis settings; every ``*_range`` is drawn uniformly per episode from the rng."""

    sample_rate: int = 16000
    level_dbfs: float = -14.0                 # impact peak per 1 m/s velocity change (see module doc)
    gain_db_range: Range = (-4.0, 4.0)        # microphone gain / automatic gain control
    rt60_range_s: Range = (0.2, 0.7)          # tabletop labs
    drr_db_range: Range = (3.0, 10.0)         # direct-to-reverberant ratio at ~0.5 m
    mic_distance_range_m: Range = (0.4, 0.9)
    room_noise_dbfs_range: Range = (-66.0, -56.0)
    fan_noise_dbfs_range: Range = (-62.0, -52.0)
    hum_dbfs_range: Range = (-80.0, -64.0)
    self_noise_dbfs_range: Range = (-82.0, -74.0)
    mains_hz: tuple = (50.0, 60.0)
    whine_dbfs_range: Range = (-52.0, -42.0)  # RMS with every joint at whine_ref_speed
    whine_ref_speed: float = 1.0              # rad/s
    whine_hz_per_rad_s: Range = (250.0, 1200.0)
    gripper_dbfs_range: Range = (-62.0, -52.0)  # RMS at gripper_ref_speed (see module doc)
    gripper_ref_speed: float = 0.05           # finger speed (m/s or rad/s) at the reference level
    gripper_hz_per_speed: Range = (3000.0, 8000.0)
    highpass_hz_range: Range = (60.0, 120.0)
    lowpass_hz_range: Range = (6500.0, 7600.0)
    scrape_db: float = 15.0                   # scraping level offset (see module doc)
    min_slide_power_w: float = 1e-3           # slides with mean normal force x speed below are silent
    scrape_ref_speed: float = 0.1             # m/s
    scrape_speed_exponent: float = 1.0        # level ~ 20*exponent*log10(v/v_ref) dB
    scrape_dx_m: float = 2e-5                 # spatial step of the surface profile
    freq_jitter: float = 0.1                  # +-10 % per object
    gain_jitter_db: float = 2.0               # per mode per object
    impact_jitter_db: float = 1.5             # per impact per body
    max_ring_s: float = 1.0
    min_slide_distance_m: float = 1e-3        # a sliding run is heard once it has travelled this far
    scrape_smooth_s: float = 0.002            # time constant of the scrape's speed/force envelope
    robot_ramp_s: float = 0.05                # joint/finger speeds reach each logged value this late

    def __post_init__(self):
        if int(self.sample_rate) < 8000:
            raise ValueError(f"AudioConfig.sample_rate must be >= 8000 Hz, got {self.sample_rate!r}")
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name.endswith("_range") or f.name.endswith("_range_s") or f.name.endswith("_range_m") \
                    or f.name in ("whine_hz_per_rad_s", "gripper_hz_per_speed"):
                if len(v) != 2 or not v[0] <= v[1]:
                    raise ValueError(f"AudioConfig.{f.name} must be (low, high) with low <= high, got {v!r}")
        positive = ("min_slide_power_w", "whine_ref_speed", "gripper_ref_speed", "scrape_ref_speed",
                    "scrape_dx_m", "max_ring_s", "scrape_smooth_s", "robot_ramp_s")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"AudioConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if self.rt60_range_s[0] <= 0:
            raise ValueError(f"AudioConfig.rt60_range_s must be > 0, got {self.rt60_range_s!r}")
        if not self.lowpass_hz_range[1] < 0.5 * self.sample_rate:
            raise ValueError(f"AudioConfig.lowpass_hz_range {self.lowpass_hz_range} must stay below "
                             f"Nyquist ({0.5 * self.sample_rate} Hz)")
        if not self.mains_hz or min(self.mains_hz) <= 0:
            raise ValueError(f"AudioConfig.mains_hz must list mains frequencies > 0, got {self.mains_hz!r}")
        if not 0 <= self.freq_jitter < 0.5:
            raise ValueError(f"AudioConfig.freq_jitter must be in [0, 0.5), got {self.freq_jitter!r}")


def _db(x: float) -> float:
    return 10.0 ** (x / 20.0)


def _draw(rng: np.random.Generator, r: Range) -> float:
    return float(rng.uniform(r[0], r[1]))


def to_int16(audio: np.ndarray) -> np.ndarray:
    """float waveform in [-1, 1] -> int16 samples (clipped, never wrapped)."""
    return np.round(np.clip(np.asarray(audio, np.float64), -1.0, 1.0) * INT16_FULL_SCALE).astype(np.int16)


# ---------------------------------------------------------------------------------------------
# Building blocks (all causal: state carried from one frame to the next)
# ---------------------------------------------------------------------------------------------
#: Internal frame (samples). Everything is computed frame by frame on a fixed grid, whatever the
#: caller's block lengths, so the offline signal and any streamed one are the same numbers.
FRAME = 80
#: The robot's sound is computed this many frames at a time (800 samples = one 20 Hz control step).
ROBOT_BLOCK = 10


def _noise_gain(sos: np.ndarray, n: int = 1 << 15) -> float:
    """RMS of ``sosfilt(sos, white unit-variance noise)``: the impulse response's energy."""
    imp = np.zeros(n)
    imp[0] = 1.0
    return float(np.sqrt(np.sum(signal.sosfilt(sos, imp) ** 2)))


# Pinking filter (J. O. Smith, "Spectral Audio Signal Processing", pink noise example): 1/f within
# +-0.5 dB from ~0.0007 fs (11 Hz at 16 kHz) up; flat below.
_PINK_SOS = signal.tf2sos([0.049922035, -0.095993537, 0.050612699, -0.004408786],
                          [1.0, -2.494956002, 2.017265875, -0.522189400])
_PINK_GAIN = _noise_gain(_PINK_SOS, 1 << 16)


try:  # the C loop behind signal.sosfilt, without its per-call argument handling (~80 us a call)
    from scipy.signal._sosfilt import _sosfilt
except ImportError:  # pragma: no cover
    _sosfilt = None


class _Filter:
    """``sosfilt`` with its state carried, output scaled by ``scale``."""

    def __init__(self, sos: np.ndarray, scale: float = 1.0):
        self.sos, self.scale = np.ascontiguousarray(sos, np.float64), scale
        self.zi = np.zeros((1, len(sos), 2))

    def __call__(self, x: np.ndarray, zi: Optional[np.ndarray] = None) -> np.ndarray:
        """Filter ``x`` (samples, or rows of samples with ``zi`` of shape (rows, sections, 2), updated)."""
        if zi is None:
            return self(x[None], self.zi)[0]
        if _sosfilt is None:
            y, z = signal.sosfilt(self.sos, x, axis=-1, zi=np.moveaxis(zi, 0, 1))
            zi[...] = np.moveaxis(z, 1, 0)
        else:
            y = np.array(x, np.float64, order="C")
            _sosfilt(self.sos, y, zi)
        return y * self.scale if self.scale != 1.0 else y


class _Chunked:
    """A source that reads no log (noise, hum), computed ``CHUNK`` samples at a time on a fixed grid."""

    CHUNK = 4000

    def __init__(self, gen):
        self.gen, self.a, self.buf = gen, 0, None

    def __call__(self, a: int, n: int) -> np.ndarray:
        if self.buf is None:
            self.buf = self.gen(0, self.CHUNK)
        end = self.a + self.buf.shape[-1]
        if a + n > end:
            keep = min(a, end) - self.a
            parts = [self.buf[..., keep:]]
            while end < a + n:
                parts.append(self.gen(end, self.CHUNK))
                end += self.CHUNK
            self.buf, self.a = np.concatenate(parts, axis=-1), self.a + keep
        return self.buf[..., a - self.a:a - self.a + n]


def _band(lo: float, hi: float, fs: int) -> _Filter:
    """2nd-order Butterworth band-pass whose output is unit RMS for unit white noise."""
    sos = signal.butter(2, [lo, hi], btype="bandpass", fs=fs, output="sos")
    return _Filter(sos, 1.0 / _noise_gain(sos))


class _Profile:
    """1/f^beta surface profile along the travelled distance (one sample per ``scrape_dx_m``), unit RMS.

    A sum of one-pole low-passes of one white sequence with corners an octave apart (0.5 down to
    1/4096 cycles per sample) weighted by corner^(-beta/2) has a 1/f^beta spectrum in between
    (+-0.7 dB for beta 0.8..1.5); the RMS of the sum is analytic. Generated as the needle advances.
    """

    CHUNK = 2048

    def __init__(self, rng: np.random.Generator, beta: float):
        fc = 2.0 ** (-1.0 - np.arange(12))
        self.p = np.exp(-2 * np.pi * fc)
        w = fc ** (-beta / 2.0)
        c = w * (1.0 - self.p)
        gain = math.sqrt(float((np.outer(c, c) / (1.0 - np.outer(self.p, self.p))).sum()))
        self.w = w / gain
        self.rng = rng
        self.zi = np.zeros(len(self.p))
        self.base, self.values = 0, np.zeros(0)

    def at(self, u: np.ndarray) -> np.ndarray:
        """Linear interpolation of the profile at positions ``u`` (in samples, nondecreasing, >= base)."""
        i = np.floor(u).astype(np.int64)
        while self.base + len(self.values) < i[-1] + 2:
            x = self.rng.standard_normal(self.CHUNK)
            y = np.zeros(self.CHUNK)
            for k, (p, w) in enumerate(zip(self.p, self.w)):
                yk, zk = signal.lfilter([1.0 - p], [1.0, -p], x, zi=self.zi[k:k + 1])
                self.zi[k] = zk[0]
                y += w * yk
            self.values = np.concatenate([self.values, y])
        j = i - self.base
        frac = u - i
        out = self.values[j] * (1.0 - frac) + self.values[j + 1] * frac
        drop = int(j[0])
        if drop > self.CHUNK:
            self.values, self.base = self.values[drop:], self.base + drop
        return out


def _hertz_tau(log, mats, i: np.ndarray) -> np.ndarray:
    body_comp = np.array([mats[m].hertz_compliance if m else np.nan for m in log.body_materials])
    estar = 1.0 / (body_comp[log.impact_body1[i]] + body_comp[log.impact_body2[i]])
    v = np.maximum(log.impact_speed[i], 1e-3)
    tau = 2.87 * (log.impact_mass[i] ** 2 / (log.impact_radius[i] * estar ** 2 * v)) ** 0.2
    return np.clip(tau, 2e-5, 5e-3)


def _half_sine_areas(t0: np.ndarray, tau: np.ndarray, fs: int, p: int) -> tuple[np.ndarray, np.ndarray]:
    """Per impact: first sample index and the pulse area falling in each of ``p`` samples (rows sum to 1)."""
    start = np.floor(t0 * fs).astype(np.int64)
    edges = (start[:, None] + np.arange(p + 1)[None, :]) / fs
    u = np.clip((edges - t0[:, None]) / tau[:, None], 0.0, 1.0)
    cum = 0.5 * (1.0 - np.cos(np.pi * u))
    return start, np.diff(cum, axis=1)


def _segments(t: np.ndarray, active: np.ndarray, dt: float) -> list[tuple[float, float, np.ndarray]]:
    idx = np.flatnonzero(active)
    if len(idx) == 0:
        return []
    brk = np.flatnonzero(np.diff(idx) > 1)
    starts, ends = np.r_[idx[0], idx[brk + 1]], np.r_[idx[brk], idx[-1]]
    return [(float(t[s]), float(t[e] + dt), np.arange(s, e + 1)) for s, e in zip(starts, ends)]


def _room_ir(rng, fs: int, rt60: float, drr_db: float, dist: float) -> np.ndarray:
    delay = int(round(dist / SPEED_OF_SOUND * fs))
    length = int(rt60 * 1.2 * fs)
    h = np.zeros(delay + length)
    h[delay] = 1.0
    taps = delay + (rng.uniform(0.0015, 0.015, 6) * fs).astype(int)
    h[taps] += rng.uniform(0.15, 0.45, 6) * rng.choice([-1.0, 1.0], 6)
    direct = float((h ** 2).sum())
    t = np.arange(length) / fs
    tail = rng.standard_normal(length) * np.exp(-math.log(1000.0) * t / rt60) * (1 - np.exp(-t / 0.005))
    a = rng.uniform(0.3, 0.7)  # air/wall absorption: one-pole low-pass of the tail
    tail = signal.lfilter([1 - a], [1, -a], tail)
    tail *= math.sqrt(direct / 10 ** (drr_db / 10) / max(float((tail ** 2).sum()), 1e-12))
    h[delay:] += tail
    return h


class _Convolver:
    """Uniformly partitioned overlap-save convolution (partition = frame): zero latency, tail carried."""

    def __init__(self, h: np.ndarray, frame: int):
        k = -(-len(h) // frame)
        parts = np.zeros((k, frame))
        parts.flat[:len(h)] = h
        self.F, self.K = frame, k
        self.Hrev = np.fft.rfft(parts, 2 * frame, axis=1)[::-1].copy()
        self.fdl = np.zeros((2 * k, frame + 1), complex)
        self.prev = np.zeros(frame)
        self.pos = 0

    def __call__(self, x: np.ndarray) -> np.ndarray:
        X = np.fft.rfft(np.concatenate([self.prev, x]))
        self.prev = x
        p = self.pos
        self.fdl[p] = self.fdl[p + self.K] = X
        self.pos = (p + 1) % self.K
        Y = np.einsum("kb,kb->b", self.fdl[p + 1:p + self.K + 1], self.Hrev)
        return np.fft.irfft(Y, 2 * self.F)[self.F:]


# ---------------------------------------------------------------------------------------------
# Modal voices
# ---------------------------------------------------------------------------------------------
class _Voice:
    """A jittered mode bank as complex one-pole resonators: h[n] = Im(sum_i c_i p_i^n) + click*delta[n].

    Per frame the response inside the frame is the frame's excitation convolved with h[:F]; what
    rings on past the frame is carried as the resonators' complex state ``z``.
    """

    def __init__(self, mat: Material, scale: float, cfg: AudioConfig, rng: np.random.Generator, frame: int):
        fs = cfg.sample_rate
        modes = np.asarray(mat.modes)
        k = len(modes)
        f = modes[:, 0] * scale * rng.uniform(1 - cfg.freq_jitter, 1 + cfg.freq_jitter, k)
        g = _db(modes[:, 1] + rng.normal(0.0, cfg.gain_jitter_db, k))
        rt = modes[:, 2] * np.exp(rng.normal(0.0, 0.15, k))
        keep = f < 0.45 * fs
        f, g, rt = f[keep], g[keep], np.minimum(rt[keep], cfg.max_ring_s)
        d = math.log(1000.0) / rt
        if len(f):  # normalized to a unit peak, as the sum rings over its longest mode
            t = np.arange(int(math.ceil(rt.max() * fs)) + 1) / fs
            h = (g[:, None] * np.exp(-d[:, None] * t) * np.sin(2 * np.pi * f[:, None] * t)).sum(0)
            g = g / np.abs(h).max()
        self.c = g.astype(complex)
        self.p = np.exp(-d / fs + 2j * np.pi * f / fs)
        n = np.arange(frame)
        pn = self.p[:, None] ** n[None, :]
        h = (self.c[:, None] * pn).imag.sum(0)
        h[0] += _db(mat.click_db)  # the pulse itself: rigid-body acceleration noise
        self.h = h
        self.G = self.c[:, None] * pn * self.p[:, None]
        self.Q = np.ascontiguousarray(pn[:, ::-1].T)
        self.pF = self.p ** frame
        self.z = np.zeros(len(self.p), complex)
        self.live = False

    def frame(self, x: Optional[np.ndarray]) -> Optional[np.ndarray]:
        if x is None:
            if not self.live:
                return None
            y = (self.z @ self.G).imag
            self.z = self.z * self.pF
        else:
            y = np.convolve(x, self.h)[:len(x)] + (self.z @ self.G).imag
            self.z = self.z * self.pF + x @ self.Q
        # below -180 dBFS: stop (the decision is taken on the frame grid, like everything else)
        self.live = bool(np.abs(self.c * self.z).max(initial=0.0) > 1e-9)
        if not self.live:
            self.z[:] = 0.0
        return y


class _Pair:
    """A sliding body pair: its runs (for the event log), smoothed speed/force and its surface profile."""

    def __init__(self, b1: int, b2: int, ma: Material, mb: Material, cfg: AudioConfig, rng: np.random.Generator):
        self.b1, self.b2, self.ma, self.mb = b1, b2, ma, mb
        self.rough = _db(cfg.scrape_db + 0.5 * (ma.roughness_db + mb.roughness_db))
        self.profile = _Profile(rng, 0.5 * (ma.roughness_beta + mb.roughness_beta))
        self.sched: list[tuple[int, float, float]] = []   # (sample, speed, force) targets
        self.held = (-(1 << 62), 0.0, 0.0)
        self.zi = np.zeros((2, 1, 2))
        self.xsum = 0.0
        self.live = False
        self.run: Optional[dict] = None


# ---------------------------------------------------------------------------------------------
# The stream
# ---------------------------------------------------------------------------------------------
class AudioStream:
    """Causal, block-wise synthesis: ``advance`` returns the samples of each control step as it goes.

    ``AudioStream(rng, config)`` draws every per-episode quantity from ``rng`` up front.
    ``advance(contact_log, robot_log, t_end)`` returns the float32 samples the microphone has
    delivered since the previous call, covering [previous end, t_end - latency) (sample index =
    round(t * fs)), from the logs as they stand at ``t_end`` (a live
    :class:`~fino_sim.sensors.contacts.ContactLogger` or its arrays; a :class:`RobotSoundLog` or
    None); it reads only entries with time < t_end. ``finish(t_end)`` returns ``(audio, events,
    info)`` for the whole episode up to t_end; ``audio`` is the concatenation of every block
    returned and the last ``latency`` samples.

    Causality. The signal is computed in frames of :data:`FRAME` samples on a fixed grid; a frame is
    computed entirely when the first of its samples is asked for. The contact logger reports a
    contact one physics step late (it reads the state before ``mj_step``, and an impact found at
    the first substep of a control step is dated up to one substep earlier), so the stream
    delivers samples ``latency`` = ``FRAME + ceil(timestep*fs) + 1`` samples (7 ms at 2 ms
    substeps) behind the simulation clock, like a real audio interface: every entry a frame needs
    is then in the log when the frame is computed, whatever the block lengths, and every sound
    sits at its physical time in the signal. The robot's sound is computed :data:`ROBOT_BLOCK` frames (50 ms) at a time: a
    logged joint or finger speed applies from the first such block start at or after its time
    and is reached ``robot_ramp_s`` later, linearly from the current value (with a 20 Hz log: the
    interpolation of the logged speeds, one control step late).
    """

    def __init__(self, rng: np.random.Generator, config: Optional[AudioConfig] = None):
        cfg = config or AudioConfig()
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"AudioStream: rng must be a numpy.random.Generator, got {type(rng).__name__}")
        self.cfg, self.fs, self.F = cfg, cfg.sample_rate, FRAME
        fs = self.fs
        self.mats = load_materials()
        # One child stream per component: a change in one source (e.g. more slides) leaves the others as they were.
        r_ep, r_voice, r_imp, r_scrape, r_robot, r_room, r_bg = (
            np.random.default_rng(s) for s in rng.integers(0, 2 ** 63 - 1, size=7))
        self.ep = ep = {
            "gain_db": _draw(r_ep, cfg.gain_db_range), "rt60_s": _draw(r_ep, cfg.rt60_range_s),
            "drr_db": _draw(r_ep, cfg.drr_db_range), "mic_distance_m": _draw(r_ep, cfg.mic_distance_range_m),
            "self_noise_dbfs": _draw(r_ep, cfg.self_noise_dbfs_range),
            "highpass_hz": _draw(r_ep, cfg.highpass_hz_range), "lowpass_hz": _draw(r_ep, cfg.lowpass_hz_range)}
        self.voice_seed = int(r_voice.integers(2 ** 63 - 1))
        self.scrape_seed = int(r_scrape.integers(2 ** 63 - 1))
        self.r_imp = r_imp
        # robot
        self.whine_db, self.grip_db = _draw(r_robot, cfg.whine_dbfs_range), _draw(r_robot, cfg.gripper_dbfs_range)
        self.c_grip = _draw(r_robot, cfg.gripper_hz_per_speed)
        self.harm = np.array([1.0, 0.5, 0.3]) * r_robot.uniform(0.7, 1.3, 3)
        self.motor = _band(_draw(r_robot, (300.0, 800.0)), _draw(r_robot, (2500.0, 5000.0)), fs)
        self.grip_noise = _band(800.0, 4000.0, fs)
        nc = int(0.006 * fs)
        click = _band(1500.0, 6000.0, fs)(r_robot.standard_normal(nc))
        self.click = click / max(float(np.sqrt(np.mean(click ** 2))), 1e-12) * np.exp(-np.arange(nc) / (0.0015 * fs))
        self.r_joint, self.r_motor, self.r_grip = (np.random.default_rng(s) for s in r_robot.integers(0, 2 ** 63 - 1, 3))
        self.nj: Optional[int] = None
        # room and background
        self.room = _Convolver(_room_ir(r_room, fs, ep["rt60_s"], ep["drr_db"], ep["mic_distance_m"]), self.F)
        self.r_room_noise, self.r_fan, self.r_self = (np.random.default_rng(s) for s in r_bg.integers(0, 2 ** 63 - 1, 3))
        self.pink = _Filter(_PINK_SOS, _db(_draw(r_bg, cfg.room_noise_dbfs_range)) / _PINK_GAIN)
        self.fan = _band(80.0, _draw(r_bg, (1500.0, 3000.0)), fs)
        self.blade, self.blade_phase = _draw(r_bg, (80.0, 250.0)), r_bg.uniform(0, 6.3)
        # the fan's band noise (unit RMS) plus its blade tones: RMS^2 = 1 + 0.3^2/2 + 0.15^2/2
        self.fan_scale = _db(_draw(r_bg, cfg.fan_noise_dbfs_range)) / math.sqrt(1.0 + 0.045 + 0.01125)
        mains = float(r_bg.choice(np.asarray(cfg.mains_hz, np.float64)))
        self.hum_f = mains * np.arange(1, 6)
        self.hum_a = r_bg.uniform(0.2, 1.0, 5) / np.arange(1, 6)
        self.hum_phase = r_bg.uniform(0, 6.3, 5)
        self.hum_a *= _db(_draw(r_bg, cfg.hum_dbfs_range)) / math.sqrt(float((self.hum_a ** 2).sum()) / 2.0)
        self.self_noise = _db(ep["self_noise_dbfs"])
        self.gain = _db(ep["gain_db"])
        self.floor = _Chunked(self._floor)
        self.robot_noise = _Chunked(lambda a, n: np.stack([self.motor(self.r_motor.standard_normal(n)),
                                                           self.grip_noise(self.r_grip.standard_normal(n))]))
        self.mic = _Filter(np.vstack([signal.butter(2, ep["highpass_hz"], btype="highpass", fs=fs, output="sos"),
                                      signal.butter(4, ep["lowpass_hz"], btype="lowpass", fs=fs, output="sos")]))
        # state
        self.latency: Optional[int] = None
        self.voices: list[_Voice] = []
        self.body_voice: dict[int, int] = {}
        self.excited: list[bool] = []
        self.body_amp: dict[int, float] = {}
        self._shared: dict[tuple[str, int], int] = {}
        self.exc = np.zeros((0, 2 * self.F + int(math.ceil(5e-3 * fs)) + 4))
        self.pairs: dict[tuple[int, int], _Pair] = {}
        self._slide_scan: tuple = (None, 0)
        self.pair_gain: dict[tuple, float] = {}
        # the robot's sound is computed a control step (ROBOT_BLOCK frames) at a time; a logged speed
        # applies from the first such block start at or after its time
        self.RB = ROBOT_BLOCK * self.F
        self.robot_pending = np.zeros(self.RB + nc)
        self.robot_buf = np.zeros(self.RB)
        self.frames: list[np.ndarray] = []
        self.n_emitted = 0
        self.n_clock = 0
        self.events: list[dict[str, Any]] = []
        self.logs = (None, None)
        self.finished = False

    # ---- public API ------------------------------------------------------------------------------
    def advance(self, contact_log, robot_log: Optional[RobotSoundLog], t_end: float) -> np.ndarray:
        if self.finished:
            raise RuntimeError("AudioStream.advance: the stream is finished")
        if not np.isfinite(t_end):
            raise ValueError(f"AudioStream.advance: t_end must be finite, got {t_end!r}")
        if self.latency is None:
            log = contact_log.to_arrays() if hasattr(contact_log, "to_arrays") else contact_log
            self.latency = self.F + int(math.ceil(log.timestep * self.fs - 1e-6)) + 1
        k_end = int(round(t_end * self.fs))
        if k_end < self.n_clock:
            raise ValueError(f"AudioStream.advance: t_end={t_end} is before the previous t_end "
                             f"({self.n_clock / self.fs} s)")
        self.n_clock = k_end
        self.logs = (contact_log, robot_log)
        return self._deliver(max(self.n_emitted, k_end - self.latency))

    def _deliver(self, k: int) -> np.ndarray:
        n_frames = -(-k // self.F)
        if n_frames > len(self.frames):
            self._render(*self.logs, len(self.frames), n_frames)
        return self._emit(k)

    def finish(self, t_end: float):
        if not (np.isfinite(t_end) and t_end > 0):
            raise ValueError(f"AudioStream.finish: t_end must be > 0, got {t_end!r}")
        n = int(round(t_end * self.fs))
        if n > self.n_emitted:
            if self.logs[0] is None:
                raise ValueError("AudioStream.finish: no contact log was ever given (call advance first)")
            self.advance(*self.logs, t_end)
            self._deliver(n)  # the episode is over: every entry is in the log
        elif n < self.n_emitted:
            raise ValueError(f"AudioStream.finish: t_end={t_end} is before the samples already returned")
        self.finished = True
        mix = np.concatenate(self.frames)[:n] if self.frames else np.zeros(0)
        audio = np.clip(mix, -1.0, 1.0).astype(np.float32)
        events = [{k: v for k, v in e.items() if k != "_at"} for e in self.events if e.get("_at", -1) < n]
        for pair in self.pairs.values():
            self._close_run(pair, events)
        events += self._robot_events(self.logs[1], n)
        events.sort(key=lambda e: (e["time"], e["kind"]))
        clipped = int(np.count_nonzero(np.abs(mix) > 1.0))
        rms = float(np.sqrt(np.mean(mix ** 2)))
        log = self.logs[0]
        log = log.to_arrays() if hasattr(log, "to_arrays") else log
        info = dict(self.ep, clipped_samples=clipped, clip_fraction=clipped / max(n, 1),
                    peak_dbfs=float(20 * np.log10(max(float(np.abs(mix).max()), 1e-12))),
                    rms_dbfs=float(20 * np.log10(max(rms, 1e-12))),
                    n_impacts=int(np.count_nonzero(log.impact_time < t_end)),
                    n_slides=int(np.count_nonzero(log.slide_time < t_end)), sample_rate=self.fs,
                    stream_latency_s=(self.latency or 0) / self.fs)
        return audio, events, info

    # ---- frames ----------------------------------------------------------------------------------
    def _emit(self, k_end: int) -> np.ndarray:
        F, k0 = self.F, self.n_emitted
        self.n_emitted = k_end
        if k_end == k0:
            return np.zeros(0, np.float32)
        j0, j1 = k0 // F, -(-k_end // F)
        x = np.concatenate(self.frames[j0:j1])[k0 - j0 * F:k_end - j0 * F]
        return np.clip(x, -1.0, 1.0).astype(np.float32)

    def _render(self, contact_log, robot_log, j0: int, j1: int) -> None:
        """Compute frames j0..j1-1 from the entries each of them is owed (and nothing later)."""
        F, fs = self.F, self.fs
        log = contact_log.to_arrays() if hasattr(contact_log, "to_arrays") else contact_log
        if not hasattr(self, "hold"):
            self.hold = int(round(2.5 * log.timestep * fs))
            a = math.exp(-1.0 / (self.cfg.scrape_smooth_s * fs))  # one-pole smoothing
            self.smooth = _Filter(np.array([[1.0 - a, 0.0, 0.0, 1.0, -a, 0.0]]))
            self.names = list(log.body_names)
        k0, k1 = j0 * F, j1 * F
        # impacts: rendered from sample floor(t*fs)
        t_imp = log.impact_time
        at = np.floor(t_imp * fs).astype(np.int64)
        sel = np.flatnonzero((t_imp >= 0) & (at >= k0) & (at < k1))
        sel = sel[np.lexsort((log.impact_impulse[sel], log.impact_body2[sel], log.impact_body1[sel], t_imp[sel]))]
        imp_at = at[sel]
        # slides: entries above the audible power, sample round(t*fs), in (time, pair) order
        # the slide arrays only grow at the end (ContactLogger appends each flush): scan from the first
        # entry not yet consumed when the same logger (or ContactLog) comes back
        same = self._slide_scan[0] is contact_log and len(log.slide_time) >= self._slide_scan[1]
        s0 = self._slide_scan[1] if same else 0
        ts = log.slide_time[s0:]
        s_at = np.round(ts * fs).astype(np.int64)
        ssel = s0 + np.flatnonzero((s_at >= k0) & (s_at < k1) & (log.slide_force[s0:] * log.slide_speed[s0:]
                                                                 >= self.cfg.min_slide_power_w))
        later = np.flatnonzero(s_at >= k1)
        self._slide_scan = (contact_log, s0 + (int(later[0]) if len(later) else len(ts)))
        ts, s_at = log.slide_time, np.zeros(len(log.slide_time), np.int64)
        s_at[ssel] = np.round(ts[ssel] * fs).astype(np.int64)
        ssel = ssel[np.lexsort((log.slide_body2[ssel], log.slide_body1[ssel], ts[ssel]))]
        sl_at = s_at[ssel]
        # robot: each entry applies from the first frame start at or after round(t*fs)
        if robot_log is not None and len(robot_log):
            rt, rq, rg = robot_log.to_arrays()
            r_at = -(-np.round(rt * fs).astype(np.int64) // self.RB) * self.RB
            rsel = np.flatnonzero((r_at >= k0) & (r_at < k1))
            rob = (r_at[rsel], rq[rsel], rg[rsel])
            if self.nj is None:
                self._robot_setup(rq.shape[1])
        else:
            rob = (np.zeros(0, np.int64), None, None)
        for j in range(j0, j1):
            a, b = j * F, (j + 1) * F
            i0, i1 = np.searchsorted(imp_at, [a, b])
            if i1 > i0:
                self._impacts(log, sel[i0:i1], imp_at[i0:i1])
            s0, s1 = np.searchsorted(sl_at, [a, b])
            if s1 > s0:
                self._slides(log, ssel[s0:s1], sl_at[s0:s1])
            if a % self.RB == 0:
                r0, r1 = np.searchsorted(rob[0], [a, b])
                self.robot_buf = self._robot_block(a, rob[1][r0:r1] if r1 > r0 else None,
                                                   rob[2][r0:r1] if r1 > r0 else None)
            dry = self._voices_frame(a) + self.robot_buf[a % self.RB:a % self.RB + F]
            self.frames.append(self._mix(a, dry))

    def _mix(self, a: int, dry: np.ndarray) -> np.ndarray:
        return self.mic(self.gain * self.room(dry) + self.floor(a, self.F))

    def _floor(self, a: int, n: int) -> np.ndarray:
        """Room noise, fans, hum (through the microphone gain) and the microphone's self-noise."""
        t = np.arange(a, a + n) / self.fs
        bg = self.pink(self.r_room_noise.standard_normal(n))
        bg += self.fan_scale * (self.fan(self.r_fan.standard_normal(n)) + 0.3 * np.sin(2 * np.pi * self.blade * t + self.blade_phase)
                                + 0.15 * np.sin(4 * np.pi * self.blade * t))
        bg += self.hum_a @ np.sin(2 * np.pi * self.hum_f[:, None] * t[None, :] + self.hum_phase[:, None])
        return self.gain * bg + self.self_noise * self.r_self.standard_normal(n)

    # ---- contacts --------------------------------------------------------------------------------
    def _voice_of(self, log, b: int) -> int:
        if b in self.body_voice:
            return self.body_voice[b]
        name = log.body_materials[b]
        if name is None:
            raise ValueError(f"contact log: body {b} ({log.body_names[b]}) has an event but no material")
        mat, cfg = self.mats[name], self.cfg
        mass = float(log.body_mass[b])
        static = not np.isfinite(mass)
        m = mat.static_modal_mass_kg if static else max(mass, 1e-4)
        size = float(log.body_size[b])
        rad = 1.0 if static else float(np.clip(math.sqrt(max(size, 1e-4) / RADIATION_REF_M), 0.3, 1.5))
        self.body_amp[b] = _db(cfg.level_dbfs + mat.loudness_db) * rad / m
        # seeded by body (and shared variant): a body sounds the same whatever else happens first
        rng = np.random.default_rng([self.voice_seed, b])
        if mat.voices > 0:
            key = (name, int(rng.integers(mat.voices)))
            if key not in self._shared:
                vr = np.random.default_rng([self.voice_seed, 1 << 30, sorted(self.mats).index(name), key[1]])
                self._shared[key] = self._new_voice(_Voice(mat, 1.0, cfg, vr, self.F))
            self.body_voice[b] = self._shared[key]
        else:
            scale = float(np.clip((mat.ref_size_m / max(size, 1e-4)) ** mat.size_exponent, 0.5, 2.0))
            self.body_voice[b] = self._new_voice(_Voice(mat, scale, cfg, rng, self.F))
        return self.body_voice[b]

    def _new_voice(self, v: _Voice) -> int:
        self.voices.append(v)
        self.exc = np.vstack([self.exc, np.zeros((1, self.exc.shape[1]))])
        self.excited.append(False)
        return len(self.voices) - 1

    def _impacts(self, log, idx: np.ndarray, at: np.ndarray) -> None:
        fs, F = self.fs, self.F
        base = len(self.frames) * F
        tau = _hertz_tau(log, self.mats, idx)
        start, areas = _half_sine_areas(log.impact_time[idx], tau, fs, self.exc.shape[1] - 2 * F)
        jit = _db(self.r_imp.normal(0.0, self.cfg.impact_jitter_db, (len(idx), 2)))
        for j, i in enumerate(idx):
            b1, b2 = int(log.impact_body1[i]), int(log.impact_body2[i])
            m1, m2 = log.body_materials[b1], log.body_materials[b2]
            if (m1, m2) not in self.pair_gain:
                self.pair_gain[m1, m2] = _db(pair_gain_db(m1, m2))
            pulse = areas[j] * (log.impact_impulse[i] * self.pair_gain[m1, m2])
            off = int(at[j]) - base
            for side, b in enumerate((b1, b2)):
                v = self._voice_of(log, b)
                self.exc[v, off:off + len(pulse)] += pulse * (jit[j, side] * self.body_amp[b])
                self.excited[v] = True
            self.events.append({
                "time": float(log.impact_time[i]), "kind": "bead" if "bead" in (m1, m2) else "impact",
                "body1": log.body_names[b1], "body2": log.body_names[b2],
                "material1": m1, "material2": m2, "impulse": float(log.impact_impulse[i]),
                "speed": float(log.impact_speed[i]), "pulse_ms": float(tau[j] * 1e3), "_at": int(at[j])})

    def _slides(self, log, idx: np.ndarray, at: np.ndarray) -> None:
        """Runs of audible slide entries per pair (a gap over 2.5 substeps ends a run); a run sounds
        once it has travelled ``min_slide_distance_m``."""
        dt, cfg = float(log.timestep), self.cfg
        for i, k in zip(idx, at):
            b1, b2 = int(log.slide_body1[i]), int(log.slide_body2[i])
            pair = self.pairs.get((b1, b2))
            if pair is None:
                ma, mb = self.mats[log.body_materials[b1]], self.mats[log.body_materials[b2]]
                self._voice_of(log, b1), self._voice_of(log, b2)
                pair = self.pairs[b1, b2] = _Pair(b1, b2, ma, mb, cfg,
                                                  np.random.default_rng([self.scrape_seed, b1, b2]))
            t, f, v = float(log.slide_time[i]), float(log.slide_force[i]), float(log.slide_speed[i])
            run = pair.run
            if run is not None and t - run["last"] > 2.5 * dt:
                self._close_run(pair, self.events)
                run = None
            if run is None:
                run = pair.run = {"time": t, "last": t, "dt": dt, "n": 0, "dist": 0.0, "imp": 0.0,
                                  "sum_f": 0.0, "sum_v": 0.0, "heard": False}
            run["last"] = t
            run["n"] += 1
            run["dist"] += v * dt
            run["imp"] += f * dt
            run["sum_f"] += f
            run["sum_v"] += v
            run["heard"] = run["heard"] or run["dist"] >= cfg.min_slide_distance_m
            pair.sched.append((int(k), v, f) if run["heard"] else (int(k), 0.0, 0.0))
            pair.live = True

    def _close_run(self, pair: _Pair, events: list) -> None:
        run, pair.run = pair.run, None
        if run is None or not run["heard"]:
            return
        events.append({
            "time": run["time"], "end": run["last"] + run["dt"], "kind": "slide",
            "body1": self.names[pair.b1], "body2": self.names[pair.b2],
            "material1": pair.ma.name, "material2": pair.mb.name, "impulse": run["imp"],
            "distance_m": run["dist"], "mean_force_n": run["sum_f"] / run["n"], "mean_speed": run["sum_v"] / run["n"]})

    def _scrape_frame(self, pair: _Pair, a: int) -> Optional[np.ndarray]:
        """Excitation of one pair over the frame at ``a``: smoothed (speed, force) targets held
        2.5 substeps after each entry, the profile read along the travelled distance."""
        F, fs, cfg = self.F, self.fs, self.cfg
        n = np.arange(a, a + F)
        m = 0
        while m < len(pair.sched) and pair.sched[m][0] < a + F:
            m += 1
        pts, pair.sched = [pair.held] + pair.sched[:m], pair.sched[m:]
        pair.held = pts[-1]
        if len(pts) == 1:
            k0, v0, f0 = pts[0]
            if a - k0 >= self.hold:  # nothing to hold: only the smoothing's tail
                if not pair.zi.any():
                    pair.live = bool(pair.sched)
                    return None
                target = np.zeros((2, F))
            elif a + F - k0 <= self.hold:
                target = np.repeat(np.array([[v0], [f0]]), F, axis=1)
            else:
                target = np.array([[v0], [f0]]) * (n - k0 < self.hold)
        else:
            at = np.array([p[0] for p in pts])
            vf = np.array([[p[1] for p in pts], [p[2] for p in pts]])
            k = np.searchsorted(at, n, side="right") - 1
            target = vf[:, k] * (n - at[k] < self.hold)
        if not pair.zi.any() and not target.any():  # a run not heard (yet)
            pair.live = bool(pair.sched)
            return None
        sm = self.smooth(target, pair.zi)
        if not target[:, -1].any() and np.abs(pair.zi).max() < 1e-12:
            pair.zi[:] = 0.0
        v, f = np.maximum(sm[0], 0.0), np.maximum(sm[1], 0.0)
        xs = np.cumsum(np.concatenate([[pair.xsum], v]))[1:]
        pair.xsum = float(xs[-1])
        prof = pair.profile.at(xs / (fs * cfg.scrape_dx_m))
        return pair.rough * f * (v / cfg.scrape_ref_speed) ** cfg.scrape_speed_exponent * prof / fs

    def _voices_frame(self, a: int) -> np.ndarray:
        F = self.F
        for pair in self.pairs.values():
            if pair.live:
                e = self._scrape_frame(pair, a)
                if e is not None:
                    for b in (pair.b1, pair.b2):
                        v = self.body_voice[b]
                        self.exc[v, :F] += e * self.body_amp[b]
                        self.excited[v] = True
        out = np.zeros(F)
        for v, voice in enumerate(self.voices):
            if self.excited[v]:
                out += voice.frame(self.exc[v, :F])
                self.excited[v] = self.exc[v, F:].any()
            elif voice.live:
                out += voice.frame(None)
        if len(self.voices):
            self.exc[:, :-F] = self.exc[:, F:]
            self.exc[:, -F:] = 0.0
        return out

    # ---- robot -----------------------------------------------------------------------------------
    def _robot_setup(self, nj: int) -> None:
        cfg = self.cfg
        self.nj = nj
        self.c_joint = self.r_joint.uniform(*cfg.whine_hz_per_rad_s, nj)
        w = self.r_joint.uniform(0.3, 1.0, nj)
        self.phase0 = self.r_joint.uniform(0, 2 * np.pi, nj)
        amp = _db(self.whine_db) * math.sqrt(2.0) / math.sqrt(float((w ** 2).sum() * (self.harm ** 2).sum()))
        self.whine_amp = amp * w
        self.whine_k = (2 * np.pi / self.fs) * self.c_joint[:, None]
        self.harm_n = np.arange(1.0, len(self.harm) + 1)[:, None, None]
        self.harm_c = self.harm_n * self.c_joint[None, :, None]
        self.harm_pow = float((self.harm ** 2).sum()) / 2.0
        self.grip_amp = _db(self.grip_db) * math.sqrt(2.0)
        # speeds (joints, then fingers) ramp linearly from s0 at sample n0 to target over robot_ramp_s
        self.s0, self.target, self.n0 = np.zeros(nj + 1), np.zeros(nj + 1), 0
        self.ramp = max(int(round(cfg.robot_ramp_s * self.fs)), 1)
        self.phase_sum = np.zeros(nj + 1)
        self.grip_on = False

    def _speeds(self, n: np.ndarray) -> np.ndarray:
        r = np.minimum((n - self.n0) / self.ramp, 1.0)
        return self.s0[:, None] + (self.target - self.s0)[:, None] * r[None, :]

    def _robot_block(self, a: int, q: Optional[np.ndarray], g: Optional[np.ndarray]) -> np.ndarray:
        F, fs, cfg = self.RB, self.fs, self.cfg
        pending = self.robot_pending
        if self.nj is not None and q is not None:
            self.s0 = self._speeds(np.array([a]))[:, 0]
            grip = g[-1] if g[-1] > 0.1 * cfg.gripper_ref_speed else 0.0
            self.target, self.n0 = np.append(q[-1], grip), a
            for gk in g:
                on = bool(gk > 0.1 * cfg.gripper_ref_speed)
                if on != self.grip_on:  # the gripper motor starts or stops: a click
                    pending[:len(self.click)] += self.click * (self.grip_amp * 2.0)
                    self.grip_on = on
        out = pending[:F].copy()
        pending[:-F] = pending[F:]
        pending[-F:] = 0.0
        if self.nj is None:
            return out
        if not (self.s0.any() or self.target.any()):
            return out  # standing still: silent (and the phases stay put)
        s = self._speeds(np.arange(a, a + F))
        cs = np.cumsum(np.concatenate([self.phase_sum[:, None], s], axis=1), axis=1)[:, 1:]
        self.phase_sum = cs[:, -1].copy()
        noise = self.robot_noise(a, F)
        if self.s0[:-1].any() or self.target[:-1].any():
            sj = s[:-1]
            env = self.whine_amp[:, None] * np.minimum(sj / cfg.whine_ref_speed, 3.0) ** 0.8
            phase = self.whine_k * cs[:-1] + self.phase0[:, None]
            # harmonics above the band are dropped where they are
            part = np.sin(self.harm_n * phase[None])
            if self.harm_c.max() * sj.max() >= 0.45 * fs:
                part *= self.harm_c * sj[None] < 0.45 * fs
            out += (env * np.einsum("h,hjf->jf", self.harm, part)).sum(0)
            # broadband motor noise 6 dB under the whine's RMS
            out += 0.5 * np.sqrt((env ** 2).sum(0) * self.harm_pow) * noise[0]
        if self.s0[-1] or self.target[-1]:
            env_g = self.grip_amp * np.minimum(s[-1] / cfg.gripper_ref_speed, 3.0) ** 0.8
            phase_g = (2 * np.pi * self.c_grip / fs) * cs[-1]
            out += env_g * (np.sin(phase_g) + 0.4 * np.sin(2 * phase_g) + 0.3 * noise[1])
        return out

    def _robot_events(self, robot_log: Optional[RobotSoundLog], n: int) -> list:
        if robot_log is None or len(robot_log) == 0:
            return []
        t, q, g = robot_log.to_arrays()
        keep = np.round(t * self.fs) < n
        t, q, g = t[keep], q[keep], g[keep]
        if len(t) == 0:
            return []
        dt_ctrl = float(np.median(np.diff(t))) if len(t) > 1 else 0.05
        speed = np.sqrt((q ** 2).sum(1))
        events = [{"time": t0, "end": t1, "kind": "robot", "peak_speed": float(speed[ix].max())}
                  for t0, t1, ix in _segments(t, speed > 0.05, dt_ctrl)]
        events += [{"time": t0, "end": t1, "kind": "gripper", "peak_speed": float(g[ix].max())}
                   for t0, t1, ix in _segments(t, g > 0.1 * self.cfg.gripper_ref_speed, dt_ctrl)]
        return events


# ---------------------------------------------------------------------------------------------
# Entry point
# ---------------------------------------------------------------------------------------------
def synthesize(contact_log, robot_log: Optional[RobotSoundLog], duration_s: float, rng: np.random.Generator,
               config: Optional[AudioConfig] = None, *, return_info: bool = False):
    """Render an episode's microphone signal: an :class:`AudioStream` advanced once to ``duration_s``.

    ``contact_log``: a :class:`~fino_sim.sensors.contacts.ContactLogger` or its ``to_arrays()``;
    ``robot_log``: a :class:`RobotSoundLog` or None. Returns ``(audio, events)`` — float32 samples
    in [-1, 1] covering [0, duration_s) on the simulation clock, and the time-sorted event dicts —
    plus an info dict (levels drawn, RT60, clipped sample count) with ``return_info=True``.
    The same rng streamed block by block gives the same samples.
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"synthesize: rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if not (np.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"synthesize: duration_s must be > 0, got {duration_s!r}")
    stream = AudioStream(rng, config)
    stream.advance(contact_log, robot_log, duration_s)
    audio, events, info = stream.finish(duration_s)
    return (audio, events, info) if return_info else (audio, events)
