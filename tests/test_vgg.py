"""VGG16 in the project (torchvision's key names and shapes), loading torchvision-format weight files and their
errors, the VGG16 -> FINO-Net-F / VGG-baseline weight map (which tensors are copied where, which are frozen), the
variants' configs, checkpoints and training options, and ``fino-sim train --variant``."""
import json
from dataclasses import replace

import pytest
import torch
from test_table1 import make_tiny_dataset

from fino_sim.cli import main
from fino_sim.detector import FinoNet, FinoNetConfig, VGGWeightsError, init_from_vgg, load_vgg16_weights
from fino_sim.detector.checkpoint import load_checkpoint, save_checkpoint
from fino_sim.detector.model import check_variant, model_name
from fino_sim.detector.train import TrainOptions, apply_freeze
from fino_sim.detector.vgg import VGG16, random_vgg16_state

#: torchvision's vgg16().features: (index, out, in) of its 13 convolutions
TORCHVISION = ((0, 64, 3), (2, 64, 64), (5, 128, 64), (7, 128, 128), (10, 256, 128), (12, 256, 256), (14, 256, 256),
               (17, 512, 256), (19, 512, 512), (21, 512, 512), (24, 512, 512), (26, 512, 512), (28, 512, 512))
#: small but VGG-mappable: filters 8/16/16 as the small config, 2 frames of 40 px, few audio windows
TINY = FinoNetConfig(name="tiny", image_size=40, n_first=1, n_last=1, vision_filters=(8, 16, 16), visual_feature="pool",
                     n_windows=40, audio_kernel=8, audio_filters=(5, 7), audio_fc=9, fusion_width=11, batch_size=2)


@pytest.fixture(scope="module")
def vgg_state():
    return random_vgg16_state(0)


def _inputs(cfg, mods, b=2):
    g = torch.Generator().manual_seed(1)
    s, t = cfg.image_size, cfg.n_frames
    x = {"rgb": torch.rand(b, t, 3, s, s, generator=g), "depth": torch.rand(b, t, 1, s, s, generator=g),
         "audio": torch.randn(b, cfg.n_mfcc, cfg.n_windows, generator=g)}
    return {m: x[m] for m in mods}


# ---- VGG16 and its weight files -----------------------------------------------------------------

def test_vgg16_has_torchvisions_keys_and_shapes():
    m = VGG16()
    state = m.state_dict()
    want = {}
    for i, out, cin in TORCHVISION:
        want[f"features.{i}.weight"] = (out, cin, 3, 3)
        want[f"features.{i}.bias"] = (out,)
    assert list(state) == list(want) and {k: tuple(v.shape) for k, v in state.items()} == want
    assert sum(v.numel() for v in state.values()) == 14_714_688        # torchvision's vgg16().features
    assert isinstance(m.features[30], torch.nn.MaxPool2d) and len(m.features) == 31
    assert m(torch.zeros(1, 3, 64, 64)).shape == (1, 512, 2, 2)


def test_load_reads_a_full_torchvision_state_dict(tmp_path, vgg_state):
    full = dict(vgg_state)
    full["classifier.0.weight"] = torch.zeros(4, 3)           # classifier.* is ignored (torchvision's is 4096 x 25088)
    full["classifier.6.bias"] = torch.zeros(2)
    path = tmp_path / "vgg16.pth"
    torch.save(full, path)
    got = load_vgg16_weights(path)
    assert list(got) == list(vgg_state) and all(torch.equal(got[k], vgg_state[k]) for k in got)


@pytest.mark.parametrize("case, match", [
    ("missing", "vgg16.pth does not exist"),
    ("garbage", "vgg16.pth is unreadable"),
    ("not_dict", "holds a list; expected a torchvision vgg16 state dict"),
    ("lacks_key", "vgg16.pth is not a torchvision vgg16 state dict: missing features.28.bias"),
    ("shape", r"features.0.weight has shape \(64, 4, 3, 3\); VGG16's is \(64, 3, 3, 3\)"),
    ("bn", "unexpected features.1.running_mean .*a vgg16_bn file"),
])
def test_load_errors_name_the_file_and_the_key(tmp_path, vgg_state, case, match):
    path = tmp_path / "vgg16.pth"
    state = dict(vgg_state)
    if case == "garbage":
        path.write_bytes(b"not a torch file")
    elif case == "not_dict":
        torch.save([1, 2], path)
    elif case != "missing":
        if case == "lacks_key":
            del state["features.28.bias"]
        elif case == "shape":
            state["features.0.weight"] = torch.zeros(64, 4, 3, 3)
        else:
            state["features.1.running_mean"] = torch.zeros(64)
        torch.save(state, path)
    with pytest.raises(VGGWeightsError, match=match):
        load_vgg16_weights(path)


