"""The reference detectors' expected behaviour (fino_sim.eval.reference.EXPECTED) on generated episodes.

Two tiny Panda datasets, generated headless at 32x32 and 5 fps (the audio is what matters here): place
drops and push mislocalizations with their clean twins, all at severity 1.0. They are the episodes that
tests/test_testing.py checks the reference detectors on, in the session's episode cache (tests/conftest.py
runs this module after that one, so they are read, not generated again, in a full run).
"""
from __future__ import annotations

import operator

import pytest

from fino_sim.eval import EvalConfig, evaluate
from fino_sim.eval.reference import EXPECTED

pytestmark = [pytest.mark.sim, pytest.mark.slow]

N = 6
_OPS = {">=": operator.ge, "<=": operator.le}


def _generate(cache, task, mode):
    from fino_sim.testing import EpisodeSet, cached_dataset

    folder, _ = cached_dataset(EpisodeSet(task, mode, N, severity=1.0, robot="Panda", size=32, fps=5, seed=0,
                                          twins=True, workers=1), cache)
    return folder


@pytest.fixture(scope="module")
def datasets(shared_episode_cache):
    return {"place": _generate(shared_episode_cache, "place", "drop"),
            "push": _generate(shared_episode_cache, "push", "mislocalize")}


def _measure(report: dict, mode, metric: str) -> float:
    eps = report["episodes"]
    if metric == "recall":
        group = [e for e in eps if e["label"] == 1 and e["injection"] and e["injection"]["mode"] == mode]
    else:
        group = [e for e in eps if e["label"] == 0]
    assert group, (mode, metric)
    return sum(e["score"] >= 0.5 for e in group) / len(group)


@pytest.fixture(scope="module")
def reports(datasets):
    cfg = EvalConfig(online_steps=0, faults="none", references=False)
    return {(name, task): evaluate(name, root, cfg) for name in ("always-failure", "audio-energy")
            for task, root in datasets.items()}


@pytest.mark.parametrize("expected", EXPECTED, ids=lambda e: f"{e[0]}-{e[1]}-{e[2]}-{e[3]}")
def test_reference_detector_meets_its_expectation(reports, expected):
    name, task, mode, metric, bound, value = expected
    got = _measure(reports[(name, task)], mode, metric)
    assert _OPS[bound](got, value), f"{name} on {task}/{mode}: {metric} {got:.2f}, expected {bound} {value}"


def test_audio_energy_cannot_tell_a_push_mislocalization_from_its_clean_twin(reports):
    """The push's own scrape is the loud part of a push, in the failure and in its twin alike."""
    report = reports[("audio-energy", "push")]
    recall = _measure(report, "mislocalize", "recall")
    false_alarms = _measure(report, None, "false_alarm_rate")
    assert abs(recall - false_alarms) <= 0.34, (recall, false_alarms)
    drops = reports[("audio-energy", "place")]
    assert _measure(drops, "drop", "recall") >= recall + 0.3


def test_cli_generate_then_cached(tmp_path, capsys):
    """--generate through the real simulator; the second run generates nothing and reports the same numbers."""
    import json

    from fino_sim.cli import main
    from fino_sim.eval.bench import TIMING_KEYS

    spec = "task=place,n=2,modes=drop,severity=1,failure_rate=1,robot=Panda,size=32,fps=5,workers=1"
    reports = []
    for run in ("a", "b"):
        rc = main(["eval", "--detector", "audio-energy", "--generate", spec, "--cache", str(tmp_path / "cache"),
                   "--out", str(tmp_path / run), "--online-steps", "2", "--samplings", "1", "--no-progress"])
        out = capsys.readouterr().out
        assert rc == 0, out
        assert ("2 generated now" if run == "a" else "0 generated now") in out
        reports.append(json.loads((tmp_path / run / "report.json").read_text()))

    def strip(r):
        return {k: v for k, v in r.items() if k not in TIMING_KEYS and k != "episodes"}

    assert strip(reports[0]) == strip(reports[1]) and reports[0]["counts"]["scored"] == 2
