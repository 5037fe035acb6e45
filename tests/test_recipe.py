"""The training recipe's parts: input statistics that live in the model (computed on the train split, carried by
checkpoints, kept or recomputed by fine-tuning), one frame draw shared by training and evaluation, the learning
check, the frame cache, and the learning-rate schedule."""
import json
import os
import shutil

import numpy as np
import pytest
import torch
from labelled_data import make_labelled_dataset

import fino_sim.data.reader as R
from fino_sim.data import FailureDataset
from fino_sim.data import preprocess as P
from fino_sim.data.cache import CachedFailureDataset
from fino_sim.data.episodes import load_episode
from fino_sim.detector import FinoNetConfig
from fino_sim.detector.checkpoint import load_checkpoint, preprocess_for
from fino_sim.detector.model import FinoNet
from fino_sim.detector.train import LearningCheckWarning, TrainOptions, input_stats, lr_at, run
from fino_sim.eval.finonet import FinoNetDetector, select_frames
from fino_sim.metrics import classification_metrics

TINY = FinoNetConfig(name="tiny", image_size=40, vision_filters=(4, 6, 8), visual_feature="pool", n_windows=40,
                     audio_kernel=8, audio_filters=(5, 7), audio_fc=9, fusion_width=11, lr=3e-3, batch_size=4)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return make_labelled_dataset(tmp_path_factory.mktemp("recipe") / "data", ("place", "push"), 6, 48, 24, 10.0, 0.4,
                                 0, generator="tests.test_recipe")


@pytest.fixture(scope="module")
def other(tmp_path_factory):
    """Data of another look (a blue square, other noise): what a fine-tuning run's new train split stands for."""
    return make_labelled_dataset(tmp_path_factory.mktemp("recipe") / "other", ("place",), 6, 48, 24, 10.0, 0.6, 5,
                                 square=(4, 30), generator="tests.test_recipe")


def _opts(data, out, **kw):
    base = dict(data=str(data), out=str(out), config=TINY, epochs=2, patience=10, progress=False, seed=0, threads=1)
    base.update(kw)
    return TrainOptions(**base)


@pytest.fixture(scope="module")
def trained(data, tmp_path_factory):
    out = tmp_path_factory.mktemp("trained") / "run"
    return run(_opts(data, out)), out


def _stats(model):
    return {k: v.clone() for k, v in model.state_dict().items() if k.startswith("input_norm.")}


# ---- input statistics -----------------------------------------------------------------------------

def test_statistics_are_the_train_split_s_and_round_trip_through_checkpoints(data, trained):
    res, out = trained
    model, ckpt = load_checkpoint(out / "best.pt")
    assert bool(model.input_norm.fitted)
    pre = preprocess_for(TINY)
    train_eval = CachedFailureDataset(data, split="train", preprocess=pre, draw="fixed")
    want = input_stats(train_eval, ("rgb", "depth", "audio"))
    for m, (mean, std) in want.items():
        assert torch.allclose(getattr(model.input_norm, f"{m}_mean"), mean)
        assert torch.allclose(getattr(model.input_norm, f"{m}_std"), std.clamp(min=model.input_norm.MIN_STD))
    assert res["normalization"]["source"] == "train split"
    assert res["normalization"]["stats"]["audio"]["mean"] == model.input_norm.audio_mean.tolist()
    # the statistics are buffers of the state dict: a checkpoint carries them, last.pt too
    last, _ = load_checkpoint(out / "last.pt")
    assert all(torch.equal(a, b) for a, b in zip(_stats(model).values(), _stats(last).values(), strict=True))
    # MFCC padding is not part of the audio statistics: the mean is the held windows' mean
    item = train_eval[0]["audio"]
    held = (item != 0).any(dim=0)
    assert 0 < int(held.sum()) < item.shape[1]          # the tiny data's 0.4 s clips are front-padded to 40 windows


def test_a_checkpoint_without_statistics_still_loads_and_passes_its_inputs_unchanged(trained, tmp_path):
    _, out = trained
    ckpt = torch.load(out / "best.pt", weights_only=True)
    ckpt["state_dict"] = {k: v for k, v in ckpt["state_dict"].items() if not k.startswith("input_norm.")}
    torch.save(ckpt, tmp_path / "old.pt")
    with pytest.warns(UserWarning, match="no input statistics"):
        model, _ = load_checkpoint(tmp_path / "old.pt")
    assert not bool(model.input_norm.fitted)
    x = torch.randn(2, TINY.n_mfcc, TINY.n_windows)
    assert torch.equal(model.input_norm("audio", x), x)


