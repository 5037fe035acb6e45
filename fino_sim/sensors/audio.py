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
* robot whine: ``whine_dbfs_range`` -44..-34 dBFS RMS with every joint at 1 rad/s; all 7 joints
  at 0.3 rad/s measured -46..-34 dBFS (median -41): the dominant background while the arm moves.
* impacts: ``level_dbfs`` = -14 dBFS is the peak of a 5 cm, 0-dB-loudness body ringing after a
  1 m/s velocity change. A 0.2 kg wooden box dropped 15 cm on the table peaks at -7 dBFS
  (median; max -3), 30 cm at -3 (max 0, clipping < 0.01 % of a 0.8 s clip); ceramic and metal
  are ~1-3 dB quieter than wood, plastics and cardboard 5-12 dB. The same box placed at 3 cm/s
  is 13-33 dB quieter over the 300 ms after contact (robot moving at 0.1-0.3 rad/s in both).
  Clipped samples are clipped (never wrapped) and counted (``return_info=True``).
* scraping: ``scrape_db`` = +15 makes a 0.3 kg hard-plastic box pushed at 0.12 m/s scrape at
  -45..-36 dBFS RMS (median -40): audible over a slowly moving arm, far below a drop.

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
    whine_dbfs_range: Range = (-44.0, -34.0)  # RMS with every joint at whine_ref_speed
    whine_ref_speed: float = 1.0              # rad/s
    whine_hz_per_rad_s: Range = (250.0, 1200.0)
    gripper_dbfs_range: Range = (-46.0, -36.0)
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
                    "scrape_dx_m", "max_ring_s")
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
# Modal voices
# ---------------------------------------------------------------------------------------------
class _Voices:
    """One jittered mode bank per sounding body (or per shared variant); collects excitation chunks."""

    def __init__(self, log, mats: dict[str, Material], cfg: AudioConfig, rng: np.random.Generator, n: int):
        self.log, self.mats, self.cfg, self.rng, self.n = log, mats, cfg, rng, n
        self.fs = cfg.sample_rate
        self.body_voice: dict[int, int] = {}
        self.body_amp: dict[int, float] = {}
        self.irs: list[np.ndarray] = []
        self.chunks: list[list[tuple[int, np.ndarray]]] = []
        self._shared: dict[tuple[str, int], int] = {}

    def prepare(self, bodies: np.ndarray) -> None:
        for b in np.unique(bodies):
            self._body(int(b))

    def _body(self, b: int) -> None:
        name = self.log.body_materials[b]
        if name is None:
            raise ValueError(f"contact log: body {b} ({self.log.body_names[b]}) has an event but no material")
        mat = self.mats[name]
        mass = float(self.log.body_mass[b])
        static = not np.isfinite(mass)
        m = mat.static_modal_mass_kg if static else max(mass, 1e-4)
        size = float(self.log.body_size[b])
        rad = 1.0 if static else float(np.clip(math.sqrt(max(size, 1e-4) / RADIATION_REF_M), 0.3, 1.5))
        self.body_amp[b] = _db(self.cfg.level_dbfs + mat.loudness_db) * rad / m
        if mat.voices > 0:
            key = (name, int(self.rng.integers(mat.voices)))
            if key not in self._shared:
                self._shared[key] = self._new_voice(mat, 1.0)
            self.body_voice[b] = self._shared[key]
        else:
            scale = float(np.clip((mat.ref_size_m / max(size, 1e-4)) ** mat.size_exponent, 0.5, 2.0))
            self.body_voice[b] = self._new_voice(mat, scale)

    def _new_voice(self, mat: Material, scale: float) -> int:
        cfg, rng, fs = self.cfg, self.rng, self.fs
        modes = np.asarray(mat.modes)
        k = len(modes)
        f = modes[:, 0] * scale * rng.uniform(1 - cfg.freq_jitter, 1 + cfg.freq_jitter, k)
        g = _db(modes[:, 1] + rng.normal(0.0, cfg.gain_jitter_db, k))
        rt = modes[:, 2] * np.exp(rng.normal(0.0, 0.15, k))
        keep = f < 0.45 * fs
        f, g, rt = f[keep], g[keep], np.minimum(rt[keep], cfg.max_ring_s)
        length = int(math.ceil((rt.max() if len(rt) else 0.005) * fs)) + 1
        h = np.zeros(length)
        if len(f):
            t = np.arange(length) / fs
            d = math.log(1000.0) / rt
            h = (g[:, None] * np.exp(-d[:, None] * t) * np.sin(2 * np.pi * f[:, None] * t)).sum(0)
            h /= np.abs(h).max()
        h[0] += _db(mat.click_db)  # the pulse itself: rigid-body acceleration noise
        self.irs.append(h)
        self.chunks.append([])
        return len(self.irs) - 1

    def add(self, b: int, start: int, x: np.ndarray) -> None:
        self.chunks[self.body_voice[b]].append((start, x * self.body_amp[b]))

    def render(self) -> np.ndarray:
        out = np.zeros(self.n)
        for h, chunks in zip(self.irs, self.chunks):
            if not chunks:
                continue
            lo = min(s for s, _ in chunks)
            hi = max(s + len(x) for s, x in chunks)
            x = np.zeros(hi - lo)
            for s, c in chunks:
                x[s - lo:s - lo + len(c)] += c
            y = signal.oaconvolve(x, h) if min(len(x), len(h)) > 64 else np.convolve(x, h)
            end = min(self.n, lo + len(y))
            if end > lo:
                out[lo:end] += y[:end - lo]
        return out


