"""FINO-Net model and checkpoints: shapes, sizes, dropout, determinism, overfitting, round trips, mismatches."""
import itertools
from dataclasses import replace

import pytest
import torch
from torch import nn

from fino_sim.detector import CheckpointError, FinoNet, FinoNetConfig, load_checkpoint, save_checkpoint
from fino_sim.detector.checkpoint import check_preprocess, preprocess_for

# 40x40 frames are the smallest that leave a 1x1 map after three unpadded blocks (40 -> 18 -> 7 -> 1)
TINY = FinoNetConfig(name="tiny", image_size=40, vision_filters=(4, 6, 8), visual_feature="flatten",
                     n_windows=80, audio_kernel=8, audio_filters=(5, 7), audio_fc=9, fusion_width=11)
ALL_SETS = [mods for k in (1, 2, 3) for mods in itertools.combinations(("rgb", "depth", "audio"), k)]


@pytest.fixture(autouse=True)
def one_thread():
    """One torch thread: on a 2-core machine shared with other work, two threads wait on each other (30x slower)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _inputs(cfg, b=2, seed=0, mods=("rgb", "depth", "audio")):
    g = torch.Generator().manual_seed(seed)
    s, t = cfg.image_size, cfg.n_frames
    x = {"rgb": torch.rand(b, t, 3, s, s, generator=g), "depth": torch.rand(b, t, 1, s, s, generator=g),
         "audio": 100 * torch.randn(b, cfg.n_mfcc, cfg.n_windows, generator=g)}
    return {m: x[m] for m in mods}


@pytest.mark.parametrize("mods", ALL_SETS, ids="+".join)
def test_output_shape_for_every_modality_set(mods):
    torch.manual_seed(0)
    model = FinoNet(TINY, mods).eval()
    out = model(**_inputs(TINY, b=3, mods=mods))
    assert out.shape == (3, 2) and out.dtype == torch.float32 and torch.isfinite(out).all()
    assert model.modalities == tuple(m for m in ("rgb", "depth", "audio") if m in mods)


def test_fused_size_follows_the_config():
    assert TINY.vision_sizes() == [18, 7, 1]
    assert TINY.fused_size() == 8 * 1 * 1 + 7
    big = replace(TINY, image_size=48, vision_filters=(4, 6, 10))       # 48 -> 22 -> 9 -> 2
    assert big.vision_sizes() == [22, 9, 2] and big.fused_size() == 10 * 4 + 7
    pooled = replace(big, visual_feature="pool")
    assert pooled.fused_size() == 10 + 7 and pooled.fused_size(("rgb",)) == 10 and pooled.fused_size(("audio",)) == 7
    for cfg in (big, pooled):
        for mods in (("rgb", "depth", "audio"), ("depth",), ("rgb", "audio")):
            first_fc = FinoNet(cfg, mods).fusion[0]
            assert first_fc.in_features == cfg.fused_size(mods) and first_fc.out_features == cfg.fusion_width
    audio_only = FinoNet(TINY, ("audio",)).fusion
    assert (audio_only[0].in_features, audio_only[0].out_features) == (7, TINY.audio_fc)
    paper = FinoNetConfig.paper()
    assert paper.vision_sizes() == [110, 53, 24] and paper.fused_size() == 128 * 24 * 24 + 64


def test_paper_parameter_count():
    with torch.device("meta"):      # shapes without storage: the 79 M weights are counted, never allocated or drawn
        model = FinoNet(FinoNetConfig.paper())
    n = sum(p.numel() for p in model.parameters())
    parts = model.branch_parameters()
    assert abs(n - 79.0e6) / 79.0e6 < 0.01, n
    assert abs(parts["vision"] - 3.21e6) / 3.21e6 < 0.01, parts
    assert abs(parts["audio"] - 0.17e6) / 0.17e6 < 0.02, parts     # 0.17 M is given to two digits
    assert abs(model.fusion[0].weight.numel() + model.fusion[0].bias.numel() - 75.6e6) / 75.6e6 < 0.01
    with torch.device("meta"):
        small = FinoNet(FinoNetConfig.small())
    assert sum(p.numel() for p in small.parameters()) < 1e6


def test_dropout_modules_where_the_paper_puts_them():
    model = FinoNet(TINY)
    blocks = model.vision.blocks
    # block 1: none after its first conv, one after the second and after its convLSTM
    assert not any(isinstance(m, nn.Dropout) for m in blocks[0].convs[0])
    assert isinstance(blocks[0].convs[1][-1], nn.Dropout) and isinstance(blocks[0].lstm_dropout, nn.Dropout)
    assert isinstance(blocks[1].convs[0][-1], nn.Dropout) and isinstance(blocks[1].lstm_dropout, nn.Dropout)
    assert isinstance(blocks[2].convs[1][-1], nn.Dropout) and isinstance(blocks[2].lstm_dropout, nn.Identity)
    drops = [m for m in model.modules() if isinstance(m, nn.Dropout)]
    assert len(drops) == 2 + 3 + 2 + 2 + 1      # vision blocks 1-3, audio convs, fusion FC
    assert all(d.p == 0.4 for d in drops)
    assert not any(isinstance(m, nn.Dropout) for m in model.fusion[-1:])      # none after the logits


def test_eval_is_deterministic_and_train_is_not():
    torch.manual_seed(1)
    model = FinoNet(TINY)
    x = _inputs(TINY, b=4)
    model.eval()
    with torch.no_grad():
        a, b = model(**x), model(**x)
    assert torch.equal(a, b)
    model.train()
    with torch.no_grad():
        c, d = model(**x), model(**x)
    assert not torch.equal(c, d)        # dropout on in train mode


def test_missing_extra_and_misshapen_inputs_are_named():
    model = FinoNet(TINY, ("rgb", "audio"))
    x = _inputs(TINY)
    with pytest.raises(ValueError, match="built for rgb, audio; got depth too"):
        model(**x)
    with pytest.raises(ValueError, match="audio not given"):
        model(rgb=x["rgb"])
    bad = _inputs(replace(TINY, image_size=48))
    expect = r"rgb has shape \(2, 8, 3, 48, 48\).*expects \(B, 8, 3, 40, 40\).*image_size 40"
    with pytest.raises(ValueError, match=expect):
        model(rgb=bad["rgb"], audio=x["audio"])
    with pytest.raises(ValueError, match="audio has shape"):
        model(rgb=x["rgb"], audio=x["audio"][:1])           # batch sizes differ
    with pytest.raises(ValueError, match="unknown modality 'sound'"):
        FinoNet(TINY, ("rgb", "sound"))
    with pytest.raises(ValueError, match="non-empty"):
        FinoNet(TINY, ())


@pytest.mark.parametrize("field, value, match", [
    ("image_size", 30, "too small"), ("n_windows", 10, "too short"), ("dropout", 1.0, "dropout"),
    ("visual_feature", "max", "visual_feature"), ("vision_filters", (), "empty"), ("lr", 0.0, "lr"),
    ("audio_filters", (4,), "two filter"), ("batch_size", 0, "batch_size"),
])
def test_config_validation(field, value, match):
    with pytest.raises(ValueError, match=match):
        replace(TINY, **{field: value})


def test_tiny_batch_overfits_to_near_zero_loss():
    """Every branch learns: 4 clips of 2 frames (one convLSTM step after the first) are fitted exactly.

    The loss falls below 0.01 by step 9-17 (torch seeds 0-7 measured); 40 steps leave the batch-norm running
    statistics time to follow, so the eval-mode loss is as low (at most 0.002 on those seeds).
    """
    torch.manual_seed(0)
    cfg = replace(TINY, dropout=0.0, n_first=1, n_last=1)
    model = FinoNet(cfg)
    x = _inputs(cfg, b=4, seed=3)
    y = torch.tensor([0, 1, 1, 0])
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    for _ in range(40):
        opt.zero_grad()
        loss = nn.functional.cross_entropy(model(**x), y)
        loss.backward()
        opt.step()
    assert loss.item() < 0.01
    model.eval()
    with torch.no_grad():
        assert nn.functional.cross_entropy(model(**x), y).item() < 0.05


def test_checkpoint_round_trip(tmp_path):
    torch.manual_seed(0)
    model = FinoNet(TINY, ("depth", "audio"))
    model.train()
    with torch.no_grad():
        model(**_inputs(TINY, b=4, mods=("depth", "audio")))       # moves the batch-norm statistics
    path = save_checkpoint(tmp_path / "m.pt", model, epoch=3, note="x")
    assert [p.name for p in tmp_path.iterdir()] == ["m.pt"]            # no temporary file left
    loaded, ckpt = load_checkpoint(path)
    assert not loaded.training and loaded.modalities == ("depth", "audio")
    assert ckpt["config"] == TINY.to_dict() and ckpt["modalities"] == ("depth", "audio")
    assert ckpt["preprocess"] == preprocess_for(TINY).to_dict() and ckpt["epoch"] == 3 and ckpt["note"] == "x"
    assert ckpt["preprocess"]["image_size"] == 40 and ckpt["preprocess"]["n_windows"] == 80
    assert isinstance(ckpt["fino_sim_version"], str)
    x = _inputs(TINY, mods=("depth", "audio"), seed=5)
    model.eval()
    with torch.no_grad():
        assert torch.equal(model(**x), loaded(**x))


def test_mismatched_checkpoints_fail_clearly(tmp_path):
    model = FinoNet(TINY)
    path = save_checkpoint(tmp_path / "m.pt", model)
    with pytest.raises(CheckpointError, match=r"another config: image_size: checkpoint 40, expected 48"):
        load_checkpoint(path, config=replace(TINY, image_size=48))
    with pytest.raises(CheckpointError, match="trained on rgb, depth, audio; expected rgb"):
        load_checkpoint(path, modalities=("rgb",))
    ckpt = torch.load(path, weights_only=True)
    del ckpt["state_dict"]["audio.conv1.weight"]
    ckpt["state_dict"]["extra.weight"] = torch.zeros(1)
    ckpt["state_dict"]["fusion.3.bias"] = torch.zeros(3)
    torch.save(ckpt, tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match=r"missing weights audio\.conv1\.weight.*unexpected weights extra\.weight"
                                              r".*fusion\.3\.bias: checkpoint shape \(3,\), model shape \(2,\)"):
        load_checkpoint(tmp_path / "bad.pt")
    ckpt = torch.load(path, weights_only=True)
    ckpt["config"]["n_hidden"] = 3
    torch.save(ckpt, tmp_path / "field.pt")
    with pytest.raises(CheckpointError, match="n_hidden"):
        load_checkpoint(tmp_path / "field.pt")
    (tmp_path / "trunc.pt").write_bytes(path.read_bytes()[:200])
    with pytest.raises(CheckpointError, match="unreadable"):
        load_checkpoint(tmp_path / "trunc.pt")
    torch.save({"weights": 1}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="not a fino-sim FINO-Net checkpoint"):
        load_checkpoint(tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "none.pt")


def test_preprocess_mismatch_names_the_fields():
    pre = preprocess_for(TINY)
    check_preprocess(pre, preprocess_for(TINY))
    with pytest.raises(CheckpointError, match=r"image_size: checkpoint 40, the data's preprocessing 64"):
        check_preprocess(pre, replace(pre, image_size=64))
