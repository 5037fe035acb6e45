"""Domains (fino_sim.domains): presets, user files, their errors, and every entry point that takes one.

Episodes here are short (a few control steps of a Panda env at 32x32, or physics only): what is checked is
that the domain reaches the episode, is recorded, and gives the same episode for the same seed. That the
``failure`` preset is the generator before domains bit for bit over whole episodes of all five tasks is
``bench/episode_digest.py``'s comparison (runs/domains/).
"""
from __future__ import annotations

import json
import wave
from dataclasses import fields

import numpy as np
import pytest

from fino_sim.domains import (
    FAILURE,
    OUTSIDE_RANDOMIZED,
    PRESETS,
    RANDOMIZED,
    SHIFTED,
    Domain,
    DomainError,
    disjoint,
    draw_episode,
    field_names,
    load_domain,
)
from fino_sim.domains.domain import field_kind

ACOUSTIC = {"mic_gain_db", "rt60_s", "drr_db", "mic_distance_m", "room_noise_dbfs", "fan_noise_dbfs", "hum_dbfs",
            "self_noise_dbfs", "ventilation_dbfs", "babble_dbfs", "background_dbfs"}


# ----------------------------------------------------------------------------- presets
def test_failure_is_the_default_domain_and_todays_audio_ranges():
    from fino_sim.sensors.audio import AudioConfig

    assert load_domain(None) is FAILURE and load_domain("failure") is FAILURE
    assert FAILURE == Domain()
    cfg = AudioConfig()
    assert (FAILURE.mic_gain_db, FAILURE.rt60_s, FAILURE.drr_db, FAILURE.mic_distance_m) == (
        cfg.gain_db_range, cfg.rt60_range_s, cfg.drr_db_range, cfg.mic_distance_range_m)
    assert (FAILURE.room_noise_dbfs, FAILURE.fan_noise_dbfs, FAILURE.hum_dbfs, FAILURE.self_noise_dbfs) == (
        cfg.room_noise_dbfs_range, cfg.fan_noise_dbfs_range, cfg.hum_dbfs_range, cfg.self_noise_dbfs_range)
    assert FAILURE.ventilation_dbfs is None and FAILURE.babble_dbfs is None and FAILURE.background_dir is None
    assert FAILURE.table_texture == ("none",) and FAILURE.robot_rgb is None and FAILURE.shadows == (False,)


def test_shifted_is_disjoint_from_failure_on_every_field():
    # background_dir is the user's folder (None in every preset), not a range
    same = [f for f in field_names() if f not in ("name", "background_dir")
            and not disjoint(f, getattr(SHIFTED, f), getattr(FAILURE, f))]
    assert same == []


def test_shifted_lies_outside_randomized_on_a_visual_and_an_acoustic_axis():
    assert OUTSIDE_RANDOMIZED["visual"] and OUTSIDE_RANDOMIZED["acoustic"]
    assert set(OUTSIDE_RANDOMIZED["acoustic"]) <= ACOUSTIC
    assert not set(OUTSIDE_RANDOMIZED["visual"]) & ACOUSTIC
    for axes in OUTSIDE_RANDOMIZED.values():
        for f in axes:
            assert disjoint(f, getattr(SHIFTED, f), getattr(RANDOMIZED, f)), f
    # and randomized covers failure where it widens a range of today's
    for f in ("table_tint", "light_scale", "mic_gain_db", "rt60_s", "room_noise_dbfs"):
        lo, hi = getattr(RANDOMIZED, f)
        assert lo <= getattr(FAILURE, f)[0] and getattr(FAILURE, f)[1] <= hi, f