# ---- the weight map ------------------------------------------------------------------------------

def test_pretrained_map_copies_sliced_vgg_convs(vgg_state):
    cfg = replace(TINY, variant="pretrained")
    torch.manual_seed(0)
    model = FinoNet(cfg, ("rgb", "depth"))
    before = {k: v.clone() for k, v in model.state_dict().items()}
    report = init_from_vgg(model, vgg_state)
    sd = model.state_dict()

    def w(i):
        return vgg_state[f"features.{i}.weight"], vgg_state[f"features.{i}.bias"]

    # block b's convs <- VGG block b's first two convs, first filters / input channels
    for b, (first, second) in enumerate(((0, 2), (5, 7), (10, 12))):
        for j, src in enumerate((first, second)):
            tgt = sd[f"vision.blocks.{b}.convs.{j}.0.weight"]
            ws, bs = w(src)
            o, i = tgt.shape[:2]
            assert torch.equal(tgt, ws[:o, :i]), (b, j)
            assert torch.equal(sd[f"vision.blocks.{b}.convs.{j}.0.bias"], bs[:o])
    # depth branch: the same map, its one input channel the mean of VGG's RGB filters
    ws, _ = w(0)
    assert torch.allclose(sd["depth_vision.blocks.0.convs.0.0.weight"], ws[:8].mean(dim=1, keepdim=True))
    assert torch.equal(sd["depth_vision.blocks.1.convs.0.0.weight"], sd["vision.blocks.1.convs.0.0.weight"])
    # convLSTM b: the candidate gate's input kernels <- VGG block b+1's first conv; i/f/o and hidden kernels untouched
    for b, src in enumerate((5, 10, 17)):
        key = f"vision.blocks.{b}.lstm.cell.gates.weight"
        gates, h = sd[key], cfg.vision_filters[b]
        cin = h
        ws, bs = w(src)
        assert torch.equal(gates[3 * h:, :cin], ws[:h, :cin])
        assert torch.equal(sd[f"vision.blocks.{b}.lstm.cell.gates.bias"][3 * h:], bs[:h])
        assert torch.equal(gates[:3 * h], before[key][:3 * h]) and torch.equal(gates[:, cin:], before[key][:, cin:])
    # batch norms, audio-free fusion: default init
    assert torch.equal(sd["vision.blocks.0.convs.0.1.weight"], before["vision.blocks.0.convs.0.1.weight"])
    assert ("vision.blocks.0.convs.0.0.weight", "features.0[:8, :3]") in report.copied
    assert ("vision.blocks.2.convs.1.0.weight", "features.12[:16, :16]") in report.copied
    assert len(report.copied) == 18          # 2 branches x 3 blocks x (2 convs + 1 convLSTM)


def test_map_keeps_default_init_where_shapes_do_not_allow(vgg_state):
    cfg = replace(TINY, variant="pretrained", vision_filters=(8, 16, 300), image_size=48)    # 300 > VGG block 3's 256
    torch.manual_seed(0)
    model = FinoNet(cfg, ("rgb",))
    before = {k: v.clone() for k, v in model.state_dict().items()}
    report = init_from_vgg(model, vgg_state)
    default = dict(report.default)
    for k in ("vision.blocks.2.convs.0.0.weight", "vision.blocks.2.convs.1.0.weight"):
        assert "wider than" in default[k] and torch.equal(model.state_dict()[k], before[k])
    assert "wider than features.17" in default["vision.blocks.2.lstm.cell.gates.weight[g, input]"]
    assert not torch.equal(model.state_dict()["vision.blocks.1.convs.0.0.weight"],
                           before["vision.blocks.1.convs.0.0.weight"])


