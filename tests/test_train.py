"""Training and fine-tuning: outputs, seeding, resume after a kill, epoch-wise frame draws with persistent
workers, the MFCC cache, the real FAILURE layout, and the ``train`` / ``finetune`` commands."""
import json
import os
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from labelled_data import make_labelled_dataset

from fino_sim.data import FailureDataset
from fino_sim.data import layout as L
from fino_sim.data.cache import CachedFailureDataset
from fino_sim.detector import FinoNetConfig
from fino_sim.detector.checkpoint import CheckpointError, load_checkpoint, preprocess_for
from fino_sim.detector.train import TrainOptions, make_loader, run

TINY = FinoNetConfig(name="tiny", image_size=40, vision_filters=(4, 6, 8), visual_feature="pool", n_windows=40,
                     audio_kernel=8, audio_filters=(5, 7), audio_fc=9, fusion_width=11, lr=3e-3, batch_size=4)
TIMING = ("train_s", "data_wait_s", "compute_s", "samples_per_s")


class Killed(RuntimeError):
    pass


def make_dataset(root, tasks=("place",), per_label=6, size=48, n_frames=24, fps=10.0, audio_s=0.4, seed=0):
    """The training tests' dataset (:func:`labelled_data.make_labelled_dataset`). One task by default: every epoch
    reads each bag's frames again, and the per-task report is checked on the real layout's two tasks (the fine-tuning
    test)."""
    return make_labelled_dataset(root, tasks, per_label, size, n_frames, fps, audio_s, seed,
                                 generator="tests.test_train")


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("gen") / "data")


def _opts(data, out, **kw):
    base = dict(data=str(data), out=str(out), config=TINY, epochs=3, patience=10, progress=False, seed=0, threads=1)
    base.update(kw)
    return TrainOptions(**base)


def _strip(log_path):
    lines = Path(log_path).read_text().splitlines()
    return [{k: v for k, v in json.loads(line).items() if k not in TIMING} for line in lines]


def _same_result(a, b):
    assert a["val"] == b["val"] and a["test"] == b["test"] and a["test_predictions"] == b["test_predictions"]
    assert a["best_epoch"] == b["best_epoch"] and a["epochs_run"] == b["epochs_run"]


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


@pytest.fixture(scope="module")
def whole(data, tmp_path_factory):
    """One uninterrupted 3-epoch run with the default options (result, folder), read by every test that needs one.

    The tests only read its folder; ``test_run_folder_guards`` checks that refused runs leave it untouched.
    """
    out = tmp_path_factory.mktemp("whole") / "run"
    return run(_opts(data, out)), out


def test_train_writes_its_outputs_and_scores_test_with_the_best_checkpoint(data, whole):
    res, out = whole
    assert sorted(p.name for p in out.iterdir()) == ["best.pt", "last.pt", "metrics.json", "train_log.jsonl"]
    assert json.loads((out / "metrics.json").read_text()) == json.loads(json.dumps(res))
    log = _strip(out / "train_log.jsonl")
    assert [e["epoch"] for e in log] == [1, 2, 3] and res["epochs_run"] == 3
    best = max(log, key=lambda e: (e["val_f1"], -e["val_loss"]))
    assert res["best_epoch"] == best["epoch"] and [e["epoch"] for e in log if e["best"]][-1] == best["epoch"]
    assert res["splits"]["train"]["n"] == 6 and res["splits"]["val"]["n"] == 2 and res["splits"]["test"]["n"] == 4
    assert res["test"]["overall"]["n"] == 4 and set(res["test"]["per_task"]) == {"place"}
    assert "majority" in res["test"]["overall"] and len(res["test_predictions"]) == 4
    model, ckpt = load_checkpoint(out / "best.pt")
    assert ckpt["epoch"] == res["best_epoch"] and ckpt["preprocess"] == preprocess_for(TINY).to_dict()
    assert ckpt["val"]["f1"] == best["val_f1"]
    # the test metrics are those of best.pt, not of the last epoch's weights
    test = CachedFailureDataset(data, split="test", preprocess=preprocess_for(TINY))
    from fino_sim.detector.train import evaluate
    assert evaluate(model, test)["overall"] == res["test"]["overall"]


def test_same_seed_same_metrics(data, whole, tmp_path):
    a, a_out = whole
    b = run(_opts(data, tmp_path / "b"))
    _same_result(a, b)
    assert _strip(a_out / "train_log.jsonl") == _strip(tmp_path / "b" / "train_log.jsonl")