def test_draws_are_the_same_sequence_for_every_domain():
    """The domain stage consumes the same draws whatever the domain: a preset's draws never shift another's."""
    states = []
    for d in PRESETS.values():
        rng = np.random.default_rng(5)
        out = draw_episode(d, rng)
        states.append(rng.bit_generator.state["state"]["state"])
        json.dumps(out)                                   # JSON-ready, as the meta records it
    assert len(set(states)) == 1
    f = draw_episode(FAILURE, np.random.default_rng(5))
    assert (f["object_mass_scale"], f["expert_speed_scale"], f["camera_fov_scale"], f["exposure_ev"]) == (1, 1, 1, 0)
    assert f["camera_pos_sigma_m"] == 0.01 and f["camera_rot_sigma_deg"] == 1.0 and f["depth_sigma_px"] == 0.07


# ----------------------------------------------------------------------------- user files and errors
def test_user_toml_and_json_start_from_a_preset(tmp_path):
    t = tmp_path / "lab.toml"
    t.write_text('base = "randomized"\nrt60_s = [0.3, 0.4]\nrobot_rgb = [[0.1, 0.1, 0.1], [0.2, 0.2, 0.2]]\n'
                 'table_texture = ["wood"]\nbabble_dbfs = "off"\n')
    d = load_domain(str(t))
    assert d.name == "lab" and d.rt60_s == (0.3, 0.4) and d.table_texture == ("wood",) and d.babble_dbfs is None
    assert d.robot_rgb == ((0.1, 0.1, 0.1), (0.2, 0.2, 0.2)) and d.light_count == RANDOMIZED.light_count
    j = tmp_path / "lab.json"
    j.write_text(json.dumps({"base": "failure", "name": "quiet", "mic_gain_db": [-6, -5]}))
    d = load_domain(j)
    assert d.name == "quiet" and d.mic_gain_db == (-6.0, -5.0) and d.replace(mic_gain_db=FAILURE.mic_gain_db,
                                                                           name="failure") == FAILURE
    assert Domain.from_dict(d.to_dict()) == d        # what dataset.json records reads back as the same domain


@pytest.mark.parametrize("text, words", [
    ('base = "randomized"\nrt60_s = [0.7, 0.3]\n', ["bad.toml", "rt60_s", "lo <= hi"]),
    ('base = "randomized"\nrt60_s = [0.1, 9.0]\n', ["bad.toml", "rt60_s", "[0.05, 3]"]),
    ('base = "randomized"\ntable_texture = ["marble"]\n', ["bad.toml", "table_texture", "'marble'", "'wood'"]),
    ('base = "randomized"\nlight_count = [4]\n', ["bad.toml", "light_count", "valid values: 1, 2, 3"]),
    ('base = "randomized"\nrobot_rgb = [[0.1, 0.1], [0.2, 0.2]]\n', ["bad.toml", "robot_rgb", "[[r, g, b]"]),
    ('base = "randomized"\nrt60 = [0.2, 0.3]\n', ["bad.toml", "unknown field(s) rt60", "rt60_s"]),
    ('rt60_s = [0.2, 0.3]\n', ["bad.toml", "'base'", "failure, randomized, shifted"]),
    ('base = "randomised"\n', ["bad.toml", "'base'", "failure, randomized, shifted"]),
    ('base = "randomized"\nrt60_s = [0.2, \n', ["bad.toml", "not valid TOML"]),
    ('base = "randomized"\nshadows = ["yes"]\n', ["bad.toml", "shadows", "False, True"]),
])
def test_a_bad_preset_file_is_a_clear_error(tmp_path, text, words):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(DomainError) as e:
        load_domain(str(p))
    for w in words:
        assert w in str(e.value), (w, str(e.value))


def test_unknown_domain_names_the_presets(tmp_path):
    with pytest.raises(DomainError, match="valid domains: failure, randomized, shifted"):
        load_domain("wide")
    with pytest.raises(DomainError, match="no such domain file"):
        load_domain(str(tmp_path / "missing.toml"))
    with pytest.raises(DomainError, match="holds no .wav"):
        FAILURE.replace(background_dir=str(tmp_path))


def test_every_field_has_a_kind_and_a_doc():
    for f in fields(Domain):
        if f.name in ("name", "source"):
            continue
        assert field_kind(f.name) in ("range", "optional_range", "choice", "rgb_box", "path")
        assert f.metadata["doc"]


