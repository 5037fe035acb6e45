"""The robot's own sound: gear whine and motor noise of the working arm, the gripper's motor.

:class:`RobotSoundLog` collects, per control step, the working arm's joint speeds and the fingers'
speed; :class:`RobotSound` turns them into samples block by block: a whine per joint at frequency
c_j·|qdot_j| (3 harmonics, tooth-mesh model) and a broadband motor noise, both following joint
speed, and the gripper motor while its fingers move, with a click when they start and stop.
"""
from __future__ import annotations

import math
from typing import Any, Optional

import numpy as np

from .dsp import ChunkedSource, band_filter, db_to_gain, sincos
from .synth import AudioConfig, child_rngs, draw


class RobotSoundLog:
    """Per control step: time (s, sim clock), joint velocities of the working arm (rad/s), gripper.

    ``gripper`` is the finger joint velocity (scalar or vector, any sign; magnitudes are summed),
    e.g. ``data.qvel[gripper_dof_ids]``. The gripper sound follows the fingers' actual motion.
    """

    def __init__(self):
        self._n = 0
        self._t = np.zeros(0)
        self._q: Optional[np.ndarray] = None  # (capacity, joints) once the first step is in
        self._g = np.zeros(0)

    def append(self, t: float, qvel, gripper=0.0) -> None:
        q = np.abs(np.asarray(qvel, np.float64)).ravel()
        if self._q is not None and q.shape != self._q.shape[1:]:
            raise ValueError(f"RobotSoundLog.append: qvel has {q.size} joints, earlier steps had {self._q.shape[1]}")
        if self._n and t < self._t[self._n - 1]:
            raise ValueError(f"RobotSoundLog.append: time {t} is before the previous step {self._t[self._n - 1]}")
        if not np.isfinite(q).all():
            raise ValueError(f"RobotSoundLog.append: qvel at t={t} is not finite: {q}")
        if self._q is None or self._n == len(self._t):  # full: double the capacity
            size = max(2 * self._n, 64)
            t_, q_, g_ = np.zeros(size), np.zeros((size, q.size)), np.zeros(size)
            if self._q is not None:
                t_[:self._n], q_[:self._n], g_[:self._n] = self._t[:self._n], self._q[:self._n], self._g[:self._n]
            self._t, self._q, self._g = t_, q_, g_
        n = self._n
        self._t[n], self._q[n] = float(t), q
        self._g[n] = abs(float(gripper)) if np.ndim(gripper) == 0 else float(np.abs(gripper).sum())
        self._n = n + 1

    def __len__(self) -> int:
        return self._n

    def since(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(times, joint speeds, finger speeds) of the entries at time >= ``t``: read-only views, not copies."""
        n = self._n
        i = int(np.searchsorted(self._t[:n], t)) if n else 0
        return self._t[i:n], self._q[i:n] if self._q is not None else np.zeros((0, 0)), self._g[i:n]

    def to_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies of (times, joint speeds (steps, joints), finger speeds)."""
        if not self._n:
            return np.zeros(0), np.zeros((0, 0)), np.zeros(0)
        n = self._n
        return self._t[:n].copy(), self._q[:n].copy(), self._g[:n].copy()


# ---------------------------------------------------------------------------------------------
# Robot: joint whine, motor noise, gripper motor
# ---------------------------------------------------------------------------------------------
def _segments(t: np.ndarray, active: np.ndarray, dt: float) -> list[tuple[float, float, np.ndarray]]:
    """(start, end, indices) of each run of consecutive ``active`` entries."""
    idx = np.flatnonzero(active)
    if len(idx) == 0:
        return []
    brk = np.flatnonzero(np.diff(idx) > 1)
    starts, ends = np.r_[idx[0], idx[brk + 1]], np.r_[idx[brk], idx[-1]]
    return [(float(t[s]), float(t[e] + dt), np.arange(s, e + 1)) for s, e in zip(starts, ends, strict=True)]


class RobotSound:
    """The arm's gear whine and motor noise and the gripper's motor, from the logged speeds.

    Computed ``block`` samples at a time (:meth:`block_out`): a logged joint or finger speed
    applies from the block it is handed to and is reached ``robot_ramp_s`` later, linearly from
    the current value. Every per-episode quantity is drawn from ``rng`` up front; the joint
    count is known at the first log entry (:meth:`setup`).
    """

    def __init__(self, rng: np.random.Generator, cfg: AudioConfig, block: int):
        self.cfg, self.fs, self.block = cfg, cfg.sample_rate, block
        fs = self.fs
        self.whine_db, self.grip_db = draw(rng, cfg.whine_dbfs_range), draw(rng, cfg.gripper_dbfs_range)
        self.c_grip = draw(rng, cfg.gripper_hz_per_speed)
        self.harm = np.array([1.0, 0.5, 0.3]) * rng.uniform(0.7, 1.3, 3)
        self.motor = band_filter(draw(rng, (300.0, 800.0)), draw(rng, (2500.0, 5000.0)), fs)
        self.grip_noise = band_filter(800.0, 4000.0, fs)
        n_click = int(0.006 * fs)
        click = band_filter(1500.0, 6000.0, fs)(rng.standard_normal(n_click))
        self.click = (click / max(float(np.sqrt(np.mean(click ** 2))), 1e-12)
                      * np.exp(-np.arange(n_click) / (0.0015 * fs)))
        self.r_joint, self.r_motor, self.r_grip = child_rngs(rng, 3)
        self.noise = ChunkedSource(lambda a, n: np.stack([self.motor(self.r_motor.standard_normal(n)),
                                                          self.grip_noise(self.r_grip.standard_normal(n))]))
        self.pending = np.zeros(block + n_click)   # clicks running past the current block
        self.clicking = False                       # whether pending holds a click
        self.moving = (False, False)                # whether the joints' and the fingers' speeds are not all zero
        self.n_joints: Optional[int] = None

    def setup(self, n_joints: int) -> None:
        cfg = self.cfg
        self.n_joints = n_joints
        self.c_joint = self.r_joint.uniform(*cfg.whine_hz_per_rad_s, n_joints)
        w = self.r_joint.uniform(0.3, 1.0, n_joints)
        self.phase0 = self.r_joint.uniform(0, 2 * np.pi, n_joints)
        amp = db_to_gain(self.whine_db) * math.sqrt(2.0) / math.sqrt(float((w ** 2).sum() * (self.harm ** 2).sum()))
        self.whine_amp = amp * w
        self.whine_k = (2 * np.pi / self.fs) * self.c_joint[:, None]
        self.harm_c = np.arange(1.0, len(self.harm) + 1)[:, None, None] * self.c_joint[None, :, None]
        self.harm_pow = float((self.harm ** 2).sum()) / 2.0
        # sum_h harm_h sin(h x) = sin(x) * P(cos x), P = sum_h harm_h U_{h-1} (Chebyshev polynomials of the
        # second kind: U_0 = 1, U_1 = 2c, U_h = 2c U_{h-1} - U_{h-2}); its coefficients, highest power first
        c = np.polynomial.Polynomial([0.0, 1.0])
        u_prev, u, total = c * 0.0, c * 0.0 + 1.0, c * 0.0
        for gh in self.harm:
            total = total + gh * u
            u_prev, u = u, 2.0 * c * u - u_prev
        self.tone_poly = np.pad(total.coef, (0, len(self.harm) - len(total.coef)))[::-1].copy()
        self.grip_amp = db_to_gain(self.grip_db) * math.sqrt(2.0)
        # speeds (joints, then fingers) ramp linearly from s0 at sample n0 to target over robot_ramp_s
        self.s0, self.target, self.n0 = np.zeros(n_joints + 1), np.zeros(n_joints + 1), 0
        self.ramp = max(int(round(cfg.robot_ramp_s * self.fs)), 1)
        # running sum of each speed (samples x rad/s: the phase is whine_k times it, plus phase0)
        self.phase_sum = np.zeros(n_joints + 1)
        self.index = np.arange(float(self.block))
        self.count = self.index + 1.0
        self._ramp: tuple = (None,)   # (a - n0, rows [1, r], rows [1, i + 1, cumsum(r)]) of the last block
        self.whine_amp32 = self.whine_amp.astype(np.float32)
        self.whine_cycles = self.c_joint / self.fs          # phase cycles per sample and rad/s
        self.phase0_cycles = self.phase0 / (2 * np.pi)
        self.harm_c_max = float(self.harm_c.max())
        self.tone_poly32 = self.tone_poly.astype(np.float32)
        self.grip_on = False

    def block_out(self, a: int, q: Optional[np.ndarray], g: Optional[np.ndarray]) -> np.ndarray:
        """The block starting at sample ``a``; ``q``, ``g``: the joint and finger speeds logged for it."""
        size, cfg = self.block, self.cfg
        pending = self.pending
        if self.n_joints is not None and q is not None:
            # the speeds reached so far start the ramp to the new targets
            self.s0 = self.s0 + (self.target - self.s0) * min((a - self.n0) / self.ramp, 1.0)
            grip = g[-1] if g[-1] > 0.1 * cfg.gripper_ref_speed else 0.0
            self.target, self.n0 = np.concatenate([q[-1], [grip]]), a
            for gk in g:
                on = bool(gk > 0.1 * cfg.gripper_ref_speed)
                if on != self.grip_on:  # the gripper motor starts or stops: a click
                    pending[:len(self.click)] += self.click * (self.grip_amp * 2.0)
                    self.grip_on, self.clicking = on, True
            # which speeds are not zero (they change only here)
            self.moving = (bool(self.s0[:-1].any() or self.target[:-1].any()), bool(self.s0[-1] or self.target[-1]))
        if self.clicking:  # a click still running: shift it along
            out = pending[:size].copy()
            pending[:-size] = pending[size:]
            pending[-size:] = 0.0
            self.clicking = bool(pending.any())
        else:
            out = np.zeros(size)
        if self.n_joints is None:
            return out
        s0, d, ps = self.s0, self.target - self.s0, self.phase_sum
        joints, fingers = self.moving
        if not (joints or fingers):
            return out  # standing still: silent (and the phases stay put)
        # every speed ramps with the same r = min((n - n0) / ramp, 1): s = s0 + (target - s0) * r, and its
        # running sum over the block is phase_sum + (i + 1) * s0 + (target - s0) * cumsum(r)[i]
        if self._ramp[0] != a - self.n0:  # in the envs every entry starts a ramp at a block start
            r = np.minimum((self.index + float(a - self.n0)) / self.ramp, 1.0)
            one = np.ones(size)
            rows = np.stack([one, r])
            self._ramp = (a - self.n0, (rows, (rows / cfg.whine_ref_speed).astype(np.float32)),
                          np.stack([one, self.count, np.cumsum(r)]))
        ramp, sums = self._ramp[1:]
        r, rsum = ramp[0][1], sums[2]
        self.phase_sum = ps + size * s0 + d * rsum[-1]
        noise = self.noise(a, size)
        if joints:
            out += self._whine(s0[:-1], d[:-1], ps[:-1], ramp, sums, noise[0])
        if fingers:
            sg = s0[-1] + d[-1] * r
            env_g = self.grip_amp * np.minimum(sg / cfg.gripper_ref_speed, 3.0) ** 0.8
            kg = 2 * np.pi * self.c_grip / self.fs
            sin1, cos1 = sincos(kg * ps[-1] + (kg * s0[-1]) * self.count + (kg * d[-1]) * rsum)
            out += env_g * (sin1 * (1.0 + 0.8 * cos1) + 0.3 * noise[1])  # sin x + 0.4 sin 2x + noise
        return out

    def _whine(self, s0, d, ps, ramp, sums, noise) -> np.ndarray:
        """The joints' gear whine and motor noise over a block: speeds [s0, d] @ ``ramp`` (rows 1, r)
        (``ramp[1]``: the rows 1 and r divided by whine_ref_speed, in single precision) and running
        sums [ps, s0, d] @ ``sums`` (rows 1, i + 1, cumsum(r)).

        The tones are computed in single precision from phases reduced to one cycle in double precision:
        a relative error ~1e-7 on a sound ~40 dB under full scale (~1e-9 of full scale), for a quarter of
        the cost of double precision's pow, sin and cos.
        """
        ref, fs = self.cfg.whine_ref_speed, self.fs
        # the speeds are linear over the block: their extremes are at its ends
        lo, hi = min(float(s0.min()), float((s0 + d).min())), max(float(s0.max()), float((s0 + d).max()))
        x = np.array((s0, d), np.float32).T @ ramp[1]
        if hi > 3.0 * ref:
            np.minimum(x, np.float32(3.0), out=x)
        if lo < 1e-30 * ref:  # a joint at rest (x = 0) gets level 1e-24 instead of 0: log stays finite
            np.maximum(x, np.float32(1e-30), out=x)
        level = np.exp(np.log(x) * np.float32(0.8))
        k = self.whine_cycles
        cycles = np.array((k * ps + self.phase0_cycles, k * s0, k * d)).T @ sums
        cycles -= np.rint(cycles)
        phase = np.multiply(cycles, 2 * np.pi, out=np.empty(cycles.shape, np.float32), casting="same_kind")
        sin1, cos1 = np.sin(phase), np.cos(phase)
        if self.harm_c_max * hi < 0.45 * fs:
            # sum_h harm_h sin(h x) = sin(x) P(cos x), P evaluated by Horner's rule
            poly = self.tone_poly32
            p = poly[0] * cos1 + poly[1]
            for coef in poly[2:]:
                p = p * cos1 + coef
            tone = sin1 * p
        else:  # harmonics above the band are dropped where they are
            s = s0[:, None] + d[:, None] * ramp[0][1]
            parts = [sin1, np.float32(2.0) * cos1 * sin1]
            while len(parts) < len(self.harm):
                parts.append(np.float32(2.0) * cos1 * parts[-1] - parts[-2])
            tone = np.zeros(phase.shape, np.float32)
            for h, part in enumerate(parts):
                tone += np.float32(self.harm[h]) * part * (self.harm_c[h] * s < 0.45 * fs)
        amp = self.whine_amp32
        whine = np.einsum("j,ji,ji->i", amp, level, tone)
        # broadband motor noise 6 dB under the whine's RMS
        power = np.einsum("j,ji,ji->i", amp * amp, level, level)
        return (whine + np.float32(0.5 * math.sqrt(self.harm_pow)) * np.sqrt(power) * noise.astype(np.float32)
                ).astype(np.float64)

    def events(self, robot_log: Optional[RobotSoundLog], n: int) -> list[dict[str, Any]]:
        """``robot`` (arm moving) and ``gripper`` (fingers moving) events of the first ``n`` samples."""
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
