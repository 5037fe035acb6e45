"""Contact audio: what a microphone on the robot's lower torso hears, synthesized from physics logs.

The public API of the microphone, gathered from the modules that implement it:

* :mod:`fino_sim.sensors.materials`: the material table (``assets/materials.json``);
* :mod:`fino_sim.sensors.dsp`: causal filters, noise, the room response, ``to_int16``;
* :mod:`fino_sim.sensors.synth`: the sound sources (impacts, sliding, beads, robot, background)
  and :class:`AudioConfig`;
* :mod:`fino_sim.sensors.stream`: :class:`AudioStream` (block by block, 7 ms behind the physics
  clock) and :func:`synthesize` (one stream advanced once).

Levels are dBFS re full scale 1.0 (= int16 32767, as ``to_int16`` writes); what the defaults
produce, and how to reproduce the figures, is in ``docs/audio_calibration.md``. FINO-Net's front
end reads ``to_int16(audio).astype(np.float32)`` without normalization, so these absolute levels
set its first MFCC.
"""
from .dsp import to_int16
from .robot_sound import RobotSoundLog
from .stream import AudioStream, synthesize
from .synth import AudioConfig

__all__ = ["AudioConfig", "AudioStream", "RobotSoundLog", "synthesize", "to_int16"]


# -- the domain's acoustic background ----------------------------------------------------------------
# Added to the stream's own background (room noise, fans, hum, self-noise) before the microphone's band
# limits, so it goes through the same gain and filters; the dry contact signal, and with it the acoustic
# energy budget, does not include it.
import copy
import math as _math
from pathlib import Path as _Path

import numpy as _np

#: Noise seed of the calibration copies (see :func:`_calibrate`).
_CALIBRATION_SEED = 12345


class _Source:
    """A causal sample source on the stream's sample grid: called with consecutive ``(k0, n)``."""

    def __init__(self):
        self.k = 0

    def __call__(self, k0: int, n: int) -> _np.ndarray:
        if k0 != self.k:
            raise ValueError(f"background source: samples must be asked for in order (at {self.k}, asked {k0})")
        self.k = k0 + n
        return self.render(n)


def _sos_filter(sos):
    from scipy import signal

    zi = _np.zeros((sos.shape[0], 2))

    def run(x):
        nonlocal zi
        y, zi = signal.sosfilt(sos, x, zi=zi)
        return y
    return run


def _calibrate(src, fs: int) -> float:
    """1 / RMS of seconds 1-5 of ``src``, a copy of the source with the episode's parameters on fixed noise seeds:
    the level is then set by a constant that does not depend on the episode's own samples or length."""
    x = src(0, 5 * fs)[fs:]
    return 1.0 / max(float(_np.sqrt(_np.mean(x * x))), 1e-12)


class Ventilation(_Source):
    """Air-handling noise: broadband noise low-passed at ``cutoff_hz`` (a duct's rush) plus the fan's blade-pass
    tone ``blade_hz`` and two harmonics, the tone 10 dB under the noise; ``level_dbfs`` RMS."""

    def __init__(self, rng: _np.random.Generator, level_dbfs: float, fs: int, _noise_seed=None):
        from scipy import signal

        super().__init__()
        twin = copy.deepcopy(rng)          # draws the same parameters again for the calibration copy
        seed = int(rng.integers(2 ** 63 - 1))
        self.rng = _np.random.default_rng(seed if _noise_seed is None else _noise_seed)
        self.fs = fs
        self.cutoff_hz = float(rng.uniform(300.0, 900.0))
        self.blade_hz = float(rng.uniform(90.0, 180.0))
        self.phase = rng.uniform(0, 2 * _math.pi, 3)
        self.lp = _sos_filter(signal.butter(2, self.cutoff_hz, btype="lowpass", fs=fs, output="sos"))
        self.scale = 1.0
        if _noise_seed is None:
            self.scale = _calibrate(Ventilation(twin, 0.0, fs, _CALIBRATION_SEED), fs)
        self.scale *= 10 ** (level_dbfs / 20)

    def render(self, n):
        t = (self.k - n + _np.arange(n)) / self.fs
        noise = self.lp(self.rng.standard_normal(n))
        tone = sum(a * _np.sin(2 * _math.pi * h * self.blade_hz * t + p)
                   for h, a, p in zip((1, 2, 3), (0.32, 0.16, 0.08), self.phase, strict=True))
        return self.scale * (noise + 0.1 * tone / 0.37)


