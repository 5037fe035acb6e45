"""The ``fino-sim`` command: argument errors (one error path, a bad-input case per verb), generate/show/stats on a
fake-producer dataset, and one real validate run."""
from __future__ import annotations

import argparse
import fcntl
import json
import logging
import re
import subprocess
import sys
from importlib.metadata import entry_points
from pathlib import Path

import pytest
from fake_producer import fake_episode
from PIL import Image

from fino_sim import cli
from fino_sim.config import MODES
from fino_sim.data import generate as gen
from fino_sim.data import layout, writer
from fino_sim.validate import check_acceptance, format_table, quiet_robosuite_logs, summarize

GEN_ARGS = ["--task", "pour,put_on", "--n", "4", "--size", "32", "--seed", "3", "--workers", "1", "--no-progress"]


def run(argv, capsys) -> tuple[int, str, str]:
    """main(argv) -> (exit status, stdout, stderr); argparse's own errors exit through SystemExit."""
    try:
        code = cli.main(argv)
    except SystemExit as e:
        code = e.code
    out, err = capsys.readouterr()
    return code, out, err


def episode(task, seed, **kwargs):
    """The fake producer's episode (its audio events already follow fino_sim.sensors.audio's schema)."""
    return fake_episode(task, seed, **kwargs)


@pytest.fixture
def fake_generate(monkeypatch):
    """Route the CLI's generate through the fake producer (no simulator)."""
    real = gen.generate
    monkeypatch.setattr(gen, "generate", lambda config, progress=True: real(config, episode_fn=episode, progress=False))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("cli") / "data"
    gen.generate(gen.GenerateConfig(tasks="pour,put_on", n=4, size=32, seed=3, workers=1, out=str(root)),
                 episode_fn=episode, progress=False)
    return root


# ----------------------------------------------------------------------------- parsing and errors
def test_console_script_points_at_main():
    (ep,) = [e for e in entry_points(group="console_scripts") if e.name == "fino-sim"]
    assert ep.value == "fino_sim.cli:main"
    assert ep.load() is cli.main