# ---------------------------------------------------------------------------------------------
# Sources
# ---------------------------------------------------------------------------------------------
def _hertz_tau(log, mats, i: np.ndarray) -> np.ndarray:
    body_comp = np.array([mats[m].hertz_compliance if m else np.nan for m in log.body_materials])
    estar = 1.0 / (body_comp[log.impact_body1[i]] + body_comp[log.impact_body2[i]])
    v = np.maximum(log.impact_speed[i], 1e-3)
    tau = 2.87 * (log.impact_mass[i] ** 2 / (log.impact_radius[i] * estar ** 2 * v)) ** 0.2
    return np.clip(tau, 2e-5, 5e-3)


def _half_sine_areas(t0: np.ndarray, tau: np.ndarray, fs: int) -> tuple[np.ndarray, np.ndarray]:
    """Per impact: first sample index and the pulse area falling in each sample (rows sum to 1)."""
    start = np.floor(t0 * fs).astype(np.int64)
    p = int(np.ceil(tau.max() * fs)) + 2
    edges = (start[:, None] + np.arange(p + 1)[None, :]) / fs
    u = np.clip((edges - t0[:, None]) / tau[:, None], 0.0, 1.0)
    cum = 0.5 * (1.0 - np.cos(np.pi * u))
    return start, np.diff(cum, axis=1)


def _impacts(log, mats, cfg, rng, voices: _Voices, n: int, events: list) -> None:
    fs = cfg.sample_rate
    keep = np.flatnonzero((log.impact_time >= 0) & (log.impact_time < n / fs))
    if len(keep) == 0:
        return
    tau = _hertz_tau(log, mats, keep)
    start, areas = _half_sine_areas(log.impact_time[keep], tau, fs)
    jit = _db(rng.normal(0.0, cfg.impact_jitter_db, (len(keep), 2)))
    pair_gain = {}
    for j, i in enumerate(keep):
        m1, m2 = log.body_materials[log.impact_body1[i]], log.body_materials[log.impact_body2[i]]
        if (m1, m2) not in pair_gain:
            pair_gain[m1, m2] = _db(pair_gain_db(m1, m2))
        pulse = areas[j] * (log.impact_impulse[i] * pair_gain[m1, m2])
        for side, b in enumerate((int(log.impact_body1[i]), int(log.impact_body2[i]))):
            voices.add(b, int(start[j]), pulse * jit[j, side])
        events.append({
            "time": float(log.impact_time[i]), "kind": "bead" if "bead" in (m1, m2) else "impact",
            "body1": log.body_names[log.impact_body1[i]], "body2": log.body_names[log.impact_body2[i]],
            "material1": m1, "material2": m2, "impulse": float(log.impact_impulse[i]),
            "speed": float(log.impact_speed[i]), "pulse_ms": float(tau[j] * 1e3)})


def _pink(rng: np.random.Generator, m: int, beta: float) -> np.ndarray:
    """1/f^beta noise of length m, unit RMS."""
    spec = np.fft.rfft(rng.standard_normal(m))
    k = np.arange(len(spec), dtype=np.float64)
    k[0] = 1.0
    spec *= k ** (-beta / 2.0)
    spec[0] = 0.0
    x = np.fft.irfft(spec, m)
    return x / max(float(np.sqrt(np.mean(x ** 2))), 1e-12)