def test_pretrained_freezes_all_but_the_last_convlstm(vgg_state):
    cfg = replace(TINY, variant="pretrained")
    torch.manual_seed(0)
    model = FinoNet(cfg, ("rgb", "depth", "audio"))
    init_from_vgg(model, vgg_state)
    trainable = {k for k, p in model.named_parameters() if p.requires_grad}
    for k, _ in model.named_parameters():
        frozen_part = k.startswith("vision.") and not k.startswith("vision.blocks.2.lstm.")
        assert (k not in trainable) == frozen_part, k
    params = apply_freeze(model, "none")                # fine-tuning's "none" keeps the variant's freeze
    assert {id(p) for p in params} == {id(p) for k, p in model.named_parameters() if k in trainable}
    before = {k: v.clone() for k, v in model.state_dict().items()}
    model.train()
    assert not model.vision.blocks[0].training and model.vision.blocks[2].lstm.training
    assert model.depth_vision.training and model.audio.training
    opt = torch.optim.Adam(params, lr=1e-2)
    loss = torch.nn.functional.cross_entropy(model(**_inputs(cfg, model.modalities)), torch.tensor([0, 1]))
    loss.backward()
    opt.step()
    after = model.state_dict()
    for k in before:
        changed = not torch.equal(before[k], after[k])
        if k.startswith("vision.") and not k.startswith("vision.blocks.2.lstm."):
            assert not changed, k                        # weights and batch-norm statistics alike
    for k in ("vision.blocks.2.lstm.cell.gates.weight", "depth_vision.blocks.0.convs.0.0.weight",
              "depth_vision.blocks.0.convs.0.1.running_mean"):
        assert not torch.equal(before[k], after[k]), k


def test_vgg_baseline_copies_vgg_and_trains_only_lstm_and_head(vgg_state):
    cfg = replace(TINY, variant="vgg", image_size=32, vgg_lstm=24)
    torch.manual_seed(0)
    model = FinoNet(cfg, ("rgb", "depth"))
    report = init_from_vgg(model, vgg_state)
    sd = model.state_dict()
    first = sd["vision.vgg.features.0.weight"]
    assert first.shape == (64, 4, 3, 3) and torch.equal(first[:, :3], vgg_state["features.0.weight"])
    assert torch.allclose(first[:, 3:], vgg_state["features.0.weight"].mean(dim=1, keepdim=True))
    assert torch.equal(sd["vision.vgg.features.28.weight"], vgg_state["features.28.weight"])
    assert len(report.copied) == 26 and not report.default
    depth_only = FinoNet(cfg, ("depth",))
    init_from_vgg(depth_only, vgg_state)
    assert depth_only.state_dict()["vision.vgg.features.0.weight"].shape == (64, 1, 3, 3)
    assert all(not p.requires_grad for p in model.vision.vgg.parameters())
    assert all(p.requires_grad for m in (model.vision.lstm, model.fusion) for p in m.parameters())
    assert model.vision.lstm.hidden_size == 24 and model.fusion[0].in_features == cfg.fused_size(model.modalities) == 24
    params = apply_freeze(model, "none")
    opt = torch.optim.Adam(params, lr=1e-2)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    model.train()
    logits = model(**_inputs(cfg, model.modalities))
    assert logits.shape == (2, 2)
    torch.nn.functional.cross_entropy(logits, torch.tensor([0, 1])).backward()
    opt.step()
    after = model.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before if k.startswith("vision.vgg."))
    assert not torch.equal(before["vision.lstm.weight_ih_l0"], after["vision.lstm.weight_ih_l0"])


# ---- configs, checkpoints, options ---------------------------------------------------------------

