"""fino-sim eval without MuJoCo: the observation loader, the protocol, online delay, faults, sections, reports, CLI.

Datasets come from ``fino_sim.data.generate`` with a fake episode producer (below): 2 s episodes at 5 fps,
32x32 frames, room noise at -60 dBFS; an injected drop or collision that fails rings a loud burst at its
onset, an injected mislocalization fails silently, an injection below severity 0.4 is a near miss.
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest

from fino_sim.config import MODES
from fino_sim.data import layout as L
from fino_sim.data.episodes import OBSERVATION_FIELDS, Observation, load_episode
from fino_sim.episode import Episode
from fino_sim.eval import faults as F
from fino_sim.eval.bench import TIMING_KEYS, EvalConfig, evaluate
from fino_sim.eval.online import detection_delay
from fino_sim.eval.protocol import DetectorError, check_score, load_detector
from fino_sim.eval.reference import AudioEnergy, peak_window_dbfs
from fino_sim.eval.report import write_report

SR = 16000
ONSET = 1.2
LOUD_MODES = ("drop", "collision")


def fake_episode(task, seed, failure=None, robot="Panda", size=32, fps=10.0, render=True, arm_camera=False):
    """A 2 s episode whose outcome and sound follow the injected spec (see the module docstring)."""
    rng = np.random.default_rng(seed)
    n = int(round(2 * fps))
    yy, xx = np.mgrid[0:size, 0:size]
    rgb = np.stack(
        [np.stack([(xx * 5 + 3 * i) % 256, (yy * 7) % 256, np.full_like(xx, seed % 200)], -1) for i in range(n)]
    ).astype(np.uint8)
    depth = (1000 + 2 * yy[None] + rng.integers(0, 4, (n, size, size))).astype(np.uint16)
    stamps = np.arange(n, dtype=np.float64) / fps
    audio = (0.001 * rng.standard_normal(2 * SR)).astype(np.float32)  # -60 dBFS
    failed = failure is not None and failure.severity >= 0.4
    if failed and failure.mode in LOUD_MODES:
        k = int(ONSET * SR)
        audio[k : k + 3200] += (0.3 * np.exp(-np.arange(3200) / 800) * np.sin(np.arange(3200) * 0.7)).astype(np.float32)
    injection = None
    if failure is not None:
        injection = {**failure.to_dict(), **failure.magnitude(task), "start": 0.6}
    return Episode(
        task=task,
        seed=int(seed),
        spec=failure,
        rgb=rgb,
        depth=depth,
        timestamps=stamps,
        proprio=np.zeros((40, 4), np.float32),
        actions=np.zeros((40, 2), np.float32),
        phases={"approach": (0.0, 0.6), "manipulate": (0.6, 1.4), "retreat": (1.4, 1.9)},
        events=[],
        label=int(failed),
        failure_types=[MODES[task][failure.mode]] if failed else [],
        onset=ONSET if failed else None,
        near_miss=failure is not None and not failed,
        invalid=False,
        config={"robot": robot, "size": size, "fps": fps},
        injection=injection,
        duration=2.0,
        audio=audio,
        sample_rate=SR,
    )


def _generate(root: Path, **kw) -> Path:
    from fino_sim.data.generate import GenerateConfig, generate

    opts = dict(
        tasks="place",
        n=8,
        failure_rate=0.75,
        modes="drop,mislocalize",
        severity="0.2:1.0",
        seed=1,
        workers=1,
        robot="Panda",
        size=32,
        fps=5,  # 10 frames an episode: every evaluate reads each episode's frames
        twins=True,
        out=str(root),
    )
    opts.update(kw)
    generate(GenerateConfig(**opts), episode_fn=fake_episode, progress=False)
    return root


@pytest.fixture(scope="module")
def fake_data(tmp_path_factory) -> Path:
    return _generate(tmp_path_factory.mktemp("evalfake") / "data")


@pytest.fixture(scope="module")
def real_data(datasets) -> Path:
    """make_real_fixture's FAILURE-like dataset (pour/12 has no WAV), 9 frames a bag, shared by the session
    (conftest.py): read, never changed."""
    return datasets.real(9).root


FAST = EvalConfig(online_steps=5, samplings=3, faults="all")


class Spy:
    """Records what each call receives; scores by audio energy, so the sections have something to show."""

    name = "spy"

    def __init__(self):
        self.full, self.partial = [], []
        self.inner = AudioEnergy()

    def predict(self, obs):
        self.full.append(obs)
        return self.inner.predict(obs)

    def predict_partial(self, obs, t, rng):
        assert isinstance(rng, np.random.Generator)
        self.partial.append((t, obs))
        return self.inner.predict(obs)


# ---- observation and loader --------------------------------------------------------------------


def test_observation_is_label_free_and_read_only(fake_data):
    obs, truth = load_episode(fake_data, "place", 1)
    assert tuple(f.name for f in fields(obs)) == OBSERVATION_FIELDS
    for leak in ("label", "onset", "phases", "injection", "events", "spec", "failure_types"):
        assert not hasattr(obs, leak)
    assert obs.rgb.dtype == np.uint8 and obs.depth.dtype == np.uint16 and obs.audio.dtype == np.float32
    assert obs.rgb.shape == (10, 32, 32, 3) and obs.sample_rate == SR and len(obs.audio) == 2 * SR
    with pytest.raises(ValueError):
        obs.rgb[0, 0, 0, 0] = 1
    assert truth.key == "place/1" and truth.generated and truth.phases["approach"] == (0.0, 0.6)


def test_loader_truth_matches_what_was_generated(fake_data):
    metas = {
        json.loads(line)["bag"]: json.loads(line) for line in (fake_data / L.EPISODES_FILE).read_text().splitlines()
    }
    for bag, m in metas.items():
        obs, truth = load_episode(fake_data, "place", bag)
        assert truth.label == m["label"] and truth.onset == m["onset"] and truth.near_miss == m["near_miss"]
        assert list(truth.failure_types) == m["failure_types"] and truth.injection == m["injection"]
        assert truth.twin == (None if m["twin_of"] is None else str(m["twin_of"]))
        np.testing.assert_array_equal(obs.timestamps, np.arange(10) / 5.0)
    # the WAV holds int16 samples; the observation's waveform is them / 32768, exactly
    import soundfile as sf

    pcm, _ = sf.read(L.audio_path(fake_data, "place", 1), dtype="int16")
    np.testing.assert_array_equal(load_episode(fake_data, "place", 1)[0].audio * 32768, pcm.astype(np.float32))


def test_loader_on_real_layout_has_no_onset_and_no_audio_where_the_wav_is_missing(real_data):
    obs, truth = load_episode(real_data, "pour", 12)
    assert obs.audio is None and obs.rgb.shape == (9, 480, 640, 3)
    assert truth.label == 1 and truth.onset is None and truth.failure_types is None and not truth.generated
    obs, truth = load_episode(real_data, "push", 4)
    assert obs.audio is not None and truth.label == 0


def test_loader_errors_name_the_bag(tmp_path, fake_data):
    from fino_sim.data import DatasetError

    with pytest.raises(DatasetError, match="no annotated bag '99'"):
        load_episode(fake_data, "place", 99)
    with pytest.raises(ValueError, match="unknown task 'fly'"):
        load_episode(fake_data, "fly", 1)


def test_until_keeps_only_what_was_seen_by_t():
    ts = np.array([0.0, 0.1, 0.2, 0.3])
    obs = Observation(
        "place",
        np.zeros((4, 2, 2, 3), np.uint8),
        np.zeros((4, 2, 2), np.uint16),
        ts,
        np.arange(16000 * 0.4, dtype=np.float32),
        16000,
    )
    part = obs.until(0.15)
    assert len(part.timestamps) == 2 and part.timestamps[-1] <= 0.15
    assert len(part.audio) == 2401  # samples 0 .. 2400 sit at 0 .. 0.15 s
    assert obs.until(0.3).rgb.shape[0] == 4 and obs.until(10.0).audio.shape[0] == 6400
    with pytest.raises(ValueError, match="before the first frame"):
        obs.until(-0.01)


# ---- protocol ----------------------------------------------------------------------------------


@pytest.mark.parametrize("value", [0.0, 1, 0.25, np.float32(0.5), np.array(0.7), np.array([0.1])])
def test_check_score_accepts_probabilities(value):
    assert 0.0 <= check_score(value, "x") <= 1.0


@pytest.mark.parametrize(
    "value, message",
    [
        (float("nan"), "nan"),
        (math.inf, "inf"),
        (1.5, "outside"),
        (-0.1, "outside"),
        (True, "bool"),
        (None, "NoneType"),
        ("0.5", "str"),
        ([0.5], "list"),
        (np.array([0.1, 0.2]), "shape"),
    ],
)
def test_check_score_rejects_everything_else(value, message):
    with pytest.raises(DetectorError, match=message):
        check_score(value, "episode place/1: d.predict")


class WithDevice:
    def __init__(self, device="cpu"):
        self.device = device

    def predict(self, obs):
        return 0.5


def make_detector():
    return WithDevice("made")


def test_load_detector_forms():
    det, ident = load_detector("always-failure")
    assert ident["kind"] == "reference" and ident["predict_partial"] and det.predict(None) == 1.0
    det, ident = load_detector("audio-energy")
    assert ident["params"]["threshold_dbfs"] == -33.0
    det, ident = load_detector(f"{__name__}:WithDevice", device="cuda:1")
    assert det.device == "cuda:1" and ident["kind"] == "python" and not ident["predict_partial"]
    det, _ = load_detector(f"{__name__}:make_detector")
    assert det.device == "made"
    det, ident = load_detector(WithDevice())
    assert ident["kind"] == "object"
    with pytest.raises(ValueError, match="no attribute 'Nope'"):
        load_detector(f"{__name__}:Nope")
    with pytest.raises(ValueError, match="cannot import module"):
        load_detector("no_such_module_xyz:Det")
    with pytest.raises(ValueError, match="expected 'module:attr'"):
        load_detector("not-a-detector")
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        load_detector("runs/missing.pt")


# ---- online delay ------------------------------------------------------------------------------


def test_detection_delay_hand_built():
    times = [1.0, 2.0, 3.0, 4.0, 5.0]
    # onset 2.5: the first alarm at or after it is at 4.0 -> delay 1.5; the 1.0 alarm is an early one
    d = detection_delay(times, [0.9, 0.2, 0.4, 0.6, 0.8], onset=2.5, threshold=0.5)
    assert d == {"detected": True, "delay": 1.5, "alarm_time": 4.0, "early_alarm": True, "first_early_alarm": 1.0}
    d = detection_delay(
        times, [0.0, 0.0, 0.5, 0.0, 0.0], onset=3.0, threshold=0.5
    )  # exactly at the onset, >= threshold
    assert d["detected"] and d["delay"] == 0.0 and not d["early_alarm"]
    d = detection_delay(times, [0.1] * 5, onset=2.0, threshold=0.5)
    assert not d["detected"] and d["delay"] is None and not d["early_alarm"]
    with pytest.raises(ValueError, match="onset"):
        detection_delay(times, [0.1] * 5, onset=None, threshold=0.5)


def test_predict_partial_never_sees_frames_or_audio_after_t(fake_data):
    spy = Spy()
    report = evaluate(spy, fake_data, EvalConfig(online_steps=10, samplings=2, faults="none"))
    assert len(spy.partial) == report["counts"]["scored"] * 10 * 2
    for t, obs in spy.partial:
        assert type(obs) is Observation
        assert obs.timestamps[-1] <= t
        n = len(obs.audio)
        assert obs.start_time + (n - 1) / obs.sample_rate <= t + 1e-9  # the last sample was heard by t
        assert n == 2 * SR or obs.start_time + n / obs.sample_rate > t - 1e-9  # and nothing heard by t is withheld
    assert max(t for t, _ in spy.partial) == pytest.approx(1.9999375)  # 100 %: the last audio sample


def test_delay_and_online_use_the_recorded_onsets(fake_data):
    report = evaluate("audio-energy", fake_data, EvalConfig(online_steps=10, samplings=1, faults="none"))
    d = report["delay"]
    loud = [e for e in report["episodes"] if e["label"] == 1 and e["injection"]["mode"] in LOUD_MODES]
    assert d["available"] and d["n_with_onset"] == report["counts"]["total"]["failure"]
    # the burst starts at the onset, 1.2 s; grid points are k * 0.19999 s: the last before the onset (1.19996 s)
    # hears none of it, the next (1.39996 s) all 0.2 s of it: the first alarm comes 0.2 s after the onset
    by = {r["episode"]: r for r in d["episodes"]}
    for e in loud:
        assert by[e["episode"]]["delay"] == pytest.approx(0.2, abs=1e-3) and not by[e["episode"]]["early_alarm"]
    assert d["detected"] == len(loud) and d["missed"] == d["n_with_onset"] - len(loud)
    o = report["online"]
    assert o["accuracy_so_far"][0] == 1.0  # at 20 % no failure had happened and none was called
    assert o["accuracy"][-1] == pytest.approx(np.mean([(e["score"] >= 0.5) == e["label"] for e in report["episodes"]]))


# ---- faults ------------------------------------------------------------------------------------


def test_faults_change_the_data_not_the_shapes(fake_data):
    obs, _ = load_episode(fake_data, "place", 2)
    cfg = F.FaultConfig()
    out = {name: F.apply_fault(obs, name, np.random.default_rng(0), cfg) for name in F.FAULTS}
    for name, o in out.items():
        assert o.rgb.shape == obs.rgb.shape and o.depth.shape == obs.depth.shape and o.audio.shape == obs.audio.shape, (
            name
        )
        assert o.rgb.dtype == np.uint8 and o.depth.dtype == np.uint16 and o.audio.dtype == np.float32, name
    assert not out["audio_off"].audio.any() and np.array_equal(out["audio_off"].rgb, obs.rgb)
    assert not out["depth_off"].depth.any() and np.array_equal(out["depth_off"].audio, obs.audio)
    occluded = (out["occlude"].depth == 0) & (obs.depth != 0)
    assert occluded.all(axis=0).sum() == 16 * 16 and (out["occlude"].rgb[occluded] == 0).all()
    noise = out["noise"].audio.astype(np.float64) - obs.audio
    assert np.std(noise) == pytest.approx(cfg.noise_audio_sigma, rel=0.02)
    assert np.std(out["noise"].depth.astype(np.float64) - obs.depth) == pytest.approx(cfg.noise_depth_mm, rel=0.05)
    again = F.apply_fault(obs, "noise", np.random.default_rng(0), cfg)
    assert np.array_equal(again.rgb, out["noise"].rgb) and np.array_equal(again.audio, out["noise"].audio)
    with pytest.raises(ValueError, match="unknown sensor fault 'fog'"):
        F.parse_faults("noise,fog")
    assert F.parse_faults("all") == F.FAULTS and F.parse_faults("none") == ()


def test_audio_energy_level_and_threshold():
    sr = 16000
    quiet = (0.001 * np.random.default_rng(0).standard_normal(sr)).astype(np.float32)
    assert peak_window_dbfs(quiet, sr, 0.3) == pytest.approx(-60, abs=0.5)
    loud = quiet.copy()
    loud[8000 : 8000 + int(0.3 * sr)] = 0.05  # a 300 ms stretch at -26 dBFS
    assert peak_window_dbfs(loud, sr, 0.3) == pytest.approx(20 * np.log10(0.05), abs=0.01)
    det = AudioEnergy()

    def mk(a):
        return Observation("place", np.zeros((1, 2, 2, 3), np.uint8), np.zeros((1, 2, 2), np.uint16),
                           np.zeros(1), a, sr)

    assert det.predict(mk(quiet)) < 1e-5 and det.predict(mk(loud)) > 0.95
    at = np.full(sr, 10 ** (-33 / 20), np.float32)  # exactly at the threshold
    assert det.predict(mk(at)) == pytest.approx(0.5, abs=1e-3)


# ---- sections and reports ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def report_ae(fake_data, tmp_path_factory):
    out = tmp_path_factory.mktemp("rep")
    report = evaluate("audio-energy", fake_data, FAST)
    return report, write_report(report, out)


def test_report_has_every_section_and_plot(report_ae):
    report, written = report_ae
    for sec in ("failure_types", "false_alarms", "online", "delay", "stress", "faults", "twins"):
        assert report[sec]["available"], (sec, report[sec])
    assert set(written) == {"json", "md", "confusion", "f1_per_task", "online", "delay", "stress", "faults"}
    for p in written.values():
        assert p.stat().st_size > 0
    md = written["md"].read_text()
    assert md.startswith("# Detector evaluation: audio-energy")
    for title in (
        "## Per task",
        "## Recall per failure type",
        "## False alarms",
        "## Online detection",
        "## Detection delay",
        "## Stress curves",
        "## Sensor faults",
        "## Twins",
        "## Latency",
    ):
        assert title in md
    assert "Not available" not in md and "always-failure" in md and "majority class" in md
    assert json.loads(written["json"].read_text()) == report


def test_sections_count_what_the_data_holds(report_ae):
    report, _ = report_ae
    eps = report["episodes"]
    loud = [e for e in eps if e["label"] == 1 and e["injection"]["mode"] == "drop"]
    quiet = [e for e in eps if e["label"] == 1 and e["injection"]["mode"] == "mislocalize"]
    assert loud and quiet
    per = report["failure_types"]["per_type"]
    assert per["drop"] == {"n": len(loud), "detected": len(loud), "recall": 1.0}
    assert per["mislocalization"]["detected"] == 0
    fa = report["false_alarms"]
    near = [e for e in eps if e["near_miss"]]
    assert fa["successes"]["alarms"] == 0 and fa["near_misses"]["n"] == len(near) > 0
    tw = report["twins"]
    # drops ring, their twins do not: ranked right; a silent mislocalization sounds exactly like its twin: a tie
    assert tw["pairs"] == len(loud) + len(quiet) and tw["correct"] == len(loud) and tw["ties"] == len(quiet)
    assert tw["excluded"]["injected_succeeded"] == len(near)
    f = report["faults"]["per_fault"]
    assert f["audio_off"]["delta_f1"] < 0 and f["depth_off"]["delta_f1"] == 0 and f["occlude"]["delta_f1"] == 0
    for g in report["stress"]["groups"]:
        assert sum(b["n"] for b in g["bins"]) == g["n"]
        if g["mode"] == "drop":
            assert g["param"] == "height at which the grip fails" and g["unit"] == "cm"
            assert [b["recall"] for b in g["bins"] if b["failed"]] and all(
                b["recall"] == 1.0 for b in g["bins"] if b["failed"]
            )
    ref = report["references"]["always-failure"]["metrics"]["overall"]
    assert ref["confusion"][0][0] == 0 and ref["confusion"][1][0] == 0  # says failure to everything


def test_same_data_same_report(fake_data, report_ae):
    again = evaluate("audio-energy", fake_data, FAST)
    strip = lambda r: {k: v for k, v in r.items() if k not in TIMING_KEYS and k != "episodes"}  # noqa: E731
    assert strip(again) == strip(report_ae[0])
    for a, b in zip(again["episodes"], report_ae[0]["episodes"], strict=True):
        assert {k: v for k, v in a.items() if not k.endswith("_s")} == {
            k: v for k, v in b.items() if not k.endswith("_s")
        }


class Bad:
    """Misbehaves on its third call (the third bag, with one call per episode): raises, returns NaN or a string."""

    def __init__(self, how):
        self.how, self.name, self.calls = how, f"bad-{how}", 0

    def predict(self, obs):
        self.calls += 1
        if self.calls == 3:
            if self.how == "raise":
                raise RuntimeError("model exploded")
            return float("nan") if self.how == "nan" else "failure"
        return 0.3


@pytest.mark.parametrize(
    "how, message",
    [("raise", "raised RuntimeError: model exploded"), ("nan", "returned nan"), ("type", "returned str 'failure'")],
)
def test_bad_detector_output_names_the_episode_and_the_report_is_still_written(fake_data, tmp_path, how, message):
    errors = []
    report = evaluate(Bad(how), fake_data, EvalConfig(online_steps=0, faults="none"), on_error=errors.append)
    assert [f["episode"] for f in report["failed"]] == ["place/3"]
    assert report["failed"][0]["error"].startswith(f"episode place/3: bad-{how}.predict ")
    assert message in report["failed"][0]["error"] and errors == [report["failed"][0]["error"]]
    assert "place/3" not in {e["episode"] for e in report["episodes"]}
    assert report["counts"]["scored"] == report["data"]["episodes_indexed"] - 1
    # the report without its plots (the plots leave the failed episode out, as the sections do; they are drawn by
    # test_report_has_every_section_and_plot and test_real_data_skips_delay_with_the_reason)
    written = write_report(report, tmp_path / "out", plots=False)
    assert set(written) == {"json", "md"}
    md = written["md"].read_text()
    assert "## Failed episodes" in md and "| place/3 | detector |" in md and report["metrics"] is not None


def test_real_data_skips_delay_with_the_reason(real_data, tmp_path):
    report = evaluate("always-failure", real_data, EvalConfig(online_steps=2, samplings=1, faults="audio_off"))
    assert (
        not report["delay"]["available"] and "no" in report["delay"]["reason"] and "onset" in report["delay"]["reason"]
    )
    assert not report["stress"]["available"] and not report["twins"]["available"]
    assert not report["failure_types"]["available"]
    # pour/12 has no WAV: always-failure scores it, audio-energy (a reference here) cannot and says so
    assert report["counts"]["scored"] == 6
    assert [f["episode"] for f in report["references"]["audio-energy"]["failed"]] == ["pour/12"]
    md = write_report(report, tmp_path / "out")["md"].read_text()
    assert "## Detection delay\n\nNot available: none of the" in md


def test_generated_like_fixture_without_injections(datasets):
    report = evaluate("audio-energy", datasets.generated().root, EvalConfig(online_steps=2, samplings=1, faults="none"))
    assert report["delay"]["available"] and not report["stress"]["available"]
    assert "no episode records an injected failure" in report["stress"]["reason"]
    assert "--faults none" in report["faults"]["reason"]


# ---- generate cache and CLI --------------------------------------------------------------------


def test_generate_cache_reuses_the_data_and_gives_the_same_report(tmp_path):
    from fino_sim.eval.cache import dataset_for, parse_generate_spec

    spec = "task=place,n=4,modes=drop,severity=0.5:1,robot=Panda,size=32,twins,workers=1"
    assert parse_generate_spec(spec) == {
        "tasks": "place",
        "n": 4,
        "modes": "drop",
        "severity": "0.5:1",
        "robot": "Panda",
        "size": 32,
        "twins": True,
        "workers": 1,
    }
    assert parse_generate_spec("task=place,push,n=2")["tasks"] == "place,push"
    root, first = dataset_for(spec, cache=tmp_path, episode_fn=fake_episode)
    assert first["generated"] == first["complete"] > 0
    r1 = evaluate("audio-energy", root, FAST)
    root2, second = dataset_for(spec, cache=tmp_path, episode_fn=fake_episode)
    assert root2 == root and second["generated"] == 0
    r2 = evaluate("audio-energy", root2, FAST)
    assert r1["metrics"] == r2["metrics"] and r1["data"]["digest"] == r2["data"]["digest"]
    other, _ = dataset_for(spec.replace("n=4", "n=3"), cache=tmp_path, episode_fn=fake_episode)
    assert other != root
    with pytest.raises(ValueError, match="unknown key 'colour'"):
        parse_generate_spec("task=place,colour=red")


def test_cli_eval_writes_the_report_and_exits_1_on_a_failed_episode(fake_data, tmp_path, capsys, monkeypatch):
    """The command's report and exit status; its plots are asked for, not drawn (the report tests draw them)."""
    import fino_sim.eval.report as report_module
    from fino_sim.cli import main

    drawn = []
    monkeypatch.setattr(report_module, "write_plots", lambda report, out: drawn.append(out) or {})
    rc = main(
        [
            "eval",
            "--detector",
            "always-failure",
            "--data",
            str(fake_data),
            "--out",
            str(tmp_path / "a"),
            "--online-steps",
            "2",
            "--samplings",
            "1",
            "--no-progress",
        ]
    )
    out = capsys.readouterr()
    assert rc == 0 and "always-failure: weighted F1" in out.out
    assert (tmp_path / "a" / "report.md").exists() and drawn == [tmp_path / "a"]
    monkeypatch.syspath_prepend(str(Path(__file__).parent))
    rc = main(
        [
            "eval",
            "--detector",
            "test_eval:Flaky",
            "--data",
            str(fake_data),
            "--out",
            str(tmp_path / "b"),
            "--online-steps",
            "0",
            "--faults",
            "none",
            "--no-progress",
        ]
    )
    out = capsys.readouterr()
    assert rc == 1 and "episode failed: episode place/" in out.err and "raised ZeroDivisionError" in out.err
    assert json.loads((tmp_path / "b" / "report.json").read_text())["failed"] and drawn[1:] == [tmp_path / "b"]
    rc = main(["eval", "--detector", "always-failure", "--data", str(tmp_path / "nope"), "--out", str(tmp_path / "c")])
    assert rc == 2 and "no such dataset folder" in capsys.readouterr().err


class Flaky:
    """Raises on the second episode it is given."""

    def __init__(self):
        self.calls = 0

    def predict(self, obs):
        self.calls += 1
        if self.calls == 2:
            return 1 / 0
        return 0.2


def test_readme_example_detector_runs(fake_data):
    """The README's user-detector example, as written there, scores through the bench."""
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    start = readme.index("## Evaluate a detector")
    block = readme[start:].split("```python\n", 1)[1].split("```", 1)[0]
    namespace: dict = {}
    exec(compile(block, "README example", "exec"), namespace)
    report = evaluate(
        namespace["LoudestSecond"](),
        fake_data,
        EvalConfig(online_steps=2, samplings=1, faults="none", references=False),
    )
    assert report["counts"]["scored"] == report["data"]["episodes_indexed"] and not report["failed"]


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))
