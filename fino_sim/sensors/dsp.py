"""Causal signal-processing building blocks of the audio synthesizer.

Every block carries its state from one call to the next (filter states, convolution history,
the surface profile generated so far), so a signal computed block by block equals the signal
computed in one go, bit for bit, whatever the block lengths.
"""
from __future__ import annotations

import functools
import math
from typing import Callable, Optional

import numpy as np
from scipy import signal

SPEED_OF_SOUND = 343.0       # m/s, air at 20 C
INT16_FULL_SCALE = 32767     # full scale 1.0 (0 dBFS) written as int16


def db_to_gain(x: float) -> float:
    """Amplitude factor of a level in dB."""
    return 10.0 ** (x / 20.0)


def to_int16(audio: np.ndarray) -> np.ndarray:
    """float waveform in [-1, 1] -> int16 samples (clipped, never wrapped)."""
    return np.round(np.clip(np.asarray(audio, np.float64), -1.0, 1.0) * INT16_FULL_SCALE).astype(np.int16)


def noise_gain(sos: np.ndarray, n: int = 1 << 15) -> float:
    """RMS of ``sosfilt(sos, white unit-variance noise)``: the impulse response's energy."""
    imp = np.zeros(n)
    imp[0] = 1.0
    return float(np.sqrt(np.sum(signal.sosfilt(sos, imp) ** 2)))


# Pinking filter (J. O. Smith, "Spectral Audio Signal Processing", pink noise example): 1/f within
# +-0.5 dB from ~0.0007 fs (11 Hz at 16 kHz) up; flat below.
PINK_SOS = signal.tf2sos([0.049922035, -0.095993537, 0.050612699, -0.004408786],
                         [1.0, -2.494956002, 2.017265875, -0.522189400])
PINK_GAIN = noise_gain(PINK_SOS, 1 << 16)


try:  # the C loop behind signal.sosfilt, without its per-call argument handling (~80 us a call)
    from scipy.signal._sosfilt import _sosfilt
except ImportError:  # pragma: no cover
    _sosfilt = None


# sin and cos to full double precision without a libm call per sample: a 4096-entry table and the
# Taylor series of the remainder (|r| <= pi/4096: the first omitted terms are below 1e-21)
_SINCOS_N = 4096
_SINCOS_STEP = 2 * np.pi / _SINCOS_N
_SIN_TABLE = np.sin(np.arange(_SINCOS_N) * _SINCOS_STEP)
_COS_TABLE = np.cos(np.arange(_SINCOS_N) * _SINCOS_STEP)


