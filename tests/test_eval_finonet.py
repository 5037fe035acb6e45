"""FINO-Net behind the bench: the adapter's inputs equal FailureDataset's on the same episode and frames, and a
checkpoint goes through ``evaluate`` (whole, partial and faulty observations)."""
from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from fino_sim.data import FailureDataset, SkippedBagsWarning, load_episode
from fino_sim.data.preprocess import PreprocessConfig
from fino_sim.eval.finonet import observation_inputs, select_frames


@pytest.fixture(scope="module")
def gen_root(datasets):
    """make_generated_like_fixture's defaults, shared by the session (conftest.py): read, never changed."""
    return datasets.generated().root


def _dataset(root, cfg, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SkippedBagsWarning)
        return FailureDataset(root, split="all", preprocess=cfg, **kw)


@pytest.mark.parametrize("image_size", [64, None])
def test_adapter_inputs_equal_the_dataset_item_on_the_same_frames(gen_root, image_size):
    # without recorded phases the dataset picks frames as the adapter does (depth filter, equal thirds)
    cfg = PreprocessConfig(use_recorded_phases=False, image_size=image_size)
    ds = _dataset(gen_root, cfg)
    assert len(ds) == 8
    for i, rec in enumerate(ds.episodes):
        item = ds[i]
        obs, _ = load_episode(gen_root, rec.task, rec.bag)
        got = observation_inputs(obs, item["frames"].numpy(), ("rgb", "depth", "audio"), cfg)
        for key in ("rgb", "depth", "audio"):
            assert got[key].dtype == item[key].dtype and torch.equal(got[key], item[key]), (rec.key, key)
        # and the adapter's own frame choice, given the dataset's generator, is the dataset's choice
        frames = select_frames(obs.depth, cfg, ds._rng(rec, 0))
        np.testing.assert_array_equal(frames, item["frames"].numpy())


def test_adapter_inputs_equal_the_dataset_item_on_real_640x480_frames(datasets):
    fx = datasets.real()
    cfg = PreprocessConfig(image_size=64)
    ds = _dataset(fx.root, cfg)
    rec = next(r for r in ds.episodes if r.key == "push/3")
    item = ds[ds.episodes.index(rec)]
    obs, _ = load_episode(fx.root, "push", 3)
    got = observation_inputs(obs, item["frames"].numpy(), ("rgb", "depth", "audio"), cfg)
    assert got["rgb"].shape == (8, 3, 64, 64)
    for key in ("rgb", "depth", "audio"):
        assert torch.equal(got[key], item[key]), key


def test_partial_frames_come_from_what_was_seen(gen_root):
    obs, _ = load_episode(gen_root, "place", 1)
    cfg = PreprocessConfig(image_size=64)
    seen = obs.until(0.75)                          # 8 of 16 frames
    for seed in range(20):
        frames = select_frames(seen.depth, cfg, np.random.default_rng(seed))
        assert len(frames) == 8 and frames.max() < len(seen.timestamps)
        assert np.all(np.diff(frames[:4]) >= 0) and np.all(np.diff(frames[4:]) >= 0)
    short = obs.until(0.1)                           # 2 frames: every draw comes from them
    assert select_frames(short.depth, cfg, np.random.default_rng(0)).max() <= 1


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    from fino_sim.detector import FinoNet, FinoNetConfig
    from fino_sim.detector.checkpoint import preprocess_for, save_checkpoint

    torch.manual_seed(0)
    cfg = FinoNetConfig.small()
    model = FinoNet(cfg, ("rgb", "depth", "audio"))
    path = tmp_path_factory.mktemp("ckpt") / "best.pt"
    save_checkpoint(path, model, preprocess=preprocess_for(cfg))
    return path


def test_checkpoint_through_the_bench(gen_root, checkpoint, tmp_path):
    from fino_sim.eval import EvalConfig, evaluate, load_detector, write_report

    det, ident = load_detector(str(checkpoint), device="cpu")
    assert ident["kind"] == "checkpoint" and ident["predict_partial"] and len(ident["sha256"]) == 64
    obs, _ = load_episode(gen_root, "place", 1)
    p = det.predict(obs)
    assert 0.0 <= p <= 1.0 and det.predict(obs) == p                      # eval() and a fixed draw: repeatable
    rng = np.random.default_rng(3)
    a = det.predict_partial(obs.until(1.0), 1.0, rng)
    assert a == det.predict_partial(obs.until(1.0), 1.0, np.random.default_rng(3))
    for t in (1.0, 1.5, 1.0):               # the adapter keeps the last MFCCs: never those of another waveform
        seen = obs.until(t)
        frames = select_frames(seen.depth, det.preprocess, np.random.default_rng(0))
        got, ref = det.inputs(seen, frames), observation_inputs(seen, frames, det.modalities, det.preprocess)
        assert set(got) == set(ref) and all(torch.equal(got[k], ref[k]) for k in ref)
    report = evaluate(det, gen_root, EvalConfig(online_steps=2, samplings=2, faults="all"), identity=ident)
    assert report["counts"]["scored"] == 8 and not report["failed"]
    assert report["online"]["available"] and report["online"]["calls"] == "predict_partial"
    assert set(report["faults"]["per_fault"]) == {"audio_off", "depth_off", "occlude", "noise"}
    written = write_report(report, tmp_path / "out")
    assert "FINO-Net (best.pt, rgb+depth+audio)" in written["md"].read_text()


def test_checkpoint_without_audio_needs_none(gen_root, tmp_path):
    from fino_sim.detector import FinoNet, FinoNetConfig
    from fino_sim.detector.checkpoint import preprocess_for, save_checkpoint
    from fino_sim.eval import load_detector

    cfg = FinoNetConfig.small()
    path = save_checkpoint(tmp_path / "v.pt", FinoNet(cfg, ("rgb", "depth")), preprocess=preprocess_for(cfg))
    det, ident = load_detector(str(path))
    obs, _ = load_episode(gen_root, "place", 2)
    assert ident["modalities"] == ["rgb", "depth"] and 0.0 <= det.predict(obs.replace(audio=None)) <= 1.0