def test_padding_windows_stay_zero_and_held_windows_are_standardised():
    model = FinoNet(TINY, ("audio",))
    mean, std = torch.arange(TINY.n_mfcc, dtype=torch.float32), torch.full((TINY.n_mfcc,), 2.0)
    model.input_norm.set_stats({"audio": (mean, std)})
    x = torch.zeros(1, TINY.n_mfcc, 6)
    x[0, :, 3:] = 10.0
    y = model.input_norm("audio", x)
    assert torch.equal(y[0, :, :3], torch.zeros(TINY.n_mfcc, 3))
    assert torch.allclose(y[0, :, 3], (10.0 - mean) / 2.0)


def test_finetune_keeps_the_pretrained_statistics_unless_renormalize(trained, other, tmp_path):
    _, out = trained
    pretrained, _ = load_checkpoint(out / "best.pt")
    kept = run(_opts(other, tmp_path / "kept", epochs=1, config="small", checkpoint=str(out / "best.pt")))
    model, _ = load_checkpoint(tmp_path / "kept" / "best.pt")
    assert kept["normalization"]["source"] == "checkpoint"
    assert all(torch.equal(a, b) for a, b in zip(_stats(pretrained).values(), _stats(model).values(), strict=True))
    renorm = run(_opts(other, tmp_path / "renorm", epochs=1, config="small", checkpoint=str(out / "best.pt"),
                       renormalize=True))
    model, ckpt = load_checkpoint(tmp_path / "renorm" / "best.pt")
    assert renorm["normalization"]["source"] == "train split"
    pre = preprocess_for(TINY)
    want = input_stats(CachedFailureDataset(other, split="train", preprocess=pre, draw="fixed"),
                       ("rgb", "depth", "audio"))
    assert torch.allclose(model.input_norm.audio_mean, want["audio"][0])
    assert not torch.allclose(model.input_norm.audio_mean, pretrained.input_norm.audio_mean)
    with pytest.raises(ValueError, match="renormalize applies to fine-tuning"):
        _opts(other, tmp_path / "x", renormalize=True)
    with pytest.raises(ValueError, match="normalize applies to training"):
        _opts(other, tmp_path / "y", checkpoint=str(out / "best.pt"), normalize=False)


# ---- one frame draw for training and testing ------------------------------------------------------

def test_dataset_and_eval_adapter_share_the_frame_draw(data):
    pre = preprocess_for(TINY)
    fixed = FailureDataset(data, split="all", preprocess=pre, draw="fixed")
    rand = FailureDataset(data, split="all", preprocess=pre, seed=4)
    assert pre.use_recorded_phases is False
    for i, rec in enumerate(fixed.episodes):
        obs, _ = load_episode(data, rec.task, rec.bag)
        means = [P.mean_depth(d) for d in obs.depth]
        shared = P.choose_frames(means, pre, None)
        np.testing.assert_array_equal(fixed[i]["frames"].numpy(), shared)
        np.testing.assert_array_equal(select_frames(obs.depth, pre, None), shared)
        np.testing.assert_array_equal(rand[i]["frames"].numpy(), P.choose_frames(means, pre, rand._rng(rec, 0)))
    fixed.set_epoch(3)
    np.testing.assert_array_equal(fixed[0]["frames"].numpy(), FailureDataset(data, split="all", preprocess=pre,
                                                                             draw="fixed")[0]["frames"].numpy())
    with pytest.raises(ValueError, match="draw must be one of"):
        FailureDataset(data, split="all", draw="centre")


def test_fixed_draw_takes_the_centres_of_equal_slices():
    np.testing.assert_array_equal(P.draw(np.arange(10, 18), 4, None), [11, 13, 15, 17])
    np.testing.assert_array_equal(P.draw(np.arange(3), 4, None), [0, 1, 1, 2])