class Babble(_Source):
    """Distant talkers: ``n_talkers`` (3-6) streams of speech-shaped noise (band-passed 200-3400 Hz with a
    formant-like peak per talker) under a syllabic envelope (noise low-passed at 4 Hz, rectified), summed;
    ``level_dbfs`` RMS."""

    def __init__(self, rng: _np.random.Generator, level_dbfs: float, fs: int, _noise_seed=None):
        from scipy import signal

        super().__init__()
        twin = copy.deepcopy(rng)          # draws the same parameters again for the calibration copy
        self.fs = fs
        self.n_talkers = int(rng.integers(3, 7))
        self.talkers = []
        for k in range(self.n_talkers):
            seed = int(rng.integers(2 ** 63 - 1))
            r = _np.random.default_rng(seed if _noise_seed is None else [_noise_seed, k])
            f0 = float(rng.uniform(400.0, 1400.0))
            sos = _np.vstack([signal.butter(2, (200.0, 3400.0), btype="bandpass", fs=fs, output="sos"),
                              signal.butter(1, (f0 * 0.7, f0 * 1.4), btype="bandpass", fs=fs, output="sos")])
            env = signal.butter(2, 4.0, btype="lowpass", fs=fs, output="sos")
            self.talkers.append((r, _sos_filter(sos), _sos_filter(env), float(rng.uniform(0.5, 1.0))))
        self.scale = 1.0
        if _noise_seed is None:
            self.scale = _calibrate(Babble(twin, 0.0, fs, _CALIBRATION_SEED), fs)
        self.scale *= 10 ** (level_dbfs / 20)

    def render(self, n):
        out = _np.zeros(n)
        for r, voice, env, amp in self.talkers:
            z = r.standard_normal((n, 2))   # one (envelope, voice) pair per sample: the same whatever n
            e = _np.maximum(env(z[:, 0]), 0.0)
            out += amp * voice(z[:, 1]) * e
        return self.scale * out


def load_wav(path, fs: int) -> _np.ndarray:
    """A WAV file as float64 mono at ``fs`` Hz (channels averaged; integer formats scaled to +-1;
    resampled by a polyphase filter)."""
    from fractions import Fraction

    from scipy import signal
    from scipy.io import wavfile

    try:
        rate, x = wavfile.read(str(path))
    except (ValueError, OSError) as e:
        raise ValueError(f"background_dir (--audio-background): {path} is not a readable WAV file: {e}") from e
    if _np.issubdtype(x.dtype, _np.integer):
        x = x.astype(_np.float64) / float(_np.iinfo(x.dtype).max)
    x = _np.asarray(x, _np.float64)
    if x.ndim == 2:
        x = x.mean(axis=1)
    if rate != fs:
        q = Fraction(fs, int(rate)).limit_denominator(1000)
        x = signal.resample_poly(x, q.numerator, q.denominator)
    return x


class Recording(_Source):
    """One of the WAV files of a folder (picked by ``pick`` in [0, 1) among them, sorted by name), resampled to
    ``fs``, looped from a start offset, at ``level_dbfs`` RMS (of the whole file)."""

    def __init__(self, folder: str, pick: float, offset_u: float, level_dbfs: float, fs: int):
        super().__init__()
        files = sorted(p for p in _Path(folder).iterdir() if p.suffix.lower() == ".wav")
        if not files:
            raise ValueError(f"background_dir (--audio-background) {folder!r} holds no .wav file")
        self.file = files[min(int(pick * len(files)), len(files) - 1)]
        x = load_wav(self.file, fs)
        rms = float(_np.sqrt(_np.mean(x * x))) if len(x) else 0.0
        if len(x) < fs // 10 or rms <= 0:
            raise ValueError(f"background_dir (--audio-background): recording {self.file} is shorter than 0.1 s "
                             f"or silent")
        self.x = x * (10 ** (level_dbfs / 20) / rms)
        self.offset = int(offset_u * len(x))

    def render(self, n):
        idx = (self.offset + self.k - n + _np.arange(n)) % len(self.x)
        return self.x[idx]


class DomainBackground:
    """The stream's own background plus the domain's sources, those times the microphone gain ``gain``."""

    def __init__(self, base, sources: list, gain: float):
        self.base, self.sources, self.gain = base, sources, gain

    def __call__(self, k0: int, n: int):
        out = self.base(k0, n)
        for s in self.sources:
            out = out + self.gain * s(k0, n)
        return out


def add_domain_background(stream, draws: dict, background_dir, rng: _np.random.Generator) -> dict:
    """Mix the domain's acoustic background (``draws`` from :func:`fino_sim.domains.draw_episode`) into an
    :class:`AudioStream` before it renders; returns what was added, for the episode meta."""
    fs, sources, info = stream.fs, [], {}
    r_vent, r_babble = [_np.random.default_rng(int(s)) for s in rng.integers(0, 2 ** 63 - 1, size=2)]
    offset_u = float(rng.random())
    if draws["ventilation_dbfs"] is not None:
        v = Ventilation(r_vent, draws["ventilation_dbfs"], fs)
        sources.append(v)
        info["ventilation"] = {"level_dbfs": draws["ventilation_dbfs"], "cutoff_hz": v.cutoff_hz,
                               "blade_hz": v.blade_hz}
    if draws["babble_dbfs"] is not None:
        b = Babble(r_babble, draws["babble_dbfs"], fs)
        sources.append(b)
        info["babble"] = {"level_dbfs": draws["babble_dbfs"], "talkers": b.n_talkers}
    if background_dir is not None:
        rec = Recording(background_dir, draws["background_pick"], offset_u, draws["background_dbfs"], fs)
        sources.append(rec)
        info["recording"] = {"file": rec.file.name, "level_dbfs": draws["background_dbfs"],
                             "offset_s": rec.offset / fs}
    if sources:
        stream.background = DomainBackground(stream.background, sources, stream.gain)
    return info