# ----------------------------------------------------------------------------- CLI
def test_cli_parses_domain_and_refuses_a_bad_file(tmp_path, capsys):
    from fino_sim.cli import build_parser, main

    args = build_parser().parse_args(["generate", "--domain", "shifted", "--audio-background", "bg/", "--n", "1"])
    assert args.domain == "shifted" and args.audio_background == "bg/"
    args = build_parser().parse_args(["validate", "--domain", "x.toml", "--seeds", "1"])
    assert args.domain == "x.toml"
    bad = tmp_path / "bad.toml"
    bad.write_text('base = "randomized"\nexposure_ev = [2, 1]\n')
    assert main(["generate", "--domain", str(bad), "--n", "1", "--out", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err
    assert "bad.toml" in err and "exposure_ev" in err
    assert main(["validate", "--domain", "nope", "--seeds", "1", "--task", "place", "--workers", "1"]) == 2
    assert "valid domains: failure, randomized, shifted" in capsys.readouterr().err


# ----------------------------------------------------------------------------- generate
def _fake(task, seed, failure=None, domain=None, **kw):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from fake_producer import fake_episode

    ep = fake_episode(task, seed, failure=failure, **kw)
    ep.randomization = {"domain": {"name": "failure" if domain is None else domain.name}}
    return ep


def test_generate_records_the_domain_and_refuses_to_resume_with_another(tmp_path):
    from fino_sim.data.generate import GenerateConfig, generate

    root = tmp_path / "d"
    base = dict(tasks="place", n=2, out=str(root), workers=1, size=32, fps=2)
    generate(GenerateConfig(**base, domain="shifted"), episode_fn=_fake, progress=False)
    info = json.loads((root / "dataset.json").read_text())
    assert info["config"]["domain"] == SHIFTED.to_dict()
    metas = [json.loads(p.read_text()) for p in sorted((root / "meta").rglob("*.json"))]
    assert metas and all(m["randomization"]["domain"]["name"] == "shifted" for m in metas)
    generate(GenerateConfig(**base, domain="shifted"), episode_fn=_fake, progress=False)   # the same: resumes
    with pytest.raises(ValueError, match="domain \\(existing 'shifted', requested 'randomized'"):
        generate(GenerateConfig(**base, domain="randomized"), episode_fn=_fake, progress=False)


def test_a_dataset_from_before_domains_resumes_as_failure(tmp_path):
    from fino_sim.data.generate import GenerateConfig, generate

    root = tmp_path / "d"
    base = dict(tasks="place", n=1, out=str(root), workers=1, size=32, fps=2)
    generate(GenerateConfig(**base), episode_fn=_fake, progress=False)
    info = json.loads((root / "dataset.json").read_text())
    del info["config"]["domain"]
    (root / "dataset.json").write_text(json.dumps(info))
    generate(GenerateConfig(**base, domain="failure"), episode_fn=_fake, progress=False)
    with pytest.raises(ValueError, match="domain"):
        generate(GenerateConfig(**base, domain="randomized"), episode_fn=_fake, progress=False)


# ----------------------------------------------------------------------------- episodes
def _steps(env, seed: int, n: int = 6, failure=None):
    env.reset(seed=seed, options={"failure": failure})
    out = {"proprio": [], "audio": []}
    for _ in range(n):
        obs, *_ = env.step(env.expert_action())
        out["proprio"].append(obs["proprio"])
        if "audio" in obs:
            out["audio"].append(obs["audio"])
    out["rgb"] = np.stack(env.recorder.rgb) if env.recorder.rgb else None
    out["depth"] = np.stack(env.recorder.depth) if env.recorder.depth else None
    out["proprio"] = np.stack(out["proprio"])
    out["audio"] = np.concatenate(out["audio"]) if out["audio"] else None
    out["meta"] = json.loads(json.dumps(env.randomization))
    return out


def _same(a, b) -> bool:
    return all((a[k] is None and b[k] is None) or np.array_equal(a[k], b[k])
               for k in ("rgb", "depth", "proprio", "audio"))


@pytest.fixture(scope="module")
def wav_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("bg")
    t = np.arange(8000) / 8000.0                          # 1 s at 8 kHz: resampled to 16 kHz
    x = (0.3 * np.sin(2 * np.pi * 220 * t) * 32767).astype(np.int16)
    with wave.open(str(d / "hvac.wav"), "wb") as w:
        w.setnchannels(1), w.setsampwidth(2), w.setframerate(8000), w.writeframes(x.tobytes())
    return d


@pytest.mark.sim
def test_gym_make_same_seed_same_episode_and_draws_in_meta(tmp_path, wav_dir):
    """A user file (randomized + a WAV folder) through gym.make: the same seed gives the same frames, depth,
    proprioception and audio bit for bit, another seed other draws; every draw is in the meta, the recorded
    background with its file and level."""
    import gymnasium as gym

    import fino_sim.envs  # noqa: F401

    f = tmp_path / "lab.toml"
    f.write_text(f'base = "randomized"\nshadows = [true]\ntable_texture = ["wood"]\nobject_texture = ["checker"]\n'
                 f'background_dir = "{wav_dir}"\n')
    env = gym.make("fino_sim/PickPlace-v0", robot="Panda", size=32, domain=str(f), disable_env_checker=True).unwrapped
    assert env.domain.name == "lab" and env.domain.background_dir == str(wav_dir)
    a, b, c = _steps(env, 3), _steps(env, 3), _steps(env, 4)
    assert _same(a, b) and a["meta"] == b["meta"]
    assert not np.array_equal(a["rgb"], c["rgb"]) and a["meta"]["domain"] != c["meta"]["domain"]
    dom = a["meta"]["domain"]
    assert dom["name"] == "lab" and set(dom["draws"]) >= {"table_texture", "robot_rgb", "light_count", "shadows",
                                                           "rgb_read_noise", "babble_dbfs", "expert_speed_scale"}
    assert dom["draws"]["table_texture"] == "wood" and dom["draws"]["shadows"] is True
    assert dom["acoustic_background"]["recording"]["file"] == "hvac.wav"
    assert dom["acoustic_background"]["recording"]["level_dbfs"] == dom["draws"]["background_dbfs"]
    assert "ventilation" in dom["acoustic_background"] and "babble" in dom["acoustic_background"]
    env.close()


@pytest.mark.sim
@pytest.mark.parametrize("name", ["randomized", "shifted"])
def test_run_episode_with_a_preset_physics_only_matches_rendered(name):
    """The domain stage is drawn whether or not the episode renders: a physics-only run of a seed and domain
    draws the same and moves the same as the rendered one."""
    from fino_sim.rollout import make_env

    phys = _steps(make_env("put_on", robot="Panda", render=False, audio=False, domain=name), 2, n=10)
    rend = _steps(make_env("put_on", robot="Panda", size=32, audio=False, domain=name), 2, n=10)
    assert phys["meta"]["domain"]["draws"] == rend["meta"]["domain"]["draws"]
    assert np.array_equal(phys["proprio"], rend["proprio"]) and rend["rgb"] is not None and phys["rgb"] is None
    assert phys["meta"]["domain"]["name"] == name


@pytest.mark.sim
def test_failure_domain_is_the_default_env_and_episode():
    from fino_sim.envs.put_on import PutOnEnv
    from fino_sim.rollout import make_env

    assert make_env("put_on", robot="Panda", size=32, domain="failure") is make_env("put_on", robot="Panda", size=32)
    default = _steps(make_env("put_on", robot="Panda", size=32), 1)
    fresh = PutOnEnv(robot="Panda", size=32, domain=FAILURE)
    assert _same(default, _steps(fresh, 1))
    shifted = _steps(make_env("put_on", robot="Panda", size=32, domain="shifted"), 1)
    assert not np.array_equal(default["rgb"], shifted["rgb"])
    fresh.close()


@pytest.mark.sim
def test_run_episode_and_validate_job_take_a_domain(tmp_path):
    from fino_sim import run_episode
    from fino_sim import validate as v

    f = tmp_path / "slow.json"
    f.write_text(json.dumps({"base": "shifted", "name": "slow", "expert_speed_scale": [0.8, 0.8]}))
    jobs = v.plan_jobs(["push"], 1, "Panda", [1.0], domain=str(f))
    assert all(j[5].startswith("slow-") and j[6]["expert_speed_scale"] == [0.8, 0.8] for j in jobs)
    assert v.plan_jobs(["push"], 1, "Panda", [1.0], domain="failure") == v.plan_jobs(["push"], 1, "Panda", [1.0])
    record = v.run_job(jobs[0])
    assert record["domain"] == jobs[0][5] and record["label"] in (0, 1) and v.job_key(record) == v.job_key(jobs[0])
    ep = run_episode("push", 0, robot="Panda", render=False, audio=False, domain=str(f))
    assert ep.config["domain"] == "slow" and ep.randomization["domain"]["draws"]["expert_speed_scale"] == 0.8
    assert ep.label == record["label"] and ep.failure_types == record["failure_types"]


# ----------------------------------------------------------------------------- effects, without MuJoCo
def test_background_sources_are_block_invariant_at_their_level(wav_dir):
    """The stream asks a source for frames in blocks of any length: the samples must not depend on them.
    Levels are RMS dBFS within 1.5 dB (set by a constant measured on another seed)."""
    from fino_sim.sensors.audio import Babble, Recording, Ventilation

    for make in (lambda: Ventilation(np.random.default_rng(1), -50.0, 16000),
                 lambda: Babble(np.random.default_rng(1), -50.0, 16000),
                 lambda: Recording(str(wav_dir), 0.0, 0.25, -50.0, 16000)):
        a, b = make(), make()
        whole = a(0, 48000)
        parts = np.concatenate([b(0, 80), b(80, 12000), b(12080, 35920)])
        assert np.array_equal(whole, parts)
        rms_db = 20 * np.log10(np.sqrt(np.mean(whole[8000:] ** 2)))
        assert abs(rms_db + 50.0) < 1.5, rms_db
        with pytest.raises(ValueError, match="in order"):
            a(0, 10)
    rec = Recording(str(wav_dir), 0.0, 0.0, -50.0, 16000)
    assert rec.file.name == "hvac.wav" and len(rec.x) == 16000        # 1 s at 8 kHz resampled to 16 kHz


def test_rgb_effects_identity_and_noise():
    from fino_sim.envs.base import kelvin_rgb
    from fino_sim.sensors.camera import RGBEffects

    img = np.full((16, 16, 3), 100, np.uint8)
    assert RGBEffects().apply(img, np.random.default_rng(0)) is img
    brighter = RGBEffects(exposure_ev=1.0).apply(img, np.random.default_rng(0))
    assert (brighter == 200).all()
    noisy = RGBEffects(read=3.0, shot=0.001).apply(img, np.random.default_rng(0))
    assert 1.0 < noisy.astype(float).std() < 10.0 and abs(noisy.astype(float).mean() - 100) < 2
    assert np.array_equal(noisy, RGBEffects(read=3.0, shot=0.001).apply(img, np.random.default_rng(0)))
    assert np.array_equal(kelvin_rgb(6500.0), np.ones(3))
    warm, cold = kelvin_rgb(3500.0), kelvin_rgb(9000.0)
    assert warm[0] >= warm[1] > warm[2] and cold[2] >= cold[1] > cold[0]


def test_an_unreadable_background_wav_names_the_file_and_the_option(tmp_path):
    from fino_sim.sensors.audio import load_wav

    bad = tmp_path / "hum.wav"
    bad.write_bytes(b"not a wav")
    with pytest.raises(ValueError, match=r"--audio-background.*hum\.wav is not a readable WAV"):
        load_wav(bad, 16000)