def sincos(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(sin(x), cos(x))`` to a few ulp plus the rounding of ``x`` itself (|x| * 1e-16), 2-3x faster
    than ``np.sin`` and ``np.cos``: x = k * 2 pi / 4096 + r, the first part's sin/cos tabulated, the
    second's from their series."""
    t = x * (1.0 / _SINCOS_STEP)
    k = np.rint(t)
    r = (t - k) * _SINCOS_STEP
    i = k.astype(np.int64) & (_SINCOS_N - 1)
    r2 = r * r
    sr = r * (1.0 + r2 * (r2 * (1.0 / 120.0) - 1.0 / 6.0))
    cr = 1.0 + r2 * (r2 * (1.0 / 24.0) - 0.5)
    st, ct = _SIN_TABLE.take(i), _COS_TABLE.take(i)
    return st * cr + ct * sr, ct * cr - st * sr


class Filter:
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


def band_filter(lo: float, hi: float, fs: int) -> Filter:
    """2nd-order Butterworth band-pass whose output is unit RMS for unit white noise."""
    sos, scale = _band_design(float(lo), float(hi), int(fs))
    return Filter(sos.copy(), scale)


@functools.lru_cache(maxsize=32)
def _band_design(lo: float, hi: float, fs: int) -> tuple[np.ndarray, float]:
    """The band-pass's sections and output scale (the fixed-band filters are designed once a process)."""
    sos = signal.butter(2, [lo, hi], btype="bandpass", fs=fs, output="sos")
    return sos, 1.0 / noise_gain(sos)


class ChunkedSource:
    """A source that reads no log (noise, hum), computed ``CHUNK`` samples at a time on a fixed grid.

    ``gen(start, n)`` returns samples ``start .. start + n`` (the last axis); calls come in order.
    """

    CHUNK = 4000

    def __init__(self, gen: Callable[[int, int], np.ndarray]):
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


class SurfaceProfile:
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
            for k, (p, w) in enumerate(zip(self.p, self.w, strict=True)):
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


def room_ir(rng: np.random.Generator, fs: int, rt60: float, drr_db: float, dist: float) -> np.ndarray:
    """Room impulse response: the direct path after ``dist``/343 s, six early reflections 1.5-15 ms
    later, and an exponentially decaying noise tail (RT60 ``rt60``) at a direct-to-reverberant
    ratio of ``drr_db``."""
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


class Convolver:
    """Zero-latency partitioned convolution with its state carried, computed a block of frames at a time.

    Two partition sizes (Gardner's non-uniform scheme, overlap-save): the response's first
    ``head`` frames in partitions of one frame, computed per frame; the rest (the tail) in
    partitions of ``head`` frames, computed once per ``head`` frames on a fixed grid from inputs
    already complete (the tail starts ``head`` frames late). ``conv(x)`` convolves one frame,
    ``conv.frames(X)`` consecutive frames (rows) in one pass; every output frame is the same
    numbers whatever the grouping (sums in partition order, one frequency bin after another).
    """

    def __init__(self, h: np.ndarray, frame: int, head: int = 8):
        if not (isinstance(head, int) and head >= 1):
            raise ValueError(f"Convolver: head must be an int >= 1 frames, got {head!r}")
        h = np.asarray(h, np.float64)
        F, L = frame, head
        self.frame, self.head = F, L
        hh = np.zeros(L * F)
        hh[:min(len(h), L * F)] = h[:L * F]
        self.head_spectra = np.fft.rfft(hh.reshape(L, F), 2 * F, axis=1)[::-1].copy()  # last partition first
        tail = h[L * F:]
        self.n_tail = -(-len(tail) // (L * F))
        tp = np.zeros((self.n_tail, L * F))
        tp.flat[:len(tail)] = tail
        self.tail_spectra = np.fft.rfft(tp, 2 * L * F, axis=1)[::-1].copy()
        self.j = 0                                             # frames convolved so far
        self.prev = np.zeros(F)                                # the previous input frame
        self.history = np.zeros((L - 1, F + 1), complex)       # spectra of the last L - 1 input frames
        self.block_in = np.zeros(2 * L * F)                    # the last two input blocks (the current one filling)
        # spectra of the complete input blocks, stored twice so that the last n_tail are one slice
        self.tail_fdl = np.zeros((2 * self.n_tail, L * F + 1), complex)
        self.tail_pos = 0
        self.tail_out = np.zeros(L * F)                        # the tail's output over the current block

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.frames(np.asarray(x, np.float64)[None])[0]

    def frames(self, x: np.ndarray) -> np.ndarray:
        """Output frames for the input frames ``x`` (shape (frames, frame))."""
        F, L = self.frame, self.head
        out = self._head(x)
        i = 0
        while i < len(x) and self.n_tail:  # the tail, block by block
            pos = self.j % L
            if pos == 0:
                self._tail_block()
            n = min(L - pos, len(x) - i)
            out[i:i + n] += self.tail_out[pos * F:(pos + n) * F].reshape(n, F)
            self.block_in[(L + pos) * F:(L + pos + n) * F] = x[i:i + n].ravel()
            self.j += n
            i += n
        return out

    def _head(self, x: np.ndarray) -> np.ndarray:
        F, m = self.frame, len(x)
        flat = np.concatenate([self.prev, x.ravel()])
        self.prev = flat[-F:].copy()
        X = np.fft.rfft(np.concatenate([flat[:-F].reshape(m, F), flat[F:].reshape(m, F)], axis=1), axis=1)
        spectra = np.concatenate([self.history, X])
        # frame j: spectra[j + k] times partition L - 1 - k, summed in k order (a window view, no copy)
        st = spectra.strides
        win = np.ndarray((m, self.head, F + 1), complex, buffer=spectra, strides=(st[0], st[0], st[1]))
        Y = np.einsum("jkb,kb->jb", win, self.head_spectra)
        self.history = spectra[m:].copy()
        return np.fft.irfft(Y, 2 * F, axis=1)[:, F:]

    def _tail_block(self) -> None:
        """At a block boundary: take in the block just completed, compute the tail over the next one."""
        B, n = self.head * self.frame, self.n_tail
        if self.j:
            p = self.tail_pos
            self.tail_fdl[p] = self.tail_fdl[p + n] = np.fft.rfft(self.block_in)
            self.tail_pos = (p + 1) % n
            self.block_in[:B] = self.block_in[B:]
            self.block_in[B:] = 0.0
        p = self.tail_pos
        Y = np.einsum("kb,kb->b", self.tail_fdl[p:p + n], self.tail_spectra)
        self.tail_out = np.fft.irfft(Y, 2 * B)[B:]
