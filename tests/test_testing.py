"""fino_sim.testing (assert_detects, assert_no_false_alarms) and the pytest plugin (fino_sim_pytest).

Fast tests run the checks on episodes of the fake producer (``fake_producer.fake_episode``: an injection at
severity >= 0.4 fails, below it is a near miss) put in place of the simulator, with a detector that says
failure on even simulator seeds, so every count can be recomputed from the episodes' truths. The sim tests
generate tiny Panda datasets (32x32, 5 fps, severity 1.0) through MuJoCo and check the reference detectors,
a trained small FINO-Net, the cache and the plugin's fixture from a test file outside the repository.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import types
from pathlib import Path

import pytest
from fake_producer import fake_episode

import fino_sim
from fino_sim.data import generate as gen
from fino_sim.data.episodes import load_episode
from fino_sim.testing import (
    DetectionAssertionError,
    EpisodeSet,
    assert_detects,
    assert_no_false_alarms,
    cached_dataset,
    episodes,
)

FAST = dict(size=32, fps=10)       # the fake producer's frames
SIM = dict(size=32, fps=5)         # the sim tests' episodes: the audio is what the reference detectors hear


class EvenSeed:
    """Says failure (0.9) on episodes whose simulator seed is even, 0.2 otherwise.

    The fake producer writes ``seed % 200`` into the blue channel of the bottom-right pixel of every frame.
    """

    name = "even-seed"

    def predict(self, obs) -> float:
        return 0.9 if int(obs.rgb[0, -1, -1, 2]) % 2 == 0 else 0.2


def _stub_plot_audio(audio, sample_rate, events, path, title=None, onset=None):
    """Stands for fino_sim.sensors.audio_plot.plot_audio (a matplotlib figure, about a second each): a stub PNG."""
    Path(path).write_bytes(b"png")
    return Path(path)


@pytest.fixture
def fake_sim(monkeypatch):
    """The fake producer in place of the simulator; ``calls`` counts the episodes it made.

    A failed check draws a GIF of each episode it names; the GIFs are real, their audio plots are stubs (the real
    plot is drawn by tests/test_cli.py's ``show`` test).
    """
    calls = []

    def counted(task, seed, **kwargs):
        calls.append((task, seed))
        return fake_episode(task, seed, **kwargs)

    monkeypatch.setattr(gen, "_default_episode_fn", lambda: counted)
    stub = types.ModuleType("fino_sim.sensors.audio_plot")
    stub.plot_audio = _stub_plot_audio
    monkeypatch.setitem(sys.modules, "fino_sim.sensors.audio_plot", stub)
    return calls


def _truths(result):
    return {e.bag: load_episode(result.dataset, e.task, e.bag)[1] for e in result.episodes}


def test_assert_detects_counts_failures_only_and_names_each_miss(fake_sim, tmp_path):
    kw = dict(severity="0.2:0.7", seed=2, cache=tmp_path, **FAST)
    with pytest.raises(DetectionAssertionError) as err:
        assert_detects(EvenSeed(), "place", "drop", 6, 1.0, max_false_alarms=0.0, **kw)
    result, message = err.value.result, str(err.value)
    truths = _truths(result)
    injected = [b for b, t in truths.items() if t.injection is not None]
    failed = [b for b in injected if truths[b].label == 1]
    near = [b for b in injected if truths[b].label == 0]
    twins = [b for b, t in truths.items() if t.injection is None and t.label == 0]
    missed = [b for b in failed if truths[b].seed % 2 == 1]
    alarms = [b for b in twins if truths[b].seed % 2 == 0]
    assert len(injected) == 6 and len(twins) == 6 and near and missed and len(missed) < len(failed) and alarms
    assert [e.bag for e in result.failures] == failed and [e.bag for e in result.near_misses] == near
    assert [e.bag for e in result.missed] == missed and [e.bag for e in result.false_alarms] == alarms
    assert result.recall == pytest.approx(1 - len(missed) / len(failed))
    assert result.false_alarm_rate == pytest.approx(len(alarms) / len(twins))
    assert f"detected {len(failed) - len(missed)} of {len(failed)} place/drop failures" in message
    assert f"false-alarm rate {len(alarms) / len(twins):.2f} > max_false_alarms 0.00" in message
    lines = message.splitlines()
    for bag in missed + alarms:
        t = truths[bag]
        line = next(x for x in lines if x.strip().startswith(f"place/{bag} "))
        assert f"seed {t.seed}" in line and f"score {0.2 if bag in missed else 0.9:.3f}" in line
        if bag in missed:
            assert f"onset {t.onset:.2f} s" in line
        gif = Path(line.split("gif ")[1])
        assert gif.is_file() and gif.stat().st_size > 0 and gif.name == f"place_{bag}.gif"
    near_block = lines[lines.index(next(x for x in lines if x.startswith("near misses"))) + 1:]
    for bag in near:                               # listed as near misses, without a GIF, never as a miss
        line = next(x for x in near_block if x.strip().startswith(f"place/{bag} "))
        assert "no failure" in line and "gif" not in line
    missed_block = lines[1:lines.index("false alarms on clean twins:")]
    assert not any(x.strip().startswith(tuple(f"place/{b} " for b in near)) for x in missed_block)


def test_assert_detects_passes_at_the_measured_recall_and_fails_above_it(fake_sim, tmp_path):
    kw = dict(severity="0.2:0.7", seed=2, cache=tmp_path, **FAST)
    with pytest.raises(DetectionAssertionError) as err:
        assert_detects(EvenSeed(), "place", "drop", 6, 1.0, **kw)
    recall = err.value.result.recall
    result = assert_detects(EvenSeed(), "place", "drop", 6, recall, **kw)
    assert result.passed and result.recall == recall and result.false_alarm_rate is None
    assert not result.successes            # no max_false_alarms: no twins generated
    assert all(e.gif is None for e in result.episodes)          # a passing check draws nothing


def test_all_near_misses_is_a_failed_check_not_a_pass(fake_sim, tmp_path):
    with pytest.raises(DetectionAssertionError, match=r"none of the 3 place/drop injections made its episode fail"):
        assert_detects("always-failure", "place", "drop", 3, 0.0, severity=0.3, cache=tmp_path, **FAST)


def test_assert_no_false_alarms_on_plain_episodes(fake_sim, tmp_path):
    with pytest.raises(DetectionAssertionError) as err:
        assert_no_false_alarms(EvenSeed(), "push", 5, 0.0, cache=tmp_path, **FAST)
    result = err.value.result
    truths = _truths(result)
    assert all(t.injection is None and t.label == 0 for t in truths.values()) and len(truths) == 5
    alarms = [b for b, t in truths.items() if t.seed % 2 == 0]
    assert alarms and [e.bag for e in result.false_alarms] == alarms
    assert f"said failure on {len(alarms)} of 5 successful push episodes" in str(err.value)
    assert assert_no_false_alarms(EvenSeed(), "push", 5, len(alarms) / 5, cache=tmp_path, **FAST).passed


def _bag_files(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns for p in folder.rglob("*")
            if p.is_file() and p.parts[len(folder.parts)] in ("imgs_awb", "depth_imgs", "audio", "meta")}


def test_cache_reused_and_keyed_by_options_and_version(fake_sim, tmp_path, monkeypatch):
    """``fake_sim`` counts the producer's calls (an invalid fake episode is retried: a call more than the bags)."""
    kw = dict(severity=1.0, cache=tmp_path, **FAST)
    first = assert_detects("always-failure", "place", "drop", 3, 1.0, **kw)
    calls = len(fake_sim)
    assert first.generated == 3 and calls >= 3
    files, info = _bag_files(first.dataset), (first.dataset / "dataset.json").read_bytes()
    again = assert_detects("always-failure", "place", "drop", 3, 1.0, **kw)
    assert again.dataset == first.dataset and again.generated == 0 and len(fake_sim) == calls   # no episode made
    assert _bag_files(first.dataset) == files and (first.dataset / "dataset.json").read_bytes() == info
    assert episodes("place", "drop", 3, **kw)[0][1].injection["mode"] == "drop" and len(fake_sim) == calls
    changed = {}
    for name, options in (("seed", dict(kw, seed=1)), ("size", dict(kw, size=48)),
                          ("severity", dict(kw, severity=0.9))):
        made = len(fake_sim)
        changed[name] = assert_detects("always-failure", "place", "drop", 3, 1.0, **options)
        assert changed[name].generated == 3 and len(fake_sim) >= made + 3, name
    made = len(fake_sim)
    monkeypatch.setattr(fino_sim, "__version__", fino_sim.__version__ + ".post1")
    bumped = assert_detects("always-failure", "place", "drop", 3, 1.0, **kw)
    assert bumped.generated == 3 and len(fake_sim) >= made + 3
    folders = {first.dataset, bumped.dataset, *(r.dataset for r in changed.values())}
    assert len(folders) == 5 and all(f.parent == tmp_path / "datasets" for f in folders)
    monkeypatch.undo()
    made = len(fake_sim)
    assert assert_detects("always-failure", "place", "drop", 3, 1.0, **kw).generated == 0 and len(fake_sim) == made


def test_cache_folder_comes_from_fino_sim_cache(fake_sim, tmp_path, monkeypatch):
    monkeypatch.setenv("FINO_SIM_CACHE", str(tmp_path / "env-cache"))
    result = assert_detects("always-failure", "place", "drop", 2, 1.0, **FAST)
    assert result.dataset.parent == tmp_path / "env-cache" / "datasets"


@pytest.mark.parametrize("call, match", [
    (lambda: assert_detects("always-failure", "place", "drop", 4, 1.5), "min_recall must be in"),
    (lambda: assert_detects("always-failure", "place", "drop", 4, True), "min_recall must be a number"),
    (lambda: assert_detects("always-failure", "place", "drop", 4, 0.5, max_false_alarms=2), "max_false_alarms"),
    (lambda: assert_no_false_alarms("always-failure", "place", 4, -0.1), "max_rate must be in"),
    (lambda: assert_detects("always-failure", "all", "drop", 4, 0.5), "task must name one task"),
    (lambda: assert_detects("always-failure", "place", "scrape", 4, 0.5), "scrape"),
    (lambda: assert_detects("always-failure", "place", "drop", 0, 0.5), "n .*positive integer"),
    (lambda: assert_detects("always-failure", "place", "drop", 4, 0.5, robot="UR5"), "UR5"),
    (lambda: assert_detects("always-failure", "place", "drop", 4, 0.5, severity="2"), "severity"),
    (lambda: assert_detects("no_such_module:Det", "place", "drop", 4, 0.5), "cannot import module"),
    (lambda: EpisodeSet("place", None, 4, twins=True), "twins"),
])
def test_bad_input_is_named_before_any_episode_is_made(fake_sim, tmp_path, monkeypatch, call, match):
    monkeypatch.setenv("FINO_SIM_CACHE", str(tmp_path))
    with pytest.raises(ValueError, match=match):
        call()
    assert not fake_sim and not (tmp_path / "datasets").exists()


# ---- the pytest plugin -----------------------------------------------------------------------------------

_RECORDER = """
    import json, os, sys

    import pytest

    @pytest.hookimpl(trylast=True)
    def pytest_unconfigure(config):      # after every plugin's own unconfigure
        mods = sorted(m for m in sys.modules if m.split(".")[0] in ("fino_sim", "mujoco", "robosuite"))
        out = {"modules": mods, "plugin": config.pluginmanager.hasplugin("fino_sim"),
               "MUJOCO_GL": os.environ.get("MUJOCO_GL"), "cache_env": os.environ.get("FINO_SIM_CACHE")}
        with open(os.environ["RECORD_TO"], "w") as f:
            json.dump(out, f)
"""


def _outside_pytest(folder: Path, test_source: str, *args, env_extra=None) -> tuple[subprocess.CompletedProcess, dict]:
    """Run pytest on one test file in ``folder`` (outside the repository), as a user's CI would; return what it saw."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "conftest.py").write_text(textwrap.dedent(_RECORDER))
    (folder / "test_user.py").write_text(textwrap.dedent(test_source))
    env = {k: v for k, v in os.environ.items()
           if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "FINO_SIM_CACHE", "PYTEST_ADDOPTS", "PYTHONPATH")}
    env.update(RECORD_TO=str(folder / "record.json"), **(env_extra or {}))
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *args, "test_user.py"],
                          cwd=folder, env=env, capture_output=True, text=True, timeout=600)
    record = json.loads((folder / "record.json").read_text()) if (folder / "record.json").is_file() else {}
    return proc, record


def test_a_session_without_the_fixtures_imports_neither_fino_sim_nor_mujoco(tmp_path):
    root = Path(__file__).resolve().parents[1]
    assert not tmp_path.resolve().is_relative_to(root)
    # `pytest --help` runs beside the session below: two independent processes, so the wait is for one
    helper = subprocess.Popen([sys.executable, "-m", "pytest", "--help"], cwd=tmp_path, stdout=subprocess.PIPE,
                              stderr=subprocess.DEVNULL, text=True)
    try:
        proc, record = _outside_pytest(tmp_path / "user", """
            import os

            def test_plain_code():
                assert os.environ["FINO_SIM_CACHE"].endswith("my-cache")   # --fino-cache reached the session
        """, "--fino-cache", str(tmp_path / "my-cache"))
        help_text = helper.communicate(timeout=300)[0]
    finally:
        if helper.poll() is None:
            helper.kill()
            helper.wait()
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert record["plugin"] is True, ("the fino_sim plugin (entry point pytest11 -> fino_sim_pytest) was not "
                                      "loaded: is fino-sim installed (pip install -e '.[test]')?")
    assert record["modules"] == [] and record["MUJOCO_GL"] is None, record
    assert record["cache_env"] is None      # restored when the session ended
    assert "--fino-cache=DIR" in help_text


# ---- through the simulator -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sim_cache(shared_episode_cache):
    """The session's episode cache: tests/test_eval_sim.py reads the place drops and push mislocalizations
    (with their twins) made here; it runs after this module (tests/conftest.py), so the caches start cold here."""
    return shared_episode_cache


@pytest.fixture
def episode_calls(monkeypatch):
    """Counts the simulator's episodes: fino_sim.rollout.run_episode, which generate calls for each one."""
    from fino_sim import rollout

    calls, real = [], rollout.run_episode

    def counted(task, seed, **kwargs):
        calls.append((task, seed))
        return real(task, seed, **kwargs)

    monkeypatch.setattr(rollout, "run_episode", counted)
    return calls


@pytest.mark.sim
@pytest.mark.slow
def test_reference_detectors_on_generated_episodes(sim_cache, episode_calls):
    kw = dict(cache=sim_cache, **SIM)
    for bar in (0.0, 0.5, 1.0):                           # always-failure passes any recall bar
        result = assert_detects("always-failure", "place", "drop", 6, bar, max_false_alarms=1.0, **kw)
        assert result.recall == 1.0 and result.false_alarm_rate == 1.0
        assert len(result.failures) + len(result.near_misses) == 6 and result.successes
    made = len(episode_calls)
    assert made >= 12 and result.generated == 0           # 6 episodes and their twins, made by the first call only
    with pytest.raises(DetectionAssertionError, match=r"always-failure said failure on (\d) of \1 clean twins"):
        assert_detects("always-failure", "place", "drop", 6, 1.0, max_false_alarms=0.5, **kw)
    with pytest.raises(DetectionAssertionError) as err:
        assert_no_false_alarms("always-failure", "place", 4, 0.5, **kw)
    res = err.value.result
    assert res.successes and res.false_alarm_rate == 1.0
    assert f"always-failure said failure on {len(res.successes)} of {len(res.successes)} successful place" in str(
        err.value)
    for e in res.false_alarms:
        assert f"place/{e.bag}  seed {e.seed}  score 1.000  gif " in str(err.value) and Path(e.gif).is_file()

    made = len(episode_calls)
    drops = assert_detects("audio-energy", "place", "drop", 6, 0.8, max_false_alarms=0.5, **kw)
    assert drops.generated == 0 and len(episode_calls) == made       # the same episodes: none regenerated
    assert drops.recall >= 0.8 and drops.false_alarm_rate <= 0.5
    with pytest.raises(DetectionAssertionError) as err:
        assert_detects("audio-energy", "push", "mislocalize", 6, 0.8, max_false_alarms=1.0, **kw)
    push, message = err.value.result, str(err.value)                 # 6 pushes and their twins, made now
    assert len(episode_calls) >= made + 12 and push.generated == 12 and push.failures and push.recall < 0.8
    assert f"audio-energy detected {len(push.failures) - len(push.missed)} of {len(push.failures)} " \
           f"push/mislocalize failures: recall {push.recall:.2f} < min_recall 0.80" in message
    for e in push.missed:
        assert e.score < 0.5 and Path(e.gif).is_file()
        assert f"push/{e.bag}  seed {e.seed}  onset {e.onset:.2f} s  score {e.score:.3f}  gif {e.gif}" in message
    print(message)


@pytest.mark.sim
@pytest.mark.slow
def test_a_changed_version_regenerates_and_a_second_run_does_not(sim_cache, episode_calls, monkeypatch):
    kw = dict(cache=sim_cache, **SIM)
    first = assert_detects("always-failure", "place", "drop", 1, 1.0, **kw)
    assert first.generated == 1 and len(episode_calls) == 1
    files = _bag_files(first.dataset)
    assert assert_detects("always-failure", "place", "drop", 1, 1.0, **kw).generated == 0 and len(episode_calls) == 1
    assert _bag_files(first.dataset) == files
    monkeypatch.setattr(fino_sim, "__version__", fino_sim.__version__ + ".post1")
    bumped = assert_detects("always-failure", "place", "drop", 1, 1.0, **kw)
    assert bumped.generated == 1 and len(episode_calls) == 2 and bumped.dataset != first.dataset


@pytest.mark.sim
@pytest.mark.slow
def test_a_trained_small_fino_net_through_assert_detects(sim_cache, tmp_path):
    """A small FINO-Net trained for 2 epochs on the place drops and their clean twins (6 + 6 episodes)."""
    from fino_sim.detector.train import TrainOptions, run
    from fino_sim.eval import FinoNetDetector

    kw = dict(cache=sim_cache, **SIM)
    data, _ = cached_dataset(EpisodeSet("place", "drop", 6, twins=True, **SIM), sim_cache)
    trained = run(TrainOptions(data=str(data), out=str(tmp_path / "run"), config="small", epochs=2, progress=False,
                               seed=0, threads=1, device="cpu"))
    checkpoint = tmp_path / "run" / "best.pt"
    assert trained["epochs_run"] == 2 and checkpoint.is_file()
    result = assert_detects(str(checkpoint), "place", "drop", 6, 0.0, max_false_alarms=1.0, **kw)
    assert result.dataset == data and result.generated == 0
    assert result.detector.startswith("FINO-Net") and result.failures and result.successes
    det = FinoNetDetector(checkpoint)                     # the same scores, from the checkpoint loaded here
    for e in result.episodes:
        obs, _ = load_episode(result.dataset, "place", e.bag)
        assert e.score == pytest.approx(det.predict(obs), abs=1e-6)
    caught = sum(e.score >= 0.5 for e in result.failures)
    assert result.recall == caught / len(result.failures)
    assert result.false_alarm_rate == sum(e.score >= 0.5 for e in result.successes) / len(result.successes)
    if caught == len(result.failures):
        assert assert_detects(str(checkpoint), "place", "drop", 6, 1.0, max_false_alarms=1.0, **kw).passed
    else:
        with pytest.raises(DetectionAssertionError, match=f"detected {caught} of {len(result.failures)}"):
            assert_detects(str(checkpoint), "place", "drop", 6, 1.0, max_false_alarms=1.0, **kw)


@pytest.mark.sim
@pytest.mark.slow
def test_plugin_fixture_from_a_test_file_outside_the_repository(sim_cache, tmp_path):
    proc, record = _outside_pytest(tmp_path / "user", """
        from pathlib import Path

        def test_drops_are_failures(fino_episodes, fino_cache):
            eps = fino_episodes(task="place", mode="drop", n=1, size=32, fps=5)
            assert len(eps) == 1
            obs, truth = eps[0]
            assert obs.rgb.shape[1:] == (32, 32, 3) and obs.audio is not None
            assert truth.injection["mode"] == "drop" and not hasattr(obs, "label")
            assert Path(fino_cache) == Path(__import__("os").environ["FINO_SIM_CACHE"])
            assert (Path(fino_cache) / "datasets").is_dir()
    """, "--fino-cache", str(sim_cache))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "fino_sim" in record["modules"] and record["plugin"] is True
    assert any(p.is_dir() for p in (sim_cache / "datasets").iterdir())
