"""The acoustic energy budget, the effective masses behind impacts and voices, robot-contact checks."""
from __future__ import annotations

import fino_sim  # noqa: F401  (sets MUJOCO_GL before mujoco loads)

# isort: split
import dataclasses

import mujoco
import numpy as np
import pytest
from test_audio import FS, box_scene, drop_episode, robot_log, run

from fino_sim.data.stats import _audio_flags
from fino_sim.sensors.contacts import ContactLogger, RobotContactLog
from fino_sim.sensors.stream import RADIATION_EFFICIENCY, radiated_energy, synthesize
from fino_sim.validate import check_acceptance, contact_report, robot_contact_violations, summarize


@pytest.mark.sim
def test_dissipated_energy_of_a_drop_is_the_potential_energy_lost():
    for h in (0.05, 0.15):
        m, d = box_scene(h, (5.0, -4.0), mass=0.2)
        logger = ContactLogger(m, {0: "table", 1: "wood"}, rng=np.random.default_rng(0))
        run(m, d, logger, 1.5)
        assert np.linalg.norm(d.qvel) < 0.05                     # at rest
        lost = 0.2 * 9.81 * h                                      # fallen h onto its face, at rest
        assert logger.to_arrays().dissipated_energy == pytest.approx(lost, rel=0.2), h


@pytest.mark.sim
def test_free_body_impulse_uses_its_current_mass_not_the_compiled_one():
    m, d = box_scene(0.15, mass=0.2)
    m.body_mass[1] = 0.8                                           # drawn per episode, no recompile
    m.body_inertia[1] *= 4
    logger = ContactLogger(m, {0: "table", 1: "wood"}, rng=np.random.default_rng(0))
    run(m, d, logger, 0.5)
    log = logger.to_arrays()
    i = int(np.argmin(log.impact_time))
    assert log.impact_mass[i] == pytest.approx(0.8)
    assert log.body_mass[1] == pytest.approx(0.8) and np.isinf(log.body_mass[0])


@pytest.mark.sim
def test_a_links_voice_divides_by_the_effective_mass_the_impulse_used():
    # a light link at the end of a heavy hinged arm: its effective mass is the arm's, not its own 10 g
    xml = """<mujoco><option timestep="0.002"/><worldbody><geom type="plane" size="1 1 .1"/>
      <body name="arm" pos="0 0 0.3"><joint type="hinge" axis="0 1 0"/>
        <geom type="capsule" fromto="0 0 0 0.22 0 0" size="0.02" mass="3"/>
        <body name="tip" pos="0.3 0 0"><geom type="sphere" size="0.03" mass="0.01"/></body></body>
      </worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    tip = m.body("tip").id
    logger = ContactLogger(m, {0: "table", tip: "robot"}, rng=np.random.default_rng(0))
    run(m, d, logger, 1.0)
    log = logger.to_arrays()
    assert log.n_impacts >= 1
    i = int(np.argmin(log.impact_time))
    # velocity change of the tip's voice: J / m <= (1 + e) v_n, as for any body
    assert log.impact_impulse[i] / log.body_mass[tip] <= 2.0 * log.impact_speed[i] + 1e-9
    assert log.body_mass[tip] > 0.1


@pytest.mark.sim
def test_drop_stays_within_the_budget_and_silence_without_dissipation_breaks_it():
    _, _, info, _, log = drop_episode(0, height=0.15)
    assert 0 < info["radiated_energy_j"] < info["energy_budget_j"]
    assert info["energy_budget_j"] == pytest.approx(RADIATION_EFFICIENCY * info["dissipated_energy_j"])
    assert not info["over_budget"]
    # the same impacts with the dissipated energy forgotten: sound from nothing
    fake = dataclasses.replace(log, dissipated_energy=0.0)
    _, _, info2 = synthesize(fake, robot_log(0.8, 0), 0.8, np.random.default_rng(0), return_info=True)
    assert info2["over_budget"] and info2["radiated_energy_j"] > 0


def test_radiated_energy_is_the_free_field_integral():
    # 1 Pa RMS for 1 s at 1 m: 4 pi / 413 J
    x = np.sqrt(2) * np.sin(2 * np.pi * 1000 * np.arange(FS) / FS)
    assert radiated_energy(float(x @ x), FS, 1.0) == pytest.approx(4 * np.pi / 413.0, rel=1e-3)


@pytest.mark.sim
def test_robot_contact_log_integrates_normal_force():
    # a 1 kg "link" resting on the table for 1 s: ∫ F_n dt = m g * 1 s
    xml = """<mujoco><option timestep="0.002" cone="elliptic"/><worldbody><geom type="plane" size="1 1 .1"/>
      <body name="link" pos="0 0 0.02"><freejoint/><geom type="box" size="0.02 0.02 0.02" mass="1"/></body>
      </worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    log = RobotContactLog(m, [1])
    for _ in range(250):                     # settle 0.5 s
        mujoco.mj_step(m, d)
    log.reset()
    for _ in range(500):
        mujoco.mj_step(m, d)
        log.record(d)
    (e,) = log.entries()
    assert (e["link"], e["body"]) == ("link", "world") and e["substeps"] == 500
    assert e["impulse_ns"] == pytest.approx(9.81, rel=0.02)