def test_variant_configs_names_and_checkpoints(tmp_path):
    small = FinoNetConfig.small()
    assert "variant" not in small.to_dict() and "vgg_lstm" not in small.to_dict()     # finonet dicts as before
    assert FinoNetConfig.from_dict(small.to_dict()) == small
    f = replace(small, variant="pretrained")
    assert f.to_dict()["variant"] == "pretrained" and FinoNetConfig.from_dict(f.to_dict()) == f
    feat = small.vision_features()
    assert f.fused_size(("rgb", "depth", "audio")) == 2 * feat + 16 and f.fused_size(("rgb", "audio")) == feat + 16
    v = replace(small, variant="vgg")
    assert v.fused_size(("rgb", "depth", "audio")) == 1024 + 16
    with pytest.raises(ValueError, match="too small for VGG16's five max-pools"):
        replace(v, image_size=24)
    with pytest.raises(ValueError, match="variant must be one of"):
        replace(small, variant="resnet")
    with pytest.raises(ValueError, match=r"'pretrained' does not take modalities depth; valid: rgb \(FINO-Net-F-RGB\)"):
        check_variant("pretrained", ("depth",))
    with pytest.raises(ValueError, match="'vgg' does not take modalities audio"):
        FinoNet(v, ("audio",))
    assert [model_name(x, m) for x, m in (("finonet", "rgb,depth,audio"), ("pretrained", "rgb,depth"),
                                          ("vgg", ("depth",)))] == ["FINO-Net-RGB-D-A", "FINO-Net-F-RGB-D", "VGG-D"]
    cfg = replace(TINY, variant="pretrained")
    model = FinoNet(cfg, ("rgb", "depth"))
    path = save_checkpoint(tmp_path / "f.pt", model)
    loaded, ckpt = load_checkpoint(path)
    assert loaded.config == cfg and ckpt["config"]["variant"] == "pretrained" and loaded.depth_vision is not None
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), loaded.state_dict().values(),
                                                 strict=True))
    assert {k for k, p in loaded.named_parameters() if not p.requires_grad} == \
        {k for k, p in model.named_parameters() if not p.requires_grad}


def test_train_options_check_variant_and_weights(tmp_path):
    base = dict(data=str(tmp_path), out=str(tmp_path / "run"))
    assert "variant" not in TrainOptions(**base, variant="finonet").fingerprint()      # finonet runs resume as before
    assert TrainOptions(**base, variant="vgg", modalities="depth").model_config().variant == "vgg"
    with pytest.raises(ValueError, match="vgg_weights applies to the pretrained and vgg variants"):
        TrainOptions(**base, vgg_weights="w.pth")
    with pytest.raises(ValueError, match="does not take modalities audio"):
        TrainOptions(**base, variant="pretrained", modalities="audio")
    with pytest.raises(ValueError, match="fine-tuning takes the model"):
        TrainOptions(**base, checkpoint="x.pt", variant="vgg")
    with pytest.raises(ValueError, match="conflicts with the config's variant 'vgg'"):
        TrainOptions(**base, config=replace(FinoNetConfig.small(), variant="vgg"), variant="pretrained")
    with pytest.raises(ValueError, match="train_episodes must be a positive integer"):
        TrainOptions(**base, train_episodes=0)


def test_cli_trains_a_pretrained_variant_with_random_vgg_weights(tmp_path, capsys):
    data = make_tiny_dataset(tmp_path / "data")
    out = tmp_path / "run"
    argv = ["train", "--data", str(data), "--out", str(out), "--modalities", "rgb", "--variant", "pretrained",
            "--epochs", "1", "--threads", "1", "--no-progress"]
    assert main(argv) == 0
    assert "test [FINO-Net-F-RGB, random VGG weights]: weighted F1" in capsys.readouterr().out
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["vgg_weights"] is None and metrics["variant"] == "pretrained"
    assert metrics["model_name"] == "FINO-Net-F-RGB" and metrics["vgg_init"]["copied"] == 9
    missing = ["train", "--data", str(data), "--out", str(tmp_path / "r2"), "--modalities", "rgb,depth",
               "--variant", "vgg", "--vgg-weights", str(tmp_path / "none.pth")]
    assert main(missing) == 2
    assert "none.pth does not exist" in capsys.readouterr().err


def test_expected_variant_differs_from_a_finonet_checkpoint(tmp_path):
    """A variant left out of the stored config dict (its default) still counts in the expected-config check."""
    from dataclasses import replace

    from fino_sim.detector.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
    from fino_sim.detector.model import FinoNet, FinoNetConfig

    cfg = FinoNetConfig.small()
    path = save_checkpoint(tmp_path / "m.pt", FinoNet(cfg, ("rgb",)))
    with pytest.raises(CheckpointError, match=r"variant: checkpoint 'finonet', expected 'vgg'"):
        load_checkpoint(path, config=replace(cfg, variant="vgg"))
