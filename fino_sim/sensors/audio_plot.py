"""A picture of one episode's audio for a person: waveform, log-mel spectrogram and logged events."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np

#: Event lanes, bottom to top, with their colours.
LANES = {"robot": "tab:gray", "gripper": "tab:purple", "slide": "tab:green", "bead": "tab:orange",
         "impact": "tab:red"}
MAX_LABELS = 8  # impacts annotated with their body names (the loudest ones)


def _mel_db(audio: np.ndarray, sample_rate: int):
    import librosa

    hop = max(sample_rate // 250, 1)  # 4 ms columns
    n_fft = 512  # 32 ms: onsets smear by at most +-16 ms
    mel = librosa.feature.melspectrogram(y=audio.astype(np.float32), sr=sample_rate, n_fft=n_fft,
                                         hop_length=hop, n_mels=64, fmax=sample_rate / 2, power=2.0)
    # dB re full scale: a full-scale sine has a power of ~(n_fft/4)^2 in its band.
    return librosa.power_to_db(mel, ref=(n_fft / 4) ** 2, amin=1e-12, top_db=None), hop


def plot_audio(audio: np.ndarray, sample_rate: int, events: list[dict], path, title: Optional[str] = None,
               onset: Optional[float] = None) -> Path:
    """Write a PNG: waveform, log-mel spectrogram and the events on one time axis; returns the path.

    ``audio``: float samples at full scale 1 (or int16 samples; a (samples, channels) array is
    mixed down); ``events``: the dicts of :func:`fino_sim.sensors.audio.synthesize` (any event
    without a known ``kind`` is skipped); ``onset``: a failure onset (s) drawn as a dashed line.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    audio = np.asarray(audio)
    if np.issubdtype(audio.dtype, np.integer):  # int16 samples: back to full scale 1
        audio = audio / 32767.0
    audio = np.asarray(audio, np.float64)
    if audio.ndim == 2:  # (samples, channels) as soundfile reads a stereo WAV: plot the mix
        audio = audio.mean(axis=1)
    audio = audio.ravel()
    if audio.size == 0:
        raise ValueError("plot_audio: audio is empty")
    if not sample_rate > 0:
        raise ValueError(f"plot_audio: sample_rate must be > 0, got {sample_rate!r}")
    dur = audio.size / sample_rate
    t = np.arange(audio.size) / sample_rate
    fig, (ax_w, ax_s, ax_e) = plt.subplots(3, 1, figsize=(13, 8), sharex=True,
                                           gridspec_kw={"height_ratios": [1.0, 1.6, 1.1]})
    ax_w.plot(t, audio, lw=0.4, color="tab:blue")
    ax_w.set_ylim(-1.02, 1.02)
    ax_w.set_ylabel("amplitude\n(full scale 1)")
    peak = float(np.abs(audio).max())
    rms = float(np.sqrt(np.mean(audio ** 2)))
    level = f"peak {20 * np.log10(max(peak, 1e-12)):.1f} dBFS, RMS {20 * np.log10(max(rms, 1e-12)):.1f} dBFS"
    ax_w.text(0.995, 0.95, level,
              transform=ax_w.transAxes, va="top", ha="right", fontsize=8, bbox=dict(fc="white", alpha=0.7, lw=0))

    import librosa.display

    mel, hop = _mel_db(audio, sample_rate)
    im = librosa.display.specshow(mel, sr=sample_rate, hop_length=hop, x_axis="time", y_axis="mel",
                                  fmax=sample_rate / 2, cmap="magma", vmin=-100, vmax=-10, ax=ax_s)
    ax_s.set_xlabel("")
    ax_s.set_ylabel("log-mel (Hz)")
    cax = ax_s.inset_axes([1.005, 0.0, 0.012, 1.0])
    fig.colorbar(im, cax=cax, label="dBFS")

    _events(ax_e, events)
    for ax in (ax_w, ax_s, ax_e):
        for e in events:
            if e["kind"] == "impact":
                ax.axvline(e["time"], color="tab:red", lw=0.6, alpha=0.35 if ax is not ax_e else 0.15)
        if onset is not None:
            ax.axvline(onset, color="k", ls="--", lw=1.2)
    if onset is not None:
        ax_w.text(onset, 1.04, " failure onset", transform=ax_w.get_xaxis_transform(), fontsize=8)
    ax_e.set_xlim(0, dur)
    ax_e.set_xlabel("time (s, simulation clock)")
    fig.suptitle(title or "episode audio", fontsize=11)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _events(ax, events: list[dict]) -> None:
    rows = {k: i for i, k in enumerate(LANES)}
    counts = {k: 0 for k in LANES}
    for e in events:
        k = e.get("kind")
        if k not in rows:
            continue
        counts[k] += 1
        y = rows[k]
        if "end" in e:  # spans: slides, robot motion, gripper motion
            ax.barh(y, e["end"] - e["time"], left=e["time"], height=0.5, color=LANES[k], alpha=0.6, lw=0)
    for k in ("impact", "bead"):
        ev = [e for e in events if e.get("kind") == k]
        if not ev:
            continue
        times = np.array([e["time"] for e in ev])
        imp = np.array([e.get("impulse", 0.0) for e in ev])
        size = 8 + 60 * np.clip((np.log10(np.maximum(imp, 1e-6)) + 5) / 5, 0, 1)  # 1e-5..1 N s
        jitter = (np.arange(len(ev)) % 5 - 2) * 0.06 if k == "bead" else np.zeros(len(ev))
        ax.scatter(times, rows[k] + jitter, s=size, color=LANES[k], alpha=0.7, lw=0)
    loud = sorted((e for e in events if e.get("kind") == "impact"), key=lambda e: -e.get("impulse", 0.0))
    for i, e in enumerate(sorted(loud[:MAX_LABELS], key=lambda e: e["time"])):
        ax.annotate(f"{e['body1']}-{e['body2']}\n{e['impulse']:.3g} N s", (e["time"], rows["impact"]),
                    xytext=(3, 6 + 10 * (i % 2)), textcoords="offset points", fontsize=7)
    ax.set_yticks(range(len(LANES)))
    ax.set_yticklabels([f"{k} ({counts[k]})" for k in LANES])
    ax.set_ylim(-0.6, len(LANES) + 0.3)
    ax.grid(axis="x", alpha=0.3)