def test_robot_contact_violations_rules():
    entries = [
        {"link": "gripper0_right_leftfinger", "body": "table", "impulse_ns": 0.5, "first_s": 1.0},
        {"link": "gripper0_right_leftfinger", "body": "pick", "impulse_ns": 3.0, "first_s": 1.0},
        {"link": "robot0_right_wrist", "body": "table", "impulse_ns": 10.0, "first_s": 2.0},
        {"link": "robot0_right_wrist", "body": "table", "impulse_ns": 1e-4, "first_s": 2.0},   # a graze
        {"link": "robot0_link7", "body": "bin", "impulse_ns": 0.2, "first_s": 3.0},
    ]
    bad = robot_contact_violations("put_in", entries)
    assert [(e["link"], e["body"]) for e in bad] == [("robot0_right_wrist", "table"), ("robot0_link7", "bin")]
    assert robot_contact_violations("pour", [{"link": "gripper0_right_rightfinger", "body": "bead7",
                                              "impulse_ns": 0.01, "first_s": 5.0}]) == []
    assert robot_contact_violations("place", None) is None


def _record(seed, contacts):
    return {"task": "pour", "mode": None, "severity": None, "seed": seed, "robot": "Baxter", "label": 0,
            "failure_types": [], "onset": None, "near_miss": False, "invalid": False, "invalid_reason": None,
            "robot_contacts": contacts, "build_s": 0.0, "wall_s": 1.0}


def test_validate_reports_and_fails_clean_contact_violations():
    wrist = {"link": "robot0_right_wrist", "body": "table", "impulse_ns": 10.0, "first_s": 2.0}
    rows = [summarize("pour", None, None, [_record(0, []), _record(1, [wrist])])]
    assert any("robot-contact violations" in v for v in check_acceptance(rows))
    (line,) = contact_report(rows)
    assert "1 of 2 episodes" in line and "seed 1 robot0_right_wrist -> table" in line
    clean = [summarize("pour", None, None, [_record(0, []), _record(1, [])])]
    assert not any("robot-contact" in v for v in check_acceptance(clean))
    old = [summarize("pour", None, None, [{k: v for k, v in _record(0, []).items() if k != "robot_contacts"}])]
    assert contact_report(old) == ["robot contacts, pour clean: not logged in these records"]


def test_stats_counts_clipped_and_over_budget_per_intent():
    def meta(intent, clipped, over):
        return {"intent": intent, "randomization": {"audio": {"clipped_samples": clipped, "over_budget": over}}}

    metas = [meta(None, 0, False), meta(None, 3, False), meta("collision", 40, True), meta("collision", 0, True),
             {"intent": "drop", "randomization": {"audio": {"clipped_samples": 0}}}, {"intent": "drop"}]
    flags = _audio_flags(metas)
    assert flags["none"] == {"n": 2, "clipped": 1, "over_budget": 0, "budget_logged": 2}
    assert flags["collision"] == {"n": 2, "clipped": 1, "over_budget": 2, "budget_logged": 2}
    assert flags["drop"] == {"n": 1, "clipped": 0, "over_budget": 0, "budget_logged": 0}


@pytest.mark.sim
def test_clean_panda_place_has_no_robot_contact_violation():
    from fino_sim import run_episode

    ep = run_episode("place", 1, None, robot="Panda", render=False, audio=False)
    assert any(e["body"] == "pick" and "finger" in e["link"] for e in ep.robot_contacts), ep.robot_contacts
    assert robot_contact_violations("place", ep.robot_contacts) == []


@pytest.mark.sim
def test_clean_baxter_pour_keeps_the_arm_off_the_table():
    """The side grip pitched down (``envs.pour.SIDE_PITCH_DEG``) lifts Baxter's wrist and forearm off
    the table; level, both lay on it from the approach on (9-10 N s on the wrist, every seed)."""
    from fino_sim import run_episode

    ep = run_episode("pour", 0, None, robot="Baxter", render=False, audio=False)
    assert ep.label == 0, ep.failure_types
    assert any(e["body"] == "src" and "finger" in e["link"] for e in ep.robot_contacts), ep.robot_contacts
    assert robot_contact_violations("pour", ep.robot_contacts) == []


def test_check_audio_reports_clean_robot_contact_violations():
    import importlib.util
    import pathlib

    path = pathlib.Path(__file__).resolve().parents[1] / "bench" / "check_audio.py"
    spec = importlib.util.spec_from_file_location("check_audio", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)

    def rec(task, mode, seed, viol):
        return {"task": task, "mode": mode, "seed": seed, "robot": "Baxter", "label": 0, "failure_types": [],
                "invalid": False, "n_impacts": 5, "peak_dbfs": -20.0, "clipped_samples": 0, "clip_fraction": 0.0,
                "loudest_300ms_dbfs": -30.0, "loudest_at_s": 1.0, "radiated_energy_j": 1e-7,
                "dissipated_energy_j": 0.1, "over_budget": False, "robot_contact_violations": viol}

    hit = [{"link": "robot0_right_wrist", "body": "table", "impulse_ns": 9.0, "first_s": 2.0, "last_s": 5.0}]
    records = [rec("place", "none", 0, []), rec("place", "drop", 0, None),
               rec("pour", "none", 0, []), rec("pour", "none", 1, hit)]
    out = mod.format_pairs(records)
    assert "ok Baxter place/none: robot-contact violations in 0 of 1 clean episodes" in out
    assert "FAIL Baxter pour/none: robot-contact violations in 1 of 2 clean episodes (seeds [1]: " \
           "robot0_right_wrist->table)" in out
    old = dict(records[2])
    del old["robot_contact_violations"]
    assert "Baxter pour/none: robot contacts not logged" in mod.format_pairs([records[0], old])