def test_train_finetune_and_eval_feed_the_model_the_same_tensors(data, trained, tmp_path):
    res, out = trained
    det = FinoNetDetector(out / "best.pt")
    pre = det.preprocess
    test = CachedFailureDataset(data, split="test", preprocess=pre, draw="fixed")        # what train scored
    plain = FailureDataset(data, split="test", preprocess=pre, draw="fixed")             # uncached reader
    by_key = {(p["task"], p["bag"]): p["score"] for p in res["test_predictions"]}
    scores = []
    for i, rec in enumerate(test.episodes):
        item, ref = test[i], plain[i]
        obs, _ = load_episode(data, rec.task, rec.bag)
        got = det.inputs(obs, select_frames(obs.depth, pre, None))
        for m in ("rgb", "depth", "audio"):
            assert torch.equal(got[m], item[m]) and torch.equal(item[m], ref[m]), (rec.key, m)
        scores.append(det.predict(obs))
        assert scores[-1] == pytest.approx(by_key[(rec.task, rec.bag)], abs=1e-5)
    labels = [r.label for r in test.episodes]
    assert classification_metrics(np.array(labels), np.array(scores))["f1"] == res["test"]["overall"]["f1"]
    # fine-tuning reads its data with the checkpoint's preprocessing: the same tensors again
    ft = run(_opts(data, tmp_path / "ft", epochs=1, config="small", checkpoint=str(out / "best.pt")))
    assert ft["preprocess"] == res["preprocess"]


# ---- learning check -------------------------------------------------------------------------------

def test_learning_check_fires_on_a_model_fed_zeros(data, tmp_path, monkeypatch):
    import fino_sim.detector.train as T

    real_inputs = T.model_inputs
    monkeypatch.setattr(T, "model_inputs", lambda b, m, d: {k: torch.zeros_like(v)
                                                            for k, v in real_inputs(b, m, d).items()})
    with pytest.warns(LearningCheckWarning, match="accuracy .* within 0.05 of the majority class"):
        res = run(_opts(data, tmp_path / "zeros", epochs=3, learning_check_epoch=3, modalities=("audio",)))
    assert res["learning_check"]["warned"] is True and res["learning_check"]["epoch"] == 3
    entry = json.loads((tmp_path / "zeros" / "train_log.jsonl").read_text().splitlines()[2])
    assert "learning_warning" in entry and entry["train_eval_acc"] <= entry["majority_acc"] + 0.05


def test_learning_check_stays_quiet_on_a_model_that_learns(data, tmp_path, recwarn):
    res = run(_opts(data, tmp_path / "learns", epochs=6, learning_check_epoch=6, modalities=("audio",)))
    assert not [w for w in recwarn if issubclass(w.category, LearningCheckWarning)]
    check = res["learning_check"]
    assert check["warned"] is False and check["train_eval_accuracy"] >= check["majority_accuracy"] + 0.05
    assert res["train"]["overall"]["f1"] >= 0.9                  # the best epoch fits its training split
    assert {"train", "val", "test"} <= set(res)


# ---- frame cache ----------------------------------------------------------------------------------

def test_frame_cache_gives_the_reader_s_items_and_is_never_stale(data, tmp_path, monkeypatch):
    pre = preprocess_for(TINY)
    R.clear_frame_cache()
    plain = FailureDataset(data, split="val", preprocess=pre, seed=2, augment=P.AugmentConfig(jitter_p=1.0))
    cached = FailureDataset(data, split="val", preprocess=pre, seed=2, augment=P.AugmentConfig(jitter_p=1.0),
                            frame_cache=True)
    for epoch in (0, 1):
        plain.set_epoch(epoch)
        cached.set_epoch(epoch)
        for i in range(len(plain)):
            a, b = plain[i], cached[i]
            assert all(torch.equal(a[k], b[k]) for k in ("rgb", "depth", "audio", "frames"))
    reads = []
    real_read = R.read_rgb
    monkeypatch.setattr(R, "read_rgb", lambda p: reads.append(p) or real_read(p))
    cached[0]
    assert reads == []                                          # every frame of this epoch's draw is cached
    # a rewritten frame (new size and time) is read again
    copy = tmp_path / "copy"
    shutil.copytree(data, copy)
    ds = FailureDataset(copy, split="val", preprocess=pre, draw="fixed", frame_cache=True)
    before = ds[0]["rgb"].clone()
    rec, j = ds.episodes[0], int(ds[0]["frames"][0])
    from PIL import Image
    Image.fromarray(np.zeros((48, 48, 3), np.uint8)).save(rec.rgb[j])
    os.utime(rec.rgb[j], ns=(rec.rgb[j].stat().st_atime_ns, rec.rgb[j].stat().st_mtime_ns + 10**9))
    after = ds[0]["rgb"]
    assert not torch.equal(before, after) and float(after[0].max()) == 0.0
    # the bound: a full cache serves what it holds and reads the rest
    R.clear_frame_cache()
    monkeypatch.setattr(R, "FRAME_CACHE_BYTES", 1)
    full = FailureDataset(data, split="val", preprocess=pre, draw="fixed", frame_cache=True)
    assert torch.equal(full[0]["rgb"], FailureDataset(data, split="val", preprocess=pre, draw="fixed")[0]["rgb"])
    assert R._FRAME_CACHE == {}