@pytest.mark.parametrize("checkpoint_every", [0, 1])
def test_resume_after_a_kill_mid_epoch_gives_the_same_metrics(data, whole, tmp_path, checkpoint_every):
    """The uninterrupted run saved at epoch ends only; checkpoint_every is one of the options a run may change on
    resume (``RESUMABLE_CHANGES``), so the mid-epoch saves must not change what a run learns either."""
    whole, whole_out = whole

    def kill(epoch, batch):
        if (epoch, batch) == (1, 1):       # epoch 2 (0-based 1) of 2 batches (6 bags, 4 a batch), after its first step
            raise Killed

    with pytest.raises(Killed):
        run(_opts(data, tmp_path / "cut", checkpoint_every=checkpoint_every), after_batch=kill)
    assert not (tmp_path / "cut" / "metrics.json").exists()
    ts = torch.load(tmp_path / "cut" / "last.pt", weights_only=True)["train_state"]["state"]
    assert (ts["epoch"], ts["batch"]) == ((1, 1) if checkpoint_every else (1, 0))
    resumed = run(_opts(data, tmp_path / "cut", checkpoint_every=checkpoint_every, resume=True))
    _same_result(whole, resumed)
    assert _strip(whole_out / "train_log.jsonl") == _strip(tmp_path / "cut" / "train_log.jsonl")
    again = run(_opts(data, tmp_path / "cut", resume=True))       # a finished run: its metrics, nothing re-run
    _same_result(whole, again)


def test_run_folder_guards(data, whole):
    _, out = whole
    before = _files(out)
    with pytest.raises(ValueError, match="already holds a run.*--resume"):
        run(_opts(data, out))
    with pytest.raises(ValueError, match=r"other options \(seed: 0 then, 1 now\)"):
        run(_opts(data, out, seed=1, resume=True))
    assert _files(out) == before                     # a refused run writes nothing


def test_early_stopping_stops_after_patience_epochs(data, tmp_path):
    res = run(_opts(data, tmp_path / "es", epochs=8, patience=1, lr=1e-5))
    log = _strip(tmp_path / "es" / "train_log.jsonl")
    assert res["epochs_run"] == len(log)
    if res["stopped_early"]:
        assert res["epochs_run"] == res["best_epoch"] + 1 < 8 and not log[-1]["best"]
    else:
        assert res["epochs_run"] == 8 and all(e["best"] for e in log[1:])


def test_persistent_workers_draw_new_frames_each_epoch(data):
    pre = preprocess_for(TINY)
    ds = FailureDataset(data, split="train", modalities=("rgb",), preprocess=pre, seed=3)
    loader, sampler = make_loader(ds, batch_size=4, seed=0, shuffle=True, num_workers=1)
    seen = {}
    for epoch in range(3):
        sampler.set_epoch(epoch)
        for batch in loader:
            for bag, task, frames in zip(batch["bag"], batch["task"], batch["frames"], strict=True):
                seen[(epoch, task, bag)] = frames.tolist()
    assert loader._iterator is not None and loader.persistent_workers        # one set of workers served every epoch
    direct = FailureDataset(data, split="train", modalities=("rgb",), preprocess=pre, seed=3)
    bags = sorted({(t, b) for _, t, b in seen})
    for epoch in range(3):
        direct.set_epoch(epoch)
        for i, rec in enumerate(direct.episodes):
            assert seen[(epoch, rec.task, rec.bag)] == direct[i]["frames"].tolist()
    changed = sum(seen[(0, t, b)] != seen[(1, t, b)] or seen[(1, t, b)] != seen[(2, t, b)] for t, b in bags)
    assert changed == len(bags)