def _slide_segments(log) -> list[tuple[int, int, np.ndarray]]:
    """(body1, body2, sample indices) of each continuous sliding run, in (pair, time) order."""
    if log.n_slides == 0:
        return []
    order = np.lexsort((log.slide_time, log.slide_body2, log.slide_body1))
    b1, b2, t = log.slide_body1[order], log.slide_body2[order], log.slide_time[order]
    brk = np.r_[True, (b1[1:] != b1[:-1]) | (b2[1:] != b2[:-1]) | (np.diff(t) > 2.5 * log.timestep)]
    starts = np.flatnonzero(brk)
    ends = np.r_[starts[1:], len(order)]
    return [(int(b1[s]), int(b2[s]), order[s:e]) for s, e in zip(starts, ends)]


def _scrapes(log, mats, cfg, rng, voices: _Voices, n: int, events: list) -> None:
    fs, dt = cfg.sample_rate, log.timestep
    fade = int(0.005 * fs)
    for b1, b2, rows in _slide_segments(log):
        vs, fs_ = log.slide_speed[rows], log.slide_force[rows]
        if vs.sum() * dt < 1e-3 or float(np.mean(vs * fs_)) < cfg.min_slide_power_w:  # inaudible
            continue
        ts = log.slide_time[rows]
        n0, n1 = int(math.ceil(ts[0] * fs)), min(n, int(math.floor((ts[-1] + dt) * fs)))
        if n1 - n0 < 2:
            continue
        tt = np.arange(n0, n1) / fs
        v = np.interp(tt, ts, vs)
        f = np.interp(tt, ts, fs_)
        x = np.cumsum(v) / fs
        ma, mb = mats[log.body_materials[b1]], mats[log.body_materials[b2]]
        beta = 0.5 * (ma.roughness_beta + mb.roughness_beta)
        m = int(x[-1] / cfg.scrape_dx_m) + 4
        prof = np.interp(x / cfg.scrape_dx_m, np.arange(m), _pink(rng, m, beta))
        rough = _db(cfg.scrape_db + 0.5 * (ma.roughness_db + mb.roughness_db))
        e = rough * f * (v / cfg.scrape_ref_speed) ** cfg.scrape_speed_exponent * prof / fs
        w = min(fade, len(e) // 2)
        if w > 0:
            ramp = 0.5 - 0.5 * np.cos(np.pi * np.arange(w) / w)
            e[:w] *= ramp
            e[-w:] *= ramp[::-1]
        voices.add(b1, n0, e)
        voices.add(b2, n0, e)
        events.append({
            "time": float(ts[0]), "end": float(ts[-1] + dt), "kind": "slide",
            "body1": log.body_names[b1], "body2": log.body_names[b2],
            "material1": ma.name, "material2": mb.name, "impulse": float(np.sum(f) / fs),
            "distance_m": float(x[-1]), "mean_force_n": float(f.mean()), "mean_speed": float(v.mean())})


def _segments(t: np.ndarray, active: np.ndarray, dt: float) -> list[tuple[float, float, np.ndarray]]:
    idx = np.flatnonzero(active)
    if len(idx) == 0:
        return []
    brk = np.flatnonzero(np.diff(idx) > 1)
    starts, ends = np.r_[idx[0], idx[brk + 1]], np.r_[idx[brk], idx[-1]]
    return [(float(t[s]), float(t[e] + dt), np.arange(s, e + 1)) for s, e in zip(starts, ends)]


def _bandnoise(rng, n: int, lo: float, hi: float, fs: int) -> np.ndarray:
    sos = signal.butter(2, [lo, hi], btype="bandpass", fs=fs, output="sos")
    x = signal.sosfilt(sos, rng.standard_normal(n))
    return x / max(float(np.sqrt(np.mean(x ** 2))), 1e-12)


def _robot(robot_log, cfg: AudioConfig, rng, n: int, events: list) -> np.ndarray:
    fs = cfg.sample_rate
    whine_db, grip_db = _draw(rng, cfg.whine_dbfs_range), _draw(rng, cfg.gripper_dbfs_range)
    c_grip = _draw(rng, cfg.gripper_hz_per_speed)
    harm = np.array([1.0, 0.5, 0.3]) * rng.uniform(0.7, 1.3, 3)
    band_lo, band_hi = _draw(rng, (300.0, 800.0)), _draw(rng, (2500.0, 5000.0))
    out = np.zeros(n)
    if robot_log is None or len(robot_log) == 0:
        return out
    t, q, g = robot_log.to_arrays()
    dt_ctrl = float(np.median(np.diff(t))) if len(t) > 1 else 0.05
    tt = np.arange(n) / fs
    nj = q.shape[1]
    c = rng.uniform(*cfg.whine_hz_per_rad_s, nj)
    w = rng.uniform(0.3, 1.0, nj)
    phase0 = rng.uniform(0, 2 * np.pi, nj)
    amp = _db(whine_db) * math.sqrt(2.0) / math.sqrt(float((w ** 2).sum() * (harm ** 2).sum()))
    noise_pow = np.zeros(n)
    for j in range(nj):
        if q[:, j].max() < 1e-3:
            continue
        s = np.interp(tt, t, q[:, j])
        env = amp * w[j] * np.minimum(s / cfg.whine_ref_speed, 3.0) ** 0.8
        phase = (2 * np.pi * c[j] / fs) * np.cumsum(s) + phase0[j]
        tone = np.zeros(n)
        for h, hw in enumerate(harm, start=1):
            part = hw * np.sin(h * phase)
            if h * c[j] * s.max() >= 0.45 * fs:  # drop harmonics above the band only where they are
                part *= h * c[j] * s < 0.45 * fs
            tone += part
        out += env * tone
        noise_pow += env ** 2
    # broadband motor noise 6 dB under the whine's RMS
    whine_rms = np.sqrt(noise_pow * float((harm ** 2).sum()) / 2.0)
    out += 0.5 * whine_rms * _bandnoise(rng, n, band_lo, band_hi, fs)
    speed = np.sqrt((q ** 2).sum(1))
    for t0, t1, ix in _segments(t, speed > 0.05, dt_ctrl):
        events.append({"time": t0, "end": t1, "kind": "robot", "peak_speed": float(speed[ix].max())})
    out += _gripper(t, g, tt, c_grip, _db(grip_db) * math.sqrt(2.0), cfg, rng, dt_ctrl, events)
    return out


def _gripper(t, g, tt, c_grip, amp, cfg, rng, dt_ctrl, events) -> np.ndarray:
    fs, n = cfg.sample_rate, len(tt)
    out = np.zeros(n)
    segs = _segments(t, g > 0.1 * cfg.gripper_ref_speed, dt_ctrl)
    if not segs:
        return out
    s = np.interp(tt, t, g)
    env = amp * np.minimum(s / cfg.gripper_ref_speed, 3.0) ** 0.8
    phase = 2 * np.pi * np.cumsum(c_grip * s) / fs
    out += env * (np.sin(phase) + 0.4 * np.sin(2 * phase) + 0.3 * _bandnoise(rng, n, 800.0, 4000.0, fs))
    click = _bandnoise(rng, int(0.006 * fs), 1500.0, 6000.0, fs) * np.exp(-np.arange(int(0.006 * fs)) / (0.0015 * fs))
    for t0, t1, ix in segs:
        for tc in (t0, t1):
            k = int(tc * fs)
            if 0 <= k < n:
                seg = click[:n - k] * amp * 2.0
                out[k:k + len(seg)] += seg
        events.append({"time": t0, "end": t1, "kind": "gripper", "peak_speed": float(g[ix].max())})
    return out


# ---------------------------------------------------------------------------------------------
# Room, background, microphone
# ---------------------------------------------------------------------------------------------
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


def _level(x: np.ndarray, dbfs: float) -> np.ndarray:
    return x * (_db(dbfs) / max(float(np.sqrt(np.mean(x ** 2))), 1e-12))


def _background(rng, cfg: AudioConfig, n: int) -> np.ndarray:
    fs = cfg.sample_rate
    room = _level(_pink(rng, n, 1.0), _draw(rng, cfg.room_noise_dbfs_range))
    fan = _bandnoise(rng, n, 80.0, _draw(rng, (1500.0, 3000.0)), fs)
    blade = _draw(rng, (80.0, 250.0))
    t = np.arange(n) / fs
    fan += 0.3 * np.sin(2 * np.pi * blade * t + rng.uniform(0, 6.3)) + 0.15 * np.sin(4 * np.pi * blade * t)
    fan = _level(fan, _draw(rng, cfg.fan_noise_dbfs_range))
    mains = float(rng.choice(np.asarray(cfg.mains_hz, np.float64)))
    hum = sum(rng.uniform(0.2, 1.0) / k * np.sin(2 * np.pi * k * mains * t + rng.uniform(0, 6.3)) for k in range(1, 6))
    hum = _level(hum, _draw(rng, cfg.hum_dbfs_range))
    return room + fan + hum


# ---------------------------------------------------------------------------------------------
# Entry point
# ---------------------------------------------------------------------------------------------
def synthesize(contact_log, robot_log: Optional[RobotSoundLog], duration_s: float, rng: np.random.Generator,
               config: Optional[AudioConfig] = None, *, return_info: bool = False):
    """Render an episode's microphone signal.

    ``contact_log``: a :class:`~fino_sim.sensors.contacts.ContactLogger` or its ``to_arrays()``;
    ``robot_log``: a :class:`RobotSoundLog` or None. Returns ``(audio, events)`` — float32 samples
    in [-1, 1] covering [0, duration_s) on the simulation clock, and the time-sorted event dicts —
    plus an info dict (levels drawn, RT60, clipped sample count) with ``return_info=True``.
    """
    cfg = config or AudioConfig()
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"synthesize: rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if not (np.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"synthesize: duration_s must be > 0, got {duration_s!r}")
    log = contact_log.to_arrays() if hasattr(contact_log, "to_arrays") else contact_log
    fs = cfg.sample_rate
    n = int(round(duration_s * fs))
    mats = load_materials()
    # One child stream per component: a change in one source (e.g. more slides) leaves the others as they were.
    r_ep, r_voice, r_imp, r_scrape, r_robot, r_room, r_bg = (
        np.random.default_rng(s) for s in rng.integers(0, 2 ** 63 - 1, size=7))
    ep = {"gain_db": _draw(r_ep, cfg.gain_db_range), "rt60_s": _draw(r_ep, cfg.rt60_range_s),
          "drr_db": _draw(r_ep, cfg.drr_db_range), "mic_distance_m": _draw(r_ep, cfg.mic_distance_range_m),
          "self_noise_dbfs": _draw(r_ep, cfg.self_noise_dbfs_range),
          "highpass_hz": _draw(r_ep, cfg.highpass_hz_range), "lowpass_hz": _draw(r_ep, cfg.lowpass_hz_range)}
    events: list[dict[str, Any]] = []
    voices = _Voices(log, mats, cfg, r_voice, n)
    voices.prepare(np.r_[log.impact_body1, log.impact_body2, log.slide_body1, log.slide_body2].astype(int))
    _impacts(log, mats, cfg, r_imp, voices, n, events)
    _scrapes(log, mats, cfg, r_scrape, voices, n, events)
    dry = voices.render() + _robot(robot_log, cfg, r_robot, n, events)
    room = _room_ir(r_room, fs, ep["rt60_s"], ep["drr_db"], ep["mic_distance_m"])
    wet = signal.oaconvolve(dry, room)[:n]
    mix = _db(ep["gain_db"]) * (wet + _background(r_bg, cfg, n))
    mix += _db(ep["self_noise_dbfs"]) * r_bg.standard_normal(n)
    sos = np.vstack([signal.butter(2, ep["highpass_hz"], btype="highpass", fs=fs, output="sos"),
                     signal.butter(4, ep["lowpass_hz"], btype="lowpass", fs=fs, output="sos")])
    mix = signal.sosfilt(sos, mix)
    clipped = int(np.count_nonzero(np.abs(mix) > 1.0))
    audio = np.clip(mix, -1.0, 1.0).astype(np.float32)
    events.sort(key=lambda e: (e["time"], e["kind"]))
    if not return_info:
        return audio, events
    rms = float(np.sqrt(np.mean(mix ** 2)))
    info = dict(ep, clipped_samples=clipped, clip_fraction=clipped / max(n, 1),
                peak_dbfs=float(20 * np.log10(max(float(np.abs(mix).max()), 1e-12))),
                rms_dbfs=float(20 * np.log10(max(rms, 1e-12))), n_impacts=int(log.n_impacts),
                n_slides=int(log.n_slides), sample_rate=fs)
    return audio, events, info