# ---- schedule -------------------------------------------------------------------------------------

def test_learning_rate_warms_up_then_decays_to_zero_at_the_cap():
    from dataclasses import replace

    cfg = replace(TINY, lr_schedule="cosine", warmup_epochs=2)
    rates = [lr_at(s, 100, 1.0, cfg, 10) for s in range(100)]
    assert rates[0] == pytest.approx(0.05) and rates[19] == pytest.approx(1.0)
    assert all(b <= a for a, b in zip(rates[19:], rates[20:], strict=False)) and rates[-1] < 0.01
    assert lr_at(50, 100, 1.0, TINY, 10) == 1.0                   # constant, no warm-up: the published recipe
    with pytest.raises(ValueError, match="lr_schedule"):
        replace(TINY, lr_schedule="step")


def test_the_small_config_is_the_recipe_the_sweep_chose():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "bench" / "recipe_sweep.py"
    spec = importlib.util.spec_from_file_location("recipe_sweep", path)
    sweep = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sweep)
    assert sweep.recipe_config("fnorm-flat") == FinoNetConfig.small()      # docs/detector.md says so
    assert sweep.recipe_config("norm-w1024").feature_norm is False          # the recipes before it stay as run
    assert sweep.recipe_config("published").n_windows == 3500


def test_feature_norm_standardises_the_visual_feature_and_leaves_old_configs_alone(tmp_path):
    # no dropout, so that two train-mode passes see the same activations
    cfg = FinoNetConfig(**{**TINY.to_dict(), "feature_norm": True, "visual_feature": "flatten", "dropout": 0.0})
    torch.manual_seed(0)
    model = FinoNet(cfg, ("rgb", "depth"))
    norm = model.vision.feature_norm
    assert isinstance(norm, torch.nn.BatchNorm1d) and norm.num_features == cfg.vision_features()
    x = torch.rand(6, cfg.n_frames, 4, cfg.image_size, cfg.image_size)
    model.train()
    with torch.no_grad():
        feat = model.vision(x)
        model.vision.feature_norm = torch.nn.Identity()
        raw = model.vision(x)
    # batch norm in train mode at initialisation: each feature minus its batch mean over sqrt(batch variance + eps)
    want = (raw - raw.mean(0)) / torch.sqrt(raw.var(0, unbiased=False) + norm.eps)
    assert torch.allclose(feat, want, atol=1e-4)
    assert raw.std(0).mean() < 0.1 * feat.std(0).mean()        # the raw convLSTM feature barely varies
    # a training batch of one (a split of 9 in batches of 8 ends with one) is normalised with the running statistics
    model.vision.feature_norm = norm
    running = norm.running_mean.clone()
    out = model.vision(x[:1])
    model.fusion(out).sum().backward()
    assert torch.equal(norm.running_mean, running)
    with torch.no_grad():
        model.vision.feature_norm = torch.nn.Identity()
        one = model.vision(x[:1])
    want = (one - running) / torch.sqrt(norm.running_var + norm.eps) * norm.weight + norm.bias
    assert torch.allclose(out, want, atol=1e-5)
    with pytest.raises(ValueError, match="feature_norm must be True or False"):
        FinoNetConfig(**{**TINY.to_dict(), "feature_norm": 1})
    # off (the default): no parameter is added and the config dict does not name the field
    plain = FinoNet(TINY, ("rgb", "depth"))
    assert "feature_norm" not in TINY.to_dict() and not any("feature_norm" in k for k in plain.state_dict())
    assert cfg.to_dict()["feature_norm"] is True and FinoNetConfig.from_dict(cfg.to_dict()) == cfg


def test_train_s_command_line_defaults_are_the_recipe_s_cap_and_patience():
    from fino_sim.cli import build_parser

    args = build_parser().parse_args(["train", "--data", "d", "--out", "o"])
    opts = TrainOptions(data="d", out="o")
    assert (args.epochs, args.patience) == (opts.epochs, opts.patience) == (60, 15)