def test_mfcc_cache_gives_the_reader_s_items_and_is_never_stale(data, tmp_path, monkeypatch):
    pre = preprocess_for(TINY)
    plain = FailureDataset(data, split="val", preprocess=pre)
    cached = CachedFailureDataset(data, split="val", preprocess=pre)
    for i in range(len(plain)):
        a, b = plain[i], cached[i]
        assert a.keys() == b.keys()
        assert all(torch.equal(a[k], b[k]) if torch.is_tensor(a[k]) else a[k] == b[k] for k in a)
    import fino_sim.data.cache as C
    calls = []
    real_read = C.read_audio
    monkeypatch.setattr(C, "read_audio", lambda *a: calls.append(1) or real_read(*a))
    cached[0]
    assert calls == []                                  # served from the cache
    CachedFailureDataset(data, split="val", preprocess=pre)[0]
    assert calls == []                                  # by every dataset of the process
    CachedFailureDataset(data, split="val", preprocess=pre, cache=False)[0]
    assert calls == [1]                                 # unless it is turned off
    calls.clear()
    # a rewritten WAV (new size and time) is read again and gives its own MFCCs
    copy = tmp_path / "copy"
    shutil.copytree(data, copy)
    ds = CachedFailureDataset(copy, split="val", preprocess=pre)
    before = ds[0]["audio"].clone()
    rec = ds.episodes[0]
    import soundfile as sf
    sf.write(str(rec.audio), (np.arange(8000) % 200 * 50).astype(np.int16), L.SAMPLE_RATE, subtype="PCM_16")
    os.utime(rec.audio, ns=(rec.audio.stat().st_atime_ns, rec.audio.stat().st_mtime_ns + 10**9))
    after = ds[0]["audio"]
    assert not torch.equal(before, after)
    assert torch.equal(after, FailureDataset(copy, split="val", preprocess=pre)[0]["audio"])
    audio_only = CachedFailureDataset(data, split="val", modalities=("audio",), preprocess=pre)
    assert torch.equal(audio_only[0]["audio"], plain[0]["audio"])
    assert set(audio_only[0]) == {"audio", "label", "task", "bag"}


# ---- fine-tuning on the real layout ----------------------------------------------------------------

def make_real_layout(root, fx):
    """A copy of ``fx``, a make_real_fixture FAILURE layout (640x480, name,label files, occluded frames, pour/12
    without WAV), in ``root``, with push enlarged to 6 bags per label by copies of its bags, so every split holds
    episodes."""
    shutil.copytree(fx.root, root)
    rows = [(e.bag, e.label) for e in fx.episodes if e.task == "push"]
    src = {label: bag for bag, label in rows}
    n_label = {0: sum(1 for _, lab in rows if lab == 0), 1: sum(1 for _, lab in rows if lab == 1)}
    new = 20
    for label in (0, 1):
        for _ in range(6 - n_label[label]):
            for sub in (L.RGB_DIR, L.DEPTH_DIR):
                shutil.copytree(root / sub / "push" / src[label], root / sub / "push" / str(new))
            shutil.copy(L.audio_path(root, "push", src[label]), L.audio_path(root, "push", new))
            rows.append((str(new), label))
            new += 1
    text = "name,label\n" + "".join(f"{b},{lab}\n" for b, lab in rows) + "\n"      # released form, trailing blank line
    L.annotation_path(root, "push").write_text(text)
    ann = root.parent / "released"
    ann.mkdir()
    (ann / "push_annotation.txt").write_text(text)
    shutil.copy(L.annotation_path(root, "pour"), ann / "pour_annotation.txt")
    return root, ann, len(rows) + 3


@pytest.fixture(scope="module")
def real(tmp_path_factory, datasets):
    return make_real_layout(tmp_path_factory.mktemp("real") / "failure", datasets.real(9))


@pytest.fixture(scope="module")
def sim_checkpoints(data, whole, tmp_path_factory):
    """Checkpoints trained on the generate-like data: every modality (the shared run's) and vision only."""
    out = tmp_path_factory.mktemp("sim")
    run(_opts(data, out / "vision", epochs=1, modalities=("rgb", "depth")))
    return whole[1] / "best.pt", out / "vision" / "best.pt"


def test_finetune_on_the_real_layout_keeps_only_bags_with_every_needed_modality(real, sim_checkpoints, tmp_path):
    root, ann, n_annotated = real
    ckpt_all, ckpt_vision = sim_checkpoints
    res = run(_opts(root, tmp_path / "ft", checkpoint=str(ckpt_all), annotations=str(ann), freeze="vision", epochs=2))
    n = sum(res["splits"][s]["n"] for s in ("train", "val", "test"))
    assert n == n_annotated - 1                      # pour/12 has no WAV
    assert res["command"] == "finetune" and res["freeze"] == "vision" and res["modalities"] == ["rgb", "depth", "audio"]
    start, _ = load_checkpoint(ckpt_all)
    tuned, _ = load_checkpoint(tmp_path / "ft" / "last.pt")
    for (name, a), b in zip(start.state_dict().items(), tuned.state_dict().values(), strict=True):
        if name.startswith("vision."):
            assert torch.equal(a, b), name           # frozen, batch-norm statistics included
    assert not all(torch.equal(a, b) for a, b in zip(start.audio.parameters(), tuned.audio.parameters(), strict=True))
    res = run(_opts(root, tmp_path / "ftv", checkpoint=str(ckpt_vision), epochs=1))    # the dataset's annotation.txt
    assert sum(res["splits"][s]["n"] for s in ("train", "val", "test")) == n_annotated   # no audio needed
    assert set(res["test"]["per_task"]) == {"push", "pour"}                           # the test split holds both
    assert res["test"]["overall"]["n"] == res["splits"]["test"]["n"]
    with pytest.raises(ValueError, match="no audio branch"):
        run(_opts(root, tmp_path / "bad", checkpoint=str(ckpt_vision), freeze="audio"))


