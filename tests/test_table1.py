"""bench/table1.py, the Table I experiment runner: plan, resumable log, pour subsets, table and plot, end to end
on a tiny generate-like dataset with a tiny model (one epoch per run)."""
import importlib.util
import io
import json
import sys
from pathlib import Path

import pytest
from labelled_data import make_labelled_dataset

from fino_sim.detector import FinoNetConfig

ROOT = Path(__file__).resolve().parents[1]
TINY = FinoNetConfig(name="tiny", image_size=40, n_first=2, n_last=2, vision_filters=(4, 6, 8), visual_feature="pool",
                     n_windows=40, audio_kernel=8, audio_filters=(5, 7), audio_fc=9, fusion_width=11, lr=3e-3,
                     batch_size=4)


def _load_table1():
    """bench/table1.py as a module (bench/ is a folder of scripts, not a package)."""
    spec = importlib.util.spec_from_file_location("bench_table1", ROOT / "bench" / "table1.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod          # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


T = _load_table1()


def make_tiny_dataset(root, tasks=("place", "pour"), per_label=6, size=32, n_frames=8, fps=10.0, audio_s=0.3,
                      seed=0):
    """The Table I tests' dataset (:func:`labelled_data.make_labelled_dataset`): 6 successes and failures per
    task, a red square in the last frames of failures, failure types in episodes.jsonl (pour: spill, spill, drop)."""
    return make_labelled_dataset(root, tasks, per_label, size, n_frames, fps, audio_s, seed, square=(4, 12),
                                 failure_types=True)


# ---- units ---------------------------------------------------------------------------------------

def test_plan_dedups_and_maps_big_subsets_to_the_whole_split():
    cfg = T.Table1Config(data=".", out=".", config=TINY, seeds=(0, 1), finonet_modalities=(("audio",), ("rgb",)),
                         n_train=(5, 20, 50, None), curve_modalities=("rgb",))
    keys = T.plan(cfg, train_size=20)
    assert len(keys) == len(set(keys))
    assert keys[:4] == [T.RunKey("finonet", ("audio",), 0), T.RunKey("finonet", ("audio",), 1),
                        T.RunKey("finonet", ("rgb",), 0), T.RunKey("finonet", ("rgb",), 1)]
    assert keys[4:] == [T.RunKey("finonet", ("rgb",), 0, 5), T.RunKey("finonet", ("rgb",), 1, 5)]   # 20, 50 = all
    rows = T.plan(T.Table1Config(data=".", out=".", config=TINY, seeds=(0,), rows=("pretrained", "vgg"),
                                 experiments=("ablation",)), train_size=20)
    assert [k.variant for k in rows] == ["pretrained"] * 3 + ["vgg"] * 4
    with pytest.raises(ValueError, match="rows must be"):
        T.Table1Config(data=".", out=".", rows=("resnet",))


def test_report_rows_follow_table_i_order_not_the_order_runs_finished():
    def run(mods, seed, n=None, variant="finonet"):
        name = "-".join(["FINO-Net", *(m.upper() for m in mods)])
        return {"kind": "run", "model_name": name, "per_task": {},
                "key": {"variant": variant, "modalities": list(mods), "seed": seed, "n_train": n}}
    finished = [run(("rgb", "depth", "audio"), 1), run(("audio",), 0), run(("rgb", "depth", "audio"), 0, 100),
                run(("rgb",), 1), run(("rgb",), 0), run(("rgb", "depth", "audio"), 0)]
    rep = T.build_report(finished)
    assert list(rep["rows"]) == ["FINO-Net-RGB", "FINO-Net-AUDIO", "FINO-Net-RGB-DEPTH-AUDIO"]
    assert [e["key"]["seed"] for e in rep["rows"]["FINO-Net-RGB"]] == [0, 1]
    assert [e["key"]["seed"] for e in rep["curve"][None]] == [0, 1]


def test_pour_subsets_count_spills_successes_and_other_failures():
    preds = [{"task": "pour", "bag": "1", "label": 1, "score": 0.9},     # spill caught
             {"task": "pour", "bag": "2", "label": 1, "score": 0.2},     # spill missed
             {"task": "pour", "bag": "3", "label": 1, "score": 0.9},     # drop: left out of spill vs success
             {"task": "pour", "bag": "4", "label": 0, "score": 0.7},     # false alarm
             {"task": "pour", "bag": "5", "label": 0, "score": 0.1},
             {"task": "place", "bag": "1", "label": 1, "score": 0.9}]
    types = {("pour", "1"): ("spill",), ("pour", "2"): ("spill",), ("pour", "3"): ("drop",)}
    p = T.pour_subsets(preds, types)
    assert (p["n_spill"], p["n_success"], p["n_other_failure"]) == (2, 2, 1)
    assert p["pour"]["n"] == 5 and p["spill_vs_success"]["n"] == 4
    assert p["spill_recall"] == 0.5 and p["success_false_alarm"] == 0.5
    assert p["spill_vs_success"]["f1"] == pytest.approx(0.5)
    assert T.pour_subsets(preds[-1:], types) is None


def test_type_recall_counts_each_failure_type_and_false_alarms_per_task():
    preds = [{"task": "pour", "bag": "1", "label": 1, "score": 0.9},     # spill caught
             {"task": "pour", "bag": "2", "label": 1, "score": 0.2},     # spill and drop, missed: counts for both
             {"task": "pour", "bag": "3", "label": 0, "score": 0.7},     # false alarm
             {"task": "pour", "bag": "4", "label": 0, "score": 0.1},
             {"task": "place", "bag": "1", "label": 1, "score": 0.6}]    # no recorded type
    types = {("pour", "1"): ("spill",), ("pour", "2"): ("spill", "drop")}
    r = T.type_recall(preds, types)
    assert r["pour"]["spill"] == {"n": 2, "recall": 0.5} and r["pour"]["drop"] == {"n": 1, "recall": 0.0}
    assert r["pour"]["success"] == {"n": 2, "false_alarm": 0.5}
    assert r["place"] == {"unknown": {"n": 1, "recall": 1.0}}


def test_log_drops_a_cut_line_and_formats_mean_std(tmp_path):
    path = tmp_path / "log.jsonl"
    T.append_log(path, {"kind": "settings"})
    with open(path, "a") as f:
        f.write('{"kind": "ru')
    assert T.read_log(path) == [{"kind": "settings"}] and path.read_text().endswith("}\n")
    assert T._fmt([0.5, 0.7]) == "60.0 ± 14.1" and T._fmt([0.5]) == "50.0" and T._fmt([None]) == "-"


def test_step_time_table_times_each_row():
    rows = T.step_time_table(TINY, rows=("pretrained",), steps=1)
    assert [r["model"] for r in rows] == ["FINO-Net-F-RGB", "FINO-Net-F-RGB-D", "FINO-Net-F-RGB-D-A"]
    assert all(r["ms_per_step"] > 0 and 0 < r["trainable"] < r["total"] for r in rows)   # frozen but the last convLSTM


# ---- end to end ----------------------------------------------------------------------------------

def test_table1_end_to_end_resumes_and_refuses_other_settings(tmp_path):
    data = make_tiny_dataset(tmp_path / "data")
    out = tmp_path / "out"
    cfg = T.Table1Config(data=str(data), out=str(out), config=TINY, seeds=(0, 1), epochs=1, patience=1,
                         finonet_modalities=(("rgb",),), n_train=(4, None), curve_modalities=("rgb",),
                         pour_modalities=("rgb",))
    log = io.StringIO()
    rep = T.run_table1(cfg, log=log)
    lines = T.read_log(out / T.LOG)
    kinds = [e["kind"] for e in lines]
    assert kinds[:2] == ["settings", "reference"] and kinds.count("run") == 4
    runs = [e for e in lines if e["kind"] == "run"]
    # the ablation, pour and the curve's "all" point are the same two runs
    assert [(e["model_name"], e["key"]["seed"], e["key"]["n_train"]) for e in runs] == [
        ("FINO-Net-RGB", 0, None), ("FINO-Net-RGB", 1, None), ("FINO-Net-RGB", 0, 4), ("FINO-Net-RGB", 1, 4)]
    # splits: per task and label 3 train, 1 val, 2 test; the curve's subset holds 4 of the 12 train episodes
    assert {e["train_n"] for e in runs if e["key"]["n_train"] == 4} == {4}
    assert {e["train_n"] for e in runs if e["key"]["n_train"] is None} == {12}
    for e in runs:
        assert e["overall"]["n"] == 8 and set(e["per_task"]) == {"place", "pour"}
        assert e["step"]["compute_ms"] > 0 and e["vgg_weights"] is None
        # pour's 4 test episodes: 2 successes and 2 failures, each a spill or (one in three bags) a drop
        p = e["pour"]
        assert p["n_success"] == 2 and p["n_spill"] + p["n_other_failure"] == 2
        assert e["by_type"]["pour"]["success"]["n"] == 2 and 0.0 <= e["train"]["f1"] <= 1.0
    ref = lines[1]
    assert ref["detector"] == "audio-energy" and ref["n"] == 8 and ref["test"]["pour"]["n_success"] == 2
    assert set(rep["rows"]) == {"FINO-Net-RGB"} and set(rep["curve"]) == {4, None}

    md = (out / "table1.md").read_text()
    for text in ("| FINO-Net-RGB | 2 |", "| majority class | - |", "audio-energy (-33 dBFS)", "F1 spill vs success",
                 "## 3. Learning curve: FINO-Net-RGB vs", "| 4 | 2 |", "| 12 (all) | 2 |", " ± ",
                 "## 4. Recall per task and failure type", "| pour | success | 2 | - |", "train F1"):
        assert text in md, text
    assert (out / "table1.png").stat().st_size > 1000

    # a rerun trains nothing; a run whose line is lost is read back from its folder, with the same figures
    assert T.run_table1(cfg, log=io.StringIO()) is not None
    assert len(T.read_log(out / T.LOG)) == len(lines)
    text = (out / T.LOG).read_text().splitlines()
    (out / T.LOG).write_text("\n".join(text[:-1]) + "\n")
    log = io.StringIO()
    T.run_table1(cfg, log=log)
    assert "3 already in" in log.getvalue() and "1 to train" in log.getvalue()
    again = T.read_log(out / T.LOG)[-1]
    assert again["key"] == json.loads(text[-1])["key"] and again["overall"] == json.loads(text[-1])["overall"]

    with pytest.raises(ValueError, match="epochs: 1 in the log, 2 now"):
        T.run_table1(T.Table1Config(**{**cfg.__dict__, "epochs": 2}), log=io.StringIO())
    assert T.main(["report", "--out", str(out)]) == 0
    assert T.main(["report", "--out", str(tmp_path / "none")]) == 2

    # the episodes the model gets wrong: as many misses over the runs as their accuracies say
    lines = T.read_log(out / T.LOG)
    wrong = T.wrong_episodes(lines, "FINO-Net-RGB", T.test_types(data))
    full = [e for e in lines if e["kind"] == "run" and e["key"]["n_train"] is None]
    misses = sum((1 - e["overall"]["accuracy"]) * e["overall"]["n"] for e in full)
    assert sum(w["wrong"] for w in wrong) == round(misses)
    assert all(w["runs"] == 2 and 1 <= w["wrong"] <= 2 for w in wrong)
    assert [w["wrong"] for w in wrong] == sorted((w["wrong"] for w in wrong), reverse=True)
    assert T.main(["wrong", "--out", str(out), "--model", "FINO-Net-RGB"]) == 0
    assert T.main(["wrong", "--out", str(out), "--model", "FINO-Net-X"]) == 2