def verbs() -> list[str]:
    """The verbs the parser knows (every one needs a row in BAD_INPUT)."""
    (sub,) = [a for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    return sorted(sub.choices)


#: (argv, part of the message) for bad input; {file} is an existing file and {dir} an existing empty folder.
BAD_INPUT = [
    (["validate", "--task", "bogus"], "valid tasks: push, place, pour, put_in, put_on"),
    (["validate", "--task", "push,nope"], "unknown task 'nope'"),
    (["validate", "--robot", "UR5"], "valid robots: Baxter, Panda"),
    (["validate", "--seeds", "0"], "seeds must be an integer >= 1"),
    (["validate", "--severities", "1.0,1.5"], "severity must be in [0, 1]"),
    (["validate", "--severities", "high"], "severities must be numbers"),
    (["validate", "--workers", "0"], "workers must be an integer >= 1"),
    (["validate", "--task", "push", "--log", "{dir}"], "--log {dir}: is a folder; expected a file path"),
    (["validate", "--task", "push", "--log", "{dir}/none/v.jsonl"], "folder {dir}/none does not exist"),
    (["generate", "--task", "pour", "--modes", "topple"], "valid modes for pour: spill, drop, collision"),
    (["generate", "--task", "all", "--modes", "melt"], "failure mode 'melt' is supported by none"),
    (["generate", "--task", "bogus"], "valid tasks: push, place, pour, put_in, put_on"),
    (["generate", "--robot", "UR5"], "valid robots: Baxter, Panda"),
    (["generate", "--severity", "0.9:0.2"], "0 <= lo <= hi <= 1"),
    (["generate", "--failure-rate", "1.5"], "failure_rate must be in [0, 1]"),
    (["generate", "--n", "0"], "positive integer"),
    (["generate", "--size", "1000"], "size must be 224"),
    (["generate", "--out", "{file}"], "--out {file}: {file} is a file; expected a folder"),
    (["generate", "--out", "{file}/sub"], "--out {file}/sub: {file} is a file; expected a folder"),
    (["show", "/nonexistent/fino", "--sheet", "3"], "no such dataset folder"),
    (["show", "{file}", "--sheet", "3"], "{file}: is a file; expected a dataset folder"),
    (["show", "{dir}", "--sheet", "3", "--out", "{file}"], "--out {file}: {file} is a file; expected a folder"),
    (["stats", "/nonexistent/fino"], "no such dataset folder"),
    (["stats", "{file}"], "{file}: is a file; expected a dataset folder"),
    (["train", "--data", "/nonexistent/fino", "--out", "{dir}/run"], "dataset folder /nonexistent/fino does not exist"),
    (["train", "--data", "{dir}", "--out", "{dir}/run", "--epochs", "0"], "epochs must be an integer >= 1"),
    (["train", "--data", "{dir}", "--out", "{dir}/run", "--modalities", "rgb,smell"], "unknown modality 'smell'"),
    (["finetune", "--checkpoint", "{dir}/none.pt", "--data", "{dir}", "--out", "{dir}/run"],
     "checkpoint {dir}/none.pt does not exist"),
    (["eval", "--detector", "bogus", "--data", "{dir}"], "detector 'bogus': expected 'module:attr'"),
    (["eval", "--detector", "always-failure", "--data", "{dir}", "--threshold", "2"], "threshold must be in (0, 1]"),
    (["eval", "--detector", "always-failure", "--data", "/nonexistent/fino"], "no such dataset folder"),
    (["eval", "--detector", "always-failure", "--data", "{dir}", "--out", "{file}"], "--out {file}: {file} is a file"),
]


@pytest.mark.parametrize("argv, expected", BAD_INPUT, ids=[" ".join(a) for a, _ in BAD_INPUT])
def test_bad_input_exits_2_with_a_clear_message(argv, expected, capsys, tmp_path):
    """Rejected through main()'s one error path, before anything is written or simulated (one worker, so an
    env built by mistake would be built here, where the conftest hook fails an unmarked test for it)."""
    (tmp_path / "file").write_text("not a folder")
    (tmp_path / "dir").mkdir()
    paths = {"file": str(tmp_path / "file"), "dir": str(tmp_path / "dir")}
    argv = [a.format(**paths) for a in argv]
    if argv[0] in ("validate", "generate") and "--workers" not in argv:
        argv += ["--workers", "1"]
    if argv[0] == "generate" and "--out" not in argv:
        argv += ["--out", str(tmp_path / "out")]
    if argv[0] == "eval" and "--out" not in argv:
        argv += ["--out", str(tmp_path / "report")]
    code, out, err = run(argv, capsys)
    assert code == 2, err
    assert err.startswith("fino-sim: error: ") and expected.format(**paths) in err, err
    assert "Traceback" not in err and out == "" and err.count("\n") == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dir", "file"]      # nothing written
    assert not any((tmp_path / "dir").iterdir()) and (tmp_path / "file").read_text() == "not a folder"


def test_every_verb_has_a_bad_input_case():
    assert set(verbs()) <= {argv[0] for argv, _ in BAD_INPUT}


def test_generate_into_an_existing_file_from_the_shell(tmp_path):
    """The console script itself: one line on stderr and status 2, no traceback."""
    target = tmp_path / "taken"
    target.write_text("x")
    proc = subprocess.run([sys.executable, "-m", "fino_sim.cli", "generate", "--out", str(target)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.splitlines()[-1] == (f"fino-sim: error: --out {target}: {target} is a file; expected a folder "
                                            "(created if missing)"), proc.stderr
    assert "Traceback" not in proc.stderr


def test_run_errors_exit_1_and_bugs_keep_their_traceback(monkeypatch, capsys, tmp_path):
    def raising(e):
        def cmd(args):
            raise e
        return cmd

    monkeypatch.setattr(cli, "cmd_stats", raising(RuntimeError("lock held by another run")))
    code, out, err = run(["stats", str(tmp_path)], capsys)
    assert code == 1 and err == "fino-sim: error: lock held by another run\n" and out == ""
    monkeypatch.setattr(cli, "cmd_stats", raising(OSError(28, "No space left on device", str(tmp_path / "x"))))
    code, _, err = run(["stats", str(tmp_path)], capsys)
    assert code == 1 and err == f"fino-sim: error: {tmp_path / 'x'}: no space left on device\n"
    monkeypatch.setattr(cli, "cmd_stats", raising(KeyError("a bug")))
    with pytest.raises(KeyError, match="a bug"):
        cli.main(["stats", str(tmp_path)])
    monkeypatch.setattr(cli, "cmd_stats", raising(ValueError("bad value")))
    monkeypatch.setenv("FINO_SIM_TRACEBACK", "1")
    with pytest.raises(ValueError, match="bad value"):
        cli.main(["stats", str(tmp_path)])


@pytest.mark.parametrize("argv", [[], ["no-such-verb"], ["show", "somewhere"], ["validate", "--seeds", "many"],
                                  ["show", "d", "--bag", "pour/1", "--sheet", "2"]])
def test_usage_errors_exit_2(argv, capsys):
    code, _, err = run(argv, capsys)
    assert code == 2 and "usage: fino-sim" in err


@pytest.mark.parametrize("verb", verbs())
def test_every_verb_has_help_with_an_example(verb, capsys):
    code, out, _ = run([verb, "--help"], capsys)
    assert code == 0
    assert re.search(rf"example:\n  fino-sim {verb} ", out), out


def test_show_and_stats_reject_a_folder_without_episodes(tmp_path, capsys):
    code, _, err = run(["stats", str(tmp_path)], capsys)
    assert code == 2 and "no episodes found" in err
    code, _, err = run(["show", str(tmp_path), "--sheet", "4"], capsys)
    assert code == 2 and "no complete episodes" in err
    code, _, err = run(["show", str(tmp_path), "--bag", "pour/1", "--out", str(tmp_path / "s")], capsys)
    assert code == 2 and "no frames in" in err
    code, _, err = run(["show", str(tmp_path), "--bag", "stir/1"], capsys)
    assert code == 2 and "action in push, place, pour, put_in, put_on" in err


# ----------------------------------------------------------------------------- generate (fake producer)
def test_generate_prints_the_summary_and_resumes(fake_generate, tmp_path, capsys):
    out_dir = tmp_path / "ds"
    code, out, err = run(["generate", *GEN_ARGS, "--out", str(out_dir)], capsys)
    assert code == 0, err
    summary = rf"8/8 episodes complete \(8 new, 0 kept, \d+ invalid retried\): .* -> {re.escape(str(out_dir))}\n"
    assert re.fullmatch(summary, out), out
    for task in ("pour", "put_on"):
        assert len(list((out_dir / layout.META_DIR / task).glob("*.json"))) == 4
    code, out, _ = run(["generate", *GEN_ARGS, "--out", str(out_dir)], capsys)
    assert code == 0 and out.startswith("8/8 episodes complete (0 new, 8 kept")


def test_generate_into_a_different_config_is_refused(fake_generate, tmp_path, capsys):
    out_dir = tmp_path / "ds"
    assert run(["generate", *GEN_ARGS, "--out", str(out_dir)], capsys)[0] == 0
    code, _, err = run(["generate", *GEN_ARGS, "--seed", "4", "--out", str(out_dir)], capsys)
    assert code == 2 and "different config" in err and "seed (existing 3, requested 4)" in err


def test_generate_interrupted_says_how_to_resume(monkeypatch, tmp_path, capsys):
    def interrupted(config, progress=True):
        raise KeyboardInterrupt
    monkeypatch.setattr(gen, "generate", interrupted)
    code, _, err = run(["generate", "--out", str(tmp_path / "ds")], capsys)
    assert code == 130
    assert "interrupted; re-run the same command to resume" in err


def test_generate_into_a_locked_folder_is_a_clear_error(fake_generate, tmp_path, capsys):
    out_dir = tmp_path / "ds"
    out_dir.mkdir()
    with open(out_dir / gen.LOCK_FILE, "w") as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        code, _, err = run(["generate", *GEN_ARGS, "--out", str(out_dir)], capsys)
    assert code == 1 and err.startswith("fino-sim: error: another fino-sim generate is writing")


# ----------------------------------------------------------------------------- show and stats
def test_stats_counts_every_episode(dataset, capsys):
    code, out, err = run(["stats", str(dataset)], capsys)
    assert code == 0, err
    first = out.splitlines()[0]
    n, succ, fail = map(int, re.search(r": (\d+) episodes, (\d+) success / (\d+) failure", first).groups())
    assert n == 8 and succ + fail == 8
    rows = {line.split()[0]: line.split() for line in out.splitlines() if line.startswith(("pour ", "put_on ", "all "))}
    assert rows["pour"][1] == "4" and rows["put_on"][1] == "4" and rows["all"][1] == "8"


def test_show_bag_writes_gif_and_audio_plot(dataset, tmp_path, capsys):
    failed = min(b for (t, b), m in writer.load_metas(dataset).items() if t == "pour" and m["label"] == 1)
    code, out, err = run(["show", str(dataset), "--bag", f"pour/{failed}", "--out", str(tmp_path / "show")], capsys)
    assert code == 0, err
    gif, png = tmp_path / "show" / f"pour_{failed}.gif", tmp_path / "show" / f"pour_{failed}_audio.png"
    assert out.strip() == f"wrote {gif} and {png}"
    with Image.open(gif) as im:
        assert im.n_frames == 10          # the fake episode: 1 s at 10 fps
    with Image.open(png) as im:
        assert im.width > 100 and im.height > 100


def test_show_sheet_writes_a_contact_sheet(dataset, tmp_path, capsys):
    code, out, err = run(["show", str(dataset), "--sheet", "5", "--out", str(tmp_path / "show")], capsys)
    assert code == 0, err
    sheet = tmp_path / "show" / "contact_sheet.png"
    assert out.strip() == f"wrote {sheet}"
    with Image.open(sheet) as im:
        assert im.width > 96 * 3 and im.height > 96 * 2    # 5 cells of 3 thumbnails each
    code, _, err = run(["show", str(dataset), "--sheet", "0"], capsys)
    assert code == 2 and "--sheet must be >= 1" in err


# ----------------------------------------------------------------------------- validate table and acceptance
def _results(n, labels, types=None, invalid=(), near=(), onset=2.0):
    types = types or {}
    return [{"seed": s, "label": None if s in invalid else labels[s],
             "failure_types": types.get(s, ["drop"] if labels[s] else []),
             "onset": onset if labels[s] == 1 else None, "near_miss": s in near, "invalid": s in invalid,
             "invalid_reason": "nan state" if s in invalid else None, "build_s": 0.0, "wall_s": 1.0} for s in range(n)]


def test_summarize_counts_primary_types_and_rates():
    types = {0: ["mislocalization", "drop"], 1: ["drop", "mislocalization"], 2: ["drop"], 3: ["collision"]}
    row = summarize("place", "drop", 1.0, _results(5, [1, 1, 1, 1, 0], types, near=(4,)))
    assert (row["n"], row["n_failure"], row["n_success"]) == (5, 4, 1)
    assert (row["dominant"], row["dominant_n"], row["dominant_is_aimed"]) == ("drop", 2, True)
    assert row["near_miss"] == pytest.approx(0.2) and row["onset_mean_s"] == pytest.approx(2.0)
    tie = summarize("place", "collision", 1.0, _results(2, [1, 1], {0: ["drop"], 1: ["collision"]}))
    assert tie["dominant"] == "collision" and tie["dominant_is_aimed"]      # ties: alphabetical, never by aim
    table = format_table([row, tie])
    assert table.splitlines()[0].startswith("| task | mode | severity | n | success | failure |")
    assert "| place | drop | 1 | 5 | 20% | 80% | drop (2/4) | drop | yes | 2.00 | 20% | 0% | 1.00 |" in table


def test_check_acceptance_names_each_violation():
    ok_none = summarize("push", None, None, _results(10, [0] * 10))
    ok_full = summarize("push", "topple", 1.0, _results(10, [1] * 10, {s: ["topple"] for s in range(10)}))
    half = summarize("push", "topple", 0.5, _results(10, [0] * 10))       # severity 0.5 has no threshold
    assert check_acceptance([ok_none, ok_full, half]) == []
    bad_none = summarize("push", None, None, _results(10, [0] * 8 + [1] * 2))
    bad_rate = summarize("push", "collision", 1.0,
                         _results(10, [1] * 8 + [0] * 2, {s: ["collision"] for s in range(8)}))
    bad_type = summarize("push", "mislocalize", 1.0, _results(10, [1] * 10, {s: ["topple"] for s in range(10)}))
    invalid = summarize("pour", None, None, _results(10, [0] * 10, invalid=(0, 1)))
    found = check_acceptance([bad_none, bad_rate, bad_type, invalid])
    assert found[0] == "push: success without injection 80% (8/10) < 90%"
    assert found[1] == "push/collision at severity 1.0: failure 80% (8/10) < 90%"
    assert found[2] == ("push/mislocalize at severity 1.0: dominant failure type 'topple' is not the aimed "
                        "'mislocalization'")
    assert found[3] == "pour: success without injection 80% (8/10) < 90%"
    assert found[4] == "invalid episodes 2/40 = 5.0% > 1%"
    assert len(found) == 5


def test_quiet_robosuite_logs_keeps_errors_only():
    quiet_robosuite_logs()
    quiet_robosuite_logs()                       # idempotent: one filter
    logger = logging.getLogger("robosuite_logs")
    assert sum(type(f).__name__ == "_ErrorsOnly" for f in logger.filters) == 1
    record = lambda level: logger.makeRecord(logger.name, level, __file__, 1, "m", None, None)   # noqa: E731
    assert not logger.filter(record(logging.WARNING)) and not logger.filter(record(logging.INFO))
    assert logger.filter(record(logging.ERROR))


# ----------------------------------------------------------------------------- one real validate run
@pytest.mark.sim
def test_validate_end_to_end_place_panda():
    """A real physics run through the console entry point, with the spawn pool: rows for none + each place mode."""
    cmd = [sys.executable, "-c", "import sys; from fino_sim.cli import main; sys.exit(main())",
           "validate", "--task", "place", "--seeds", "1", "--robot", "Panda", "--severities", "1.0", "--workers", "2"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=Path(__file__).parent)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "robosuite WARNING" not in proc.stderr and "robosuite INFO" not in proc.stderr
    rows = [line.strip("|").split("|") for line in proc.stdout.splitlines() if line.startswith("| place ")]
    assert [(r[1].strip(), r[2].strip()) for r in rows] == [("none", "-")] + [(m, "1") for m in MODES["place"]]
    for r in rows:
        cells = [c.strip() for c in r]
        assert cells[3] == "1"
        success, failure, invalid = (int(cells[i].rstrip("%")) for i in (4, 5, 11))
        assert success + failure + invalid == 100
        assert float(cells[12]) > 0
    assert "acceptance:" in proc.stdout


# ----------------------------------------------------------------------------- validate --log (resume)
def _fake_job(calls):
    def run_job(job):
        task, mode, severity, seed, robot = job
        calls.append(job)
        fail = mode is not None
        return {"task": task, "mode": mode, "severity": severity, "seed": seed, "robot": robot,
                "label": int(fail),
                "failure_types": ["topple"] if mode == "topple" else (["collision"] if fail else []),
                "onset": 1.0 if fail else None, "near_miss": False, "invalid": False, "invalid_reason": None,
                "build_s": 0.0, "wall_s": 0.5}
    return run_job


def test_validate_log_resumes_a_stopped_run(tmp_path, monkeypatch):
    import fino_sim.validate as v

    calls = []
    monkeypatch.setattr(v, "run_job", _fake_job(calls))
    log = tmp_path / "push.jsonl"
    full = v.validate("push", 3, robot="Panda", severities="1.0", progress=False, log=str(log))
    assert len(calls) == 12 and len(log.read_text().splitlines()) == 12
    assert [c[3] for c in calls[:4]] == [0, 0, 0, 0]          # seed by seed: a partial log covers every mode

    lines = log.read_text().splitlines()
    log.write_text("\n".join(lines[:7]) + "\n" + lines[7][:25])   # killed while writing the 8th record
    calls.clear()
    with pytest.warns(UserWarning, match="line 8 is cut short"):
        resumed = v.validate("push", 3, robot="Panda", severities="1.0", progress=False, log=str(log))
    assert [job[3:] for job in calls] == [(1, "Panda"), (2, "Panda"), (2, "Panda"), (2, "Panda"), (2, "Panda")]
    def without_build(rows):
        return [{k: r[k] for k in r if k != "build_s"} for r in rows]

    assert without_build(resumed) == without_build(full)

    calls.clear()
    v.validate("push", 3, robot="Baxter", severities="1.0", progress=False, log=str(log))
    assert len(calls) == 12                                    # another robot's records are not reused


@pytest.mark.parametrize("bad, expected", [
    ('{"task": "push"}', "line 1 lacks the field(s) ['build_s', 'failure_types'"),
    ("not json at all}", "line 1 is not JSON"),
])
def test_validate_log_rejects_a_bad_line(tmp_path, bad, expected):
    from fino_sim.validate import load_log

    log = tmp_path / "bad.jsonl"
    log.write_text(bad + "\n" + json.dumps({"task": "push"}) + "\n")
    with pytest.raises(ValueError) as e:
        load_log(str(log))
    assert str(log) in str(e.value) and expected in str(e.value)