def test_finetune_refuses_a_checkpoint_whose_preprocessing_does_not_fit_its_model(real, sim_checkpoints, tmp_path):
    root, ann, _ = real
    ckpt = torch.load(sim_checkpoints[0], weights_only=True)
    ckpt["preprocess"]["image_size"] = 64
    torch.save(ckpt, tmp_path / "odd.pt")
    with pytest.raises(CheckpointError, match="image_size: checkpoint 64, .* 40"):
        run(_opts(root, tmp_path / "ft", checkpoint=str(tmp_path / "odd.pt"), annotations=str(ann)))


def test_options_are_checked():
    with pytest.raises(ValueError, match="unknown modality 'sound'"):
        TrainOptions(data="d", out="o", modalities="rgb,sound")
    with pytest.raises(ValueError, match="unknown config 'huge'"):
        TrainOptions(data="d", out="o", config="huge")
    with pytest.raises(ValueError, match="freeze applies to fine-tuning"):
        TrainOptions(data="d", out="o", freeze="vision")
    assert TrainOptions(data="d", out="o", modalities="audio,rgb").modalities == ("rgb", "audio")
    with pytest.raises(ValueError, match="needs a CUDA device"):
        run(TrainOptions(data="d", out="o", amp=True, device="cpu"))


# ---- the commands ------------------------------------------------------------------------------------

@pytest.mark.parametrize("verb", ["train", "finetune"])
def test_help_ends_with_examples(verb, capsys):
    from fino_sim.cli import main
    with pytest.raises(SystemExit) as e:
        main([verb, "--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out.rstrip()
    assert "example:" in text and text.splitlines()[-1].strip().startswith(f"fino-sim {verb} ")
    for opt in ("--data", "--epochs", "--out", "--batch-size", "--num-workers", "--device", "--amp", "--seed",
                "--resume"):
        assert opt in text
    assert ("--modalities" in text and "--config" in text) if verb == "train" else \
        ("--checkpoint" in text and "--annotations" in text and "--freeze" in text)


def test_train_and_finetune_commands(data, real, tmp_path, capsys):
    from fino_sim.cli import main
    root, ann, _ = real
    assert main(["train", "--data", str(data), "--modalities", "rgb,depth,audio", "--config", "small", "--epochs", "1",
                 "--out", str(tmp_path / "sim"), "--batch-size", "6", "--seed", "2", "--threads", "1",
                 "--no-progress"]) == 0
    res = json.loads((tmp_path / "sim" / "metrics.json").read_text())
    assert res["config"]["name"] == "small" and res["batch_size"] == 6 and res["seed"] == 2
    assert res["preprocess"]["image_size"] == FinoNetConfig.small().image_size
    assert main(["finetune", "--checkpoint", str(tmp_path / "sim" / "best.pt"), "--data", str(root), "--annotations",
                 str(ann), "--freeze", "audio", "--epochs", "1", "--out", str(tmp_path / "ft"), "--threads", "1",
                 "--no-progress"]) == 0
    assert json.loads((tmp_path / "ft" / "metrics.json").read_text())["freeze"] == "audio"
    capsys.readouterr()
    assert main(["train", "--data", str(data), "--out", str(tmp_path / "x"), "--amp", "--device", "cpu"]) == 2
    assert "needs a CUDA device" in capsys.readouterr().err
    assert main(["train", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "y")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_small_config_reads_64_pixel_frames():
    small = FinoNetConfig.small()
    assert small.image_size == 64 and small.visual_feature == "flatten" and preprocess_for(small).image_size == 64
    assert small.vision_sizes()[-1] == 4 and small.fused_size() == 16 * 4 * 4 + 16     # flattened 16 x 4 x 4 map
    pooled = replace(small, visual_feature="pool")
    assert replace(pooled, image_size=48).fused_size() == pooled.fused_size() == 16 + 16  # pooled: size-independent
