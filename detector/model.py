"""FINO-Net (Inceoglu et al.): a vision branch of conv + convLSTM blocks on early-fused RGB-D frames, an audio
branch of convolutions on MFCCs, late fusion by concatenation and fully connected layers.

Sizes follow the paper (Sec. III-C/D) and the reference model's parameter count (79.0 M at 224x224):

- vision: per block, conv 3x3 -> BN -> ReLU -> conv 3x3 -> BN -> ReLU -> max-pool /2 -> convLSTM 3x3, filters
  64 / 128 / 128; unpadded convolutions (224 -> 222 -> 220 -> 110 -> ... -> 24), so the last convLSTM's last
  hidden state is 128 x 24 x 24 = 73 728 features when flattened;
- audio: conv over (all MFCCs x 32 windows) -> BN -> ReLU, conv 32 windows -> BN -> ReLU, max over time: 64
  features; audio alone adds one FC of 64 (FINO-Net-A);
- fusion: concatenation -> FC (1024) -> ReLU -> FC (2 classes).

Dropout (``nn.Dropout``, so ``eval()`` turns it off) follows every conv, convLSTM and hidden FC layer except
the first conv of block 1 and the last convLSTM of block 3 ("central dropout", Sec. III-D). The classifier
layer has no dropout after it: it outputs the logits.

``FinoNetConfig.variant`` selects one of the paper's Table I model families (``docs/detector_variants.md``):

- ``finonet``: the model above (FINO-Net-RGB ... FINO-Net-RGB-D-A);
- ``pretrained``: the FINO-Net-F rows. The RGB visual branch is meant to be initialized from VGG16
  (:func:`fino_sim.detector.vgg.init_from_vgg`) and is frozen except its last convLSTM; with depth, a second,
  trainable visual branch reads the depth frames and the two are late-fused (concatenated);
- ``vgg``: the VGG baselines. VGG16's convolutions (frozen) turn each frame into a 512-d feature (global average
  pool), an LSTM (``vgg_lstm`` = 1024 wide) runs over the frames and its last hidden state is the visual feature.

Frozen parameters have ``requires_grad`` False and their modules stay in ``eval()`` mode when the model trains
(batch-norm statistics and dropout as in inference), as a Keras layer with ``trainable=False`` does. The
``pretrained`` and ``vgg`` variants normalize their frames with the ImageNet statistics VGG16 was trained on.
Weights are never loaded in ``__init__``.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Optional, Sequence

import torch
from torch import nn

from .vgg import DEPTH_MEAN, DEPTH_STD, FEATURES, IMAGENET_MEAN, IMAGENET_STD, MIN_IMAGE, VGG16

MODALITIES = ("rgb", "depth", "audio")
VISUAL_FEATURES = ("flatten", "pool")
VARIANTS = ("finonet", "pretrained", "vgg")
#: the modality sets the paper trains each variant on (F-D, F-A and VGG-A are not in it: VGG16's ImageNet
#: features do not fit depth alone or audio); finonet takes any non-empty set.
VARIANT_MODALITIES = {
    "pretrained": (("rgb",), ("rgb", "depth"), ("rgb", "depth", "audio")),
    "vgg": (("rgb",), ("depth",), ("rgb", "depth"), ("rgb", "depth", "audio")),
}
#: config fields that a config dict leaves out at their defaults, so a finonet config (and its checkpoints)
#: reads and writes exactly as before the variants existed
VARIANT_DEFAULTS = {"variant": "finonet", "vgg_lstm": 1024}
#: the training-recipe fields, likewise left out at these defaults (the published recipe: constant learning rate,
#: no warm-up, unweighted loss, PyTorch's default gate initialisation), so older checkpoints still read
RECIPE_DEFAULTS = {"lr_schedule": "constant", "warmup_epochs": 0, "class_balance": False, "forget_bias": 0.0,
                   "feature_norm": False}
OPTIONAL_DEFAULTS = {**VARIANT_DEFAULTS, **RECIPE_DEFAULTS}
LR_SCHEDULES = ("constant", "cosine")
_SHORT = {"rgb": "RGB", "depth": "D", "audio": "A"}


def canonical_modalities(modalities) -> tuple[str, ...]:
    """``modalities`` (a name, names or a comma list) in MODALITIES order; raises on unknown or repeated ones."""
    mods = (modalities,) if isinstance(modalities, str) else tuple(modalities)
    mods = tuple(m.strip() for part in mods for m in str(part).split(",") if m.strip())
    for m in mods:
        if m not in MODALITIES:
            raise ValueError(f"unknown modality {m!r}; valid: {', '.join(MODALITIES)}")
    if not mods or len(set(mods)) != len(mods):
        raise ValueError(f"modalities must be a non-empty set of {', '.join(MODALITIES)}, got {modalities!r}")
    return tuple(m for m in MODALITIES if m in mods)


def check_variant(variant: str, modalities) -> tuple[str, ...]:
    """The canonical modalities, after checking ``variant`` is known and the paper trains it on them."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; valid variants: {', '.join(VARIANTS)}")
    mods = canonical_modalities(modalities)
    allowed = VARIANT_MODALITIES.get(variant)
    if allowed is not None and mods not in allowed:
        valid = "; ".join(f"{'+'.join(a)} ({model_name(variant, a)})" for a in allowed)
        raise ValueError(f"variant {variant!r} does not take modalities {'+'.join(mods)}; valid: {valid}")
    return mods


def model_name(variant: str, modalities) -> str:
    """The paper's Table I name: FINO-Net-RGB-D-A, FINO-Net-F-RGB-D, VGG-RGB-D, ..."""
    mods = canonical_modalities(modalities)
    prefix = {"finonet": "FINO-Net", "pretrained": "FINO-Net-F", "vgg": "VGG"}[variant]
    return prefix + "-" + "-".join(_SHORT[m] for m in mods)


def _check_int(name: str, value, minimum: int = 1) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"FinoNetConfig.{name} must be an integer >= {minimum}, got {value!r}")


def _check_number(name: str, value, lo: float, hi: Optional[float] = None, lo_open: bool = False) -> None:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    ok = ok and (value > lo if lo_open else value >= lo) and (hi is None or value <= hi)
    if not ok:
        bound = f"{'>' if lo_open else '>='} {lo}" + (f" and <= {hi}" if hi is not None else "")
        raise ValueError(f"FinoNetConfig.{name} must be a number {bound}, got {value!r}")


@dataclass
class FinoNetConfig:
    """Every size of FINO-Net and its optimizer settings. :meth:`paper` and :meth:`small` are the named configs.

    ``n_first + n_last`` frames of ``image_size`` x ``image_size`` and ``n_mfcc`` x ``n_windows`` MFCCs are the
    input (the preprocessing is built from these fields). ``visual_feature``: "flatten" (the paper: the last
    hidden state flattened) or "pool" (its spatial mean, one value per filter). The fused width is computed
    from the sizes (:meth:`fused_size`), never given. ``variant`` (see the module docstring) and ``vgg_lstm``
    (the VGG baseline's LSTM width) are left out of :meth:`to_dict` at their defaults.
    """

    name: str = "paper"
    image_size: int = 224
    n_first: int = 4
    n_last: int = 4
    vision_filters: tuple[int, ...] = (64, 128, 128)
    conv_kernel: int = 3
    lstm_kernel: int = 3
    visual_feature: str = "flatten"
    n_mfcc: int = 20
    n_windows: int = 3500
    audio_filters: tuple[int, int] = (64, 64)
    audio_kernel: int = 32
    audio_fc: int = 64                 # the audio-only model's FC before the classifier
    fusion_width: int = 1024
    dropout: float = 0.4
    batch_norm: bool = True
    # optimizer (Adam) and batching
    lr: float = 1e-6
    weight_decay: float = 0.0
    batch_size: int = 16
    # the Table I variant and the VGG baseline's LSTM width (paper: 1024)
    variant: str = "finonet"
    vgg_lstm: int = 1024
    # training recipe: the learning rate's schedule over the run's epoch cap after a linear warm-up, the loss
    # weighted by inverse class frequency of the training split, a constant added to each convLSTM's
    # forget-gate bias at initialisation, a batch norm on the visual feature before fusion
    lr_schedule: str = "constant"
    warmup_epochs: int = 0
    class_balance: bool = False
    forget_bias: float = 0.0
    feature_norm: bool = False

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"FinoNetConfig.name must be a non-empty string, got {self.name!r}")
        try:
            self.vision_filters = tuple(self.vision_filters)
            self.audio_filters = tuple(self.audio_filters)
        except TypeError:
            raise ValueError("FinoNetConfig.vision_filters and audio_filters must be sequences of integers") from None
        for name in ("image_size", "n_first", "n_last", "conv_kernel", "lstm_kernel", "n_mfcc", "n_windows",
                     "audio_kernel", "audio_fc", "fusion_width", "batch_size", "vgg_lstm"):
            _check_int(name, getattr(self, name))
        if not self.vision_filters:
            raise ValueError("FinoNetConfig.vision_filters is empty; expected one filter count per block")
        for i, f in enumerate(self.vision_filters):
            _check_int(f"vision_filters[{i}]", f)
        if len(self.audio_filters) != 2:
            raise ValueError(f"FinoNetConfig.audio_filters must hold two filter counts, got {self.audio_filters!r}")
        for i, f in enumerate(self.audio_filters):
            _check_int(f"audio_filters[{i}]", f)
        if self.lstm_kernel % 2 != 1:
            raise ValueError(f"FinoNetConfig.lstm_kernel must be odd (the convLSTM keeps its map size), "
                             f"got {self.lstm_kernel}")
        if self.visual_feature not in VISUAL_FEATURES:
            raise ValueError(f"FinoNetConfig.visual_feature must be one of {VISUAL_FEATURES}, "
                             f"got {self.visual_feature!r}")
        if not isinstance(self.batch_norm, bool):
            raise ValueError(f"FinoNetConfig.batch_norm must be True or False, got {self.batch_norm!r}")
        _check_number("dropout", self.dropout, 0.0, 1.0)
        if self.dropout >= 1.0:
            raise ValueError(f"FinoNetConfig.dropout must be < 1, got {self.dropout!r}")
        _check_number("lr", self.lr, 0.0, lo_open=True)
        _check_number("weight_decay", self.weight_decay, 0.0)
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"FinoNetConfig.lr_schedule must be one of {', '.join(LR_SCHEDULES)}, "
                             f"got {self.lr_schedule!r}")
        _check_int("warmup_epochs", self.warmup_epochs, minimum=0)
        for name in ("class_balance", "feature_norm"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"FinoNetConfig.{name} must be True or False, got {getattr(self, name)!r}")
        _check_number("forget_bias", self.forget_bias, -10.0, 10.0)
        if self.variant not in VARIANTS:
            raise ValueError(f"FinoNetConfig.variant must be one of {', '.join(VARIANTS)}, got {self.variant!r}")
        sizes = self.vision_sizes()
        if self.variant == "vgg":
            if self.image_size < MIN_IMAGE:
                raise ValueError(f"FinoNetConfig.image_size {self.image_size} is too small for VGG16's five "
                                 f"max-pools; the vgg variant needs at least {MIN_IMAGE}")
        elif sizes[-1] < 1:
            raise ValueError(f"FinoNetConfig.image_size {self.image_size} is too small for {len(self.vision_filters)} "
                             f"unpadded blocks (map sizes {sizes}); expected a final map of at least 1x1")
        if self.audio_windows_out() < 1:
            raise ValueError(f"FinoNetConfig.n_windows {self.n_windows} is too short for two convolutions of "
                             f"{self.audio_kernel} windows; expected at least {2 * self.audio_kernel - 1}")

    # -- named configs --

    @classmethod
    def paper(cls) -> "FinoNetConfig":
        """The published model: 224x224, filters 64/128/128, flattened feature, Adam lr 1e-6, batch 16 (for a GPU)."""
        return cls()

    @classmethod
    def small(cls) -> "FinoNetConfig":
        """A CPU-sized FINO-Net: 64x64 frames, filters 8/16/16, the last hidden state flattened (16 x 4 x 4 = 256
        features) and batch-normalised, audio filters 16/16 on the paper's kernels over 1024 windows, a fused FC
        64 wide; dropout 0.1, Adam lr 3e-3 (constant), batch 8.

        Widths, dropout and lr were chosen on 80 Panda episodes (place and put_on, drop vs clean; 12 epochs):
        dropout 0.4 left the training loss near 0.7 (lr 1e-3) or reached test F1 0.72 (lr 3e-3); dropout 0.1 with
        lr 1e-3 or 3e-3 reached 0.96-1.0 and lr 1e-2 did not learn; filters 16/32/32 trained at half the samples/s
        for no better F1. The rest comes from the multi-task recipe sweep (``bench/recipe_sweep.py``, 200 Panda
        episodes of all five tasks and modes, ``runs/recipe/sweep.md``), choosing on the validation split's F1
        averaged over FINO-Net-A and -RGB-D-A: 1024 windows (32.8 s: every generated episode, the longest pour
        30 s; a longer clip keeps its last 32.8 s) scored 80.7 / 74.4 against 71.0 / - for 3500 at a fifth of
        the audio step time; a 2-epoch warm-up with a cosine decay, a forget-gate bias of +1, class-balanced loss,
        dropout 0.3 or lr 1e-3 scored 65.7-74.4 / 68.4-74.4, so the schedule stays constant and those fields
        stay at their defaults. The visual feature was chosen on FINO-Net-RGB-D's validation F1 (seeds 0 and 2):
        the pooled feature scored 51.7 / 36.0 (seed 2 at chance), pooled and batch-normalised - / 66.2,
        flattened 256 features - / 76.2, flattened and batch-normalised 81.0 / 85.7.
        """
        return cls(name="small", image_size=64, vision_filters=(8, 16, 16), visual_feature="flatten",
                   feature_norm=True, n_windows=1024, audio_filters=(16, 16), audio_fc=16, fusion_width=64,
                   dropout=0.1, lr=3e-3, batch_size=8)

    @classmethod
    def named(cls, name: str) -> "FinoNetConfig":
        if name == "paper":
            return cls.paper()
        if name == "small":
            return cls.small()
        raise ValueError(f"unknown config {name!r}; valid configs: paper, small")

    def to_dict(self) -> dict:
        """The fields as a dict; ``variant`` and ``vgg_lstm`` only where they differ from their defaults."""
        return {k: v for k, v in asdict(self).items() if k not in OPTIONAL_DEFAULTS or v != OPTIONAL_DEFAULTS[k]}

    @classmethod
    def from_dict(cls, d: dict, where: str = "config") -> "FinoNetConfig":
        if not isinstance(d, dict):
            raise ValueError(f"{where} is a {type(d).__name__}; expected a FinoNetConfig as a dict")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"{where} has field(s) {', '.join(unknown)} that this fino-sim's FinoNetConfig "
                             f"does not know")
        missing = sorted(known - set(d) - set(OPTIONAL_DEFAULTS))
        if missing:
            raise ValueError(f"{where} lacks FinoNetConfig field(s) {', '.join(missing)}")
        return cls(**{**OPTIONAL_DEFAULTS, **d})

    # -- derived sizes --

    @property
    def n_frames(self) -> int:
        return self.n_first + self.n_last

    def vision_sizes(self) -> list[int]:
        """Map size after each block: two unpadded convs (each -(k-1)), then max-pool /2 (floor)."""
        s, out = self.image_size, []
        for _ in self.vision_filters:
            s = (s - 2 * (self.conv_kernel - 1)) // 2 if s - 2 * (self.conv_kernel - 1) >= 2 else 0
            out.append(s)
        return out

    def vision_features(self) -> int:
        c = self.vision_filters[-1]
        return c if self.visual_feature == "pool" else c * self.vision_sizes()[-1] ** 2

    def audio_windows_out(self) -> int:
        return self.n_windows - 2 * (self.audio_kernel - 1)

    def audio_features(self) -> int:
        return self.audio_filters[-1]

    def fused_size(self, modalities: Sequence[str] = MODALITIES) -> int:
        """Width of the concatenated feature fed to the fusion FC for these modalities (and this variant)."""
        mods = set(modalities)
        visual = mods & {"rgb", "depth"}
        if not visual:
            vision = 0
        elif self.variant == "vgg":
            vision = self.vgg_lstm
        elif self.variant == "pretrained" and visual == {"rgb", "depth"}:
            vision = 2 * self.vision_features()           # RGB and depth branches, late-fused
        else:
            vision = self.vision_features()
        return vision + (self.audio_features() if "audio" in mods else 0)


class ConvLSTMCell(nn.Module):
    """LSTM cell whose gates are convolutions over [input, hidden] (Shi et al. 2015); padded, so H x W is kept.

    ``forget_bias`` is added to the forget gate's bias at initialisation (1.0 is the usual LSTM choice: the cell
    keeps its state from the start instead of forgetting half of it each step).
    """

    def __init__(self, in_channels: int, hidden: int, kernel: int, forget_bias: float = 0.0):
        super().__init__()
        self.hidden = hidden
        self.gates = nn.Conv2d(in_channels + hidden, 4 * hidden, kernel, padding=kernel // 2)
        if forget_bias:
            with torch.no_grad():
                self.gates.bias[hidden:2 * hidden] += forget_bias        # gate order: i, f, o, g

    def forward(self, x: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        h, c = state
        i, f, o, g = self.gates(torch.cat([x, h], dim=1)).chunk(4, dim=1)
        c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
        h = torch.sigmoid(o) * torch.tanh(c)
        return h, c


class ConvLSTM(nn.Module):
    """Runs a :class:`ConvLSTMCell` over (B, T, C, H, W) from a zero state; returns every hidden state."""

    def __init__(self, in_channels: int, hidden: int, kernel: int, forget_bias: float = 0.0):
        super().__init__()
        self.cell = ConvLSTMCell(in_channels, hidden, kernel, forget_bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, t, _, h, w = x.shape
        state = (x.new_zeros(b, self.cell.hidden, h, w), x.new_zeros(b, self.cell.hidden, h, w))
        out = []
        for k in range(t):
            state = self.cell(x[:, k], state)
            out.append(state[0])
        return torch.stack(out, dim=1)


def _conv_unit(cin: int, cout: int, kernel: int, bn: bool, dropout: Optional[float]) -> nn.Sequential:
    layers: list[nn.Module] = [nn.Conv2d(cin, cout, kernel)]
    if bn:
        layers.append(nn.BatchNorm2d(cout))
    layers.append(nn.ReLU(inplace=True))
    if dropout is not None:
        layers.append(nn.Dropout(dropout))
    return nn.Sequential(*layers)


class VisionBlock(nn.Module):
    """conv -> BN -> ReLU (-> dropout), twice, max-pool /2, convLSTM (-> dropout), applied frame-wise then over time."""

    def __init__(self, cin: int, cout: int, cfg: FinoNetConfig, first: bool, last: bool):
        super().__init__()
        p = cfg.dropout
        self.convs = nn.Sequential(_conv_unit(cin, cout, cfg.conv_kernel, cfg.batch_norm, None if first else p),
                                   _conv_unit(cout, cout, cfg.conv_kernel, cfg.batch_norm, p),
                                   nn.MaxPool2d(2))
        self.lstm = ConvLSTM(cout, cout, cfg.lstm_kernel, cfg.forget_bias)
        self.lstm_dropout = nn.Identity() if last else nn.Dropout(p)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, t = x.shape[:2]
        y = self.convs(x.flatten(0, 1))
        y = y.unflatten(0, (b, t))
        return self.lstm_dropout(self.lstm(y))


class FeatureNorm(nn.BatchNorm1d):
    """``nn.BatchNorm1d`` over (B, features) that normalises a training batch of one with its running statistics
    (and leaves them as they are): a batch's own variance needs two samples, and a split whose size leaves one
    episode over the batch size ends its epoch with such a batch."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.training and x.shape[0] == 1:
            return nn.functional.batch_norm(x, self.running_mean, self.running_var, self.weight, self.bias,
                                            False, 0.0, self.eps)
        return super().forward(x)


class VisionBranch(nn.Module):
    """Three (by default) :class:`VisionBlock`; the feature is the last block's hidden state at the last time step,
    with ``cfg.feature_norm`` batch-normalised per feature: the convLSTMs' output varies across episodes by about
    a tenth of what their input does (``bench/vision_spread.py``), and the fusion layer then starts from features
    that barely differ between episodes.
    """

    def __init__(self, in_channels: int, cfg: FinoNetConfig):
        super().__init__()
        chans = (in_channels,) + cfg.vision_filters
        n = len(cfg.vision_filters)
        self.blocks = nn.ModuleList(VisionBlock(chans[i], chans[i + 1], cfg, first=i == 0, last=i == n - 1)
                                    for i in range(n))
        self.pool = cfg.visual_feature == "pool"
        self.feature_norm = FeatureNorm(cfg.vision_features()) if cfg.feature_norm else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for block in self.blocks:
            x = block(x)
        last = x[:, -1]
        return self.feature_norm(last.mean(dim=(2, 3)) if self.pool else last.flatten(1))


class AudioBranch(nn.Module):
    """conv (n_mfcc x k) -> BN -> ReLU -> dropout, conv k -> BN -> ReLU -> dropout, max over time."""

    def __init__(self, cfg: FinoNetConfig):
        super().__init__()
        f1, f2 = cfg.audio_filters
        p = cfg.dropout
        self.conv1 = nn.Conv2d(1, f1, (cfg.n_mfcc, cfg.audio_kernel))
        bn1 = [nn.BatchNorm1d(f1)] if cfg.batch_norm else []
        bn2 = [nn.BatchNorm1d(f2)] if cfg.batch_norm else []
        self.post1 = nn.Sequential(*bn1, nn.ReLU(inplace=True), nn.Dropout(p))
        self.conv2 = nn.Sequential(nn.Conv1d(f1, f2, cfg.audio_kernel), *bn2, nn.ReLU(inplace=True), nn.Dropout(p))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.conv1(x.unsqueeze(1)).squeeze(2)        # (B, f1, windows - k + 1)
        y = self.conv2(self.post1(y))
        return y.amax(dim=2)


class ChannelNorm(nn.Module):
    """(x - mean) / std per channel of (B, T, C, H, W) frames; the statistics are constants (not in the state dict)."""

    def __init__(self, mean: Sequence[float], std: Sequence[float]):
        super().__init__()
        self.register_buffer("mean", torch.tensor(mean, dtype=torch.float32).view(1, 1, -1, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(std, dtype=torch.float32).view(1, 1, -1, 1, 1), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std


def imagenet_norm(channels: Sequence[str]) -> ChannelNorm:
    """The normalization VGG16's weights expect, for inputs of ``channels`` ("rgb" = 3 channels, "depth" = 1)."""
    mean, std = [], []
    for c in channels:
        mean += list(IMAGENET_MEAN) if c == "rgb" else [DEPTH_MEAN]
        std += list(IMAGENET_STD) if c == "rgb" else [DEPTH_STD]
    return ChannelNorm(mean, std)


class VGGBranch(nn.Module):
    """The VGG baseline's visual branch: VGG16's convolutions per frame, a global average pool (512 features per
    frame), a one-layer LSTM of ``cfg.vgg_lstm`` over the frames; the feature is its last hidden state."""

    def __init__(self, in_channels: int, cfg: FinoNetConfig):
        super().__init__()
        self.vgg = VGG16(in_channels)
        self.lstm = nn.LSTM(FEATURES, cfg.vgg_lstm, batch_first=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, t = x.shape[:2]
        f = self.vgg(x.flatten(0, 1)).mean(dim=(2, 3))          # (B * T, 512)
        out, _ = self.lstm(f.unflatten(0, (b, t)))
        return out[:, -1]


class InputNorm(nn.Module):
    """Standardises each modality's input with statistics of the training split, kept as buffers in the state dict.

    RGB and depth: ``(x - mean) / std`` per channel. Audio: ``(x - mean) / std`` per MFCC coefficient on the
    windows that hold MFCCs; the zero padding before a clip (:func:`fino_sim.data.preprocess.pad_sequences`, a
    window of 20 exact zeros, which no MFCC window is) stays zero, the mean of every coefficient. Until
    :meth:`set_stats` is called the statistics are mean 0 and std 1, so the input passes unchanged; ``fitted``
    says whether they were set. The ``pretrained`` and ``vgg`` variants keep ImageNet's normalisation for their
    frames (their VGG16 weights expect it) and use these statistics for audio only.
    """

    #: a standard deviation below this (a constant input, e.g. a black channel) divides by this instead
    MIN_STD = 1e-3

    def __init__(self, config: FinoNetConfig, modalities: Sequence[str], vision: bool):
        super().__init__()
        sizes = {"rgb": 3, "depth": 1, "audio": config.n_mfcc}
        self.modalities = tuple(m for m in modalities if m == "audio" or vision)
        for m in self.modalities:
            self.register_buffer(f"{m}_mean", torch.zeros(sizes[m]))
            self.register_buffer(f"{m}_std", torch.ones(sizes[m]))
        self.register_buffer("fitted", torch.tensor(False))

    def set_stats(self, stats: dict) -> None:
        """``stats``: modality -> (mean, std) sequences, one value per channel / coefficient."""
        for m in self.modalities:
            mean, std = (torch.as_tensor(v, dtype=torch.float32) for v in stats[m])
            own = getattr(self, f"{m}_mean")
            if mean.shape != own.shape or std.shape != own.shape:
                raise ValueError(f"{m} statistics have shapes {tuple(mean.shape)}, {tuple(std.shape)}; "
                                 f"expected {tuple(own.shape)}")
            own.copy_(mean)
            getattr(self, f"{m}_std").copy_(std.clamp(min=self.MIN_STD))
        self.fitted.fill_(True)

    def stats(self) -> dict:
        """modality -> {"mean": [...], "std": [...]} as plain lists (for metrics.json)."""
        return {m: {"mean": getattr(self, f"{m}_mean").tolist(), "std": getattr(self, f"{m}_std").tolist()}
                for m in self.modalities}

    def forward(self, name: str, x: torch.Tensor) -> torch.Tensor:
        if name not in self.modalities:
            return x
        mean, std = getattr(self, f"{name}_mean"), getattr(self, f"{name}_std")
        if name == "audio":                      # (B, n_mfcc, windows); padding windows are all zero
            held = (x != 0).any(dim=1, keepdim=True)
            return torch.where(held, (x - mean[:, None]) / std[:, None], torch.zeros_like(x))
        return (x - mean.view(1, 1, -1, 1, 1)) / std.view(1, 1, -1, 1, 1)     # (B, T, C, S, S)


class FinoNet(nn.Module):
    """FINO-Net for the given modalities; ``model(rgb=, depth=, audio=)`` returns (B, 2) logits (1 = failure).

    Inputs are batched as :class:`fino_sim.data.FailureDataset` yields them: rgb (B, T, 3, S, S), depth
    (B, T, 1, S, S), audio (B, n_mfcc, n_windows). RGB and depth are stacked on the channel axis (early fusion),
    except in the ``pretrained`` variant, where each has its own visual branch (``vision`` for RGB,
    ``depth_vision`` for depth). :meth:`frozen_parameters` are the ones the variant keeps fixed.
    """

    def __init__(self, config: FinoNetConfig, modalities: Sequence[str] = MODALITIES):
        super().__init__()
        if not isinstance(config, FinoNetConfig):
            raise ValueError(f"config must be a FinoNetConfig, got {type(config).__name__}")
        mods = check_variant(config.variant, modalities)
        self.config = config
        self.modalities = mods                  # canonical order
        self.variant_name = model_name(config.variant, mods)       # the Table I row, e.g. FINO-Net-F-RGB-D
        visual = tuple(m for m in ("rgb", "depth") if m in mods)
        self.vision_channels = 3 * ("rgb" in mods) + ("depth" in mods)
        self.norm = None if config.variant == "finonet" or not visual else imagenet_norm(visual)
        self.depth_vision = None
        if not visual:
            self.vision = None
        elif config.variant == "vgg":
            self.vision = VGGBranch(self.vision_channels, config)
        elif config.variant == "pretrained":
            self.vision = VisionBranch(3, config)
            self.depth_vision = VisionBranch(1, config) if "depth" in mods else None
        else:
            self.vision = VisionBranch(self.vision_channels, config)
        self.audio = AudioBranch(config) if "audio" in mods else None
        self.input_norm = InputNorm(config, mods, vision=config.variant == "finonet")
        p = config.dropout
        if self.modalities == ("audio",):
            self.fusion = nn.Sequential(nn.Linear(config.audio_features(), config.audio_fc), nn.ReLU(inplace=True),
                                        nn.Dropout(p), nn.Linear(config.audio_fc, 2))
        else:
            self.fusion = nn.Sequential(nn.Linear(config.fused_size(self.modalities), config.fusion_width),
                                        nn.ReLU(inplace=True), nn.Dropout(p), nn.Linear(config.fusion_width, 2))
        for q in self.frozen_parameters():
            q.requires_grad_(False)

    def frozen_modules(self) -> list[nn.Module]:
        """The modules this variant keeps fixed: ``pretrained``, the RGB branch but its last convLSTM; ``vgg``,
        VGG16's convolutions; ``finonet``, none."""
        if self.config.variant == "pretrained":
            last = self.vision.blocks[-1]
            return [*self.vision.blocks[:-1], last.convs]
        if self.config.variant == "vgg" and self.vision is not None:
            return [self.vision.vgg]
        return []

    def frozen_parameters(self) -> list[nn.Parameter]:
        return [q for m in self.frozen_modules() for q in m.parameters()]

    def train(self, mode: bool = True) -> "FinoNet":
        """``nn.Module.train``, with the frozen modules left in eval mode (fixed batch-norm statistics, no dropout)."""
        super().train(mode)
        if mode:
            for m in self.frozen_modules():
                m.eval()
        return self

    def _check(self, name: str, x, expected: tuple) -> None:
        if not isinstance(x, torch.Tensor):
            raise ValueError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
        shape = tuple(x.shape)
        if len(shape) != len(expected) or any(e is not None and s != e for s, e in zip(shape, expected, strict=False)):
            want = "(" + ", ".join("B" if e is None else str(e) for e in expected) + ")"
            cfg = self.config
            raise ValueError(f"{name} has shape {shape}; this model ({cfg.name} config) expects {want} "
                             f"(image_size {cfg.image_size}, {cfg.n_frames} frames, {cfg.n_mfcc} MFCCs x "
                             f"{cfg.n_windows} windows): was the data preprocessed with the model's PreprocessConfig?")

    def forward(self, rgb: Optional[torch.Tensor] = None, depth: Optional[torch.Tensor] = None,
                audio: Optional[torch.Tensor] = None) -> torch.Tensor:
        given = {"rgb": rgb, "depth": depth, "audio": audio}
        extra = [m for m, v in given.items() if v is not None and m not in self.modalities]
        if extra:
            raise ValueError(f"this FinoNet was built for {', '.join(self.modalities)}; got {', '.join(extra)} too")
        missing = [m for m in self.modalities if given[m] is None]
        if missing:
            raise ValueError(f"this FinoNet was built for {', '.join(self.modalities)}; {', '.join(missing)} not given")
        cfg = self.config
        s, t = cfg.image_size, cfg.n_frames
        batch = None
        for m, c in (("rgb", 3), ("depth", 1)):
            if given[m] is not None:
                self._check(m, given[m], (batch, t, c, s, s))
                batch = given[m].shape[0]
        if audio is not None:
            self._check("audio", audio, (batch, cfg.n_mfcc, cfg.n_windows))
        rgb, depth, audio = (None if v is None else self.input_norm(m, v) for m, v in (("rgb", rgb), ("depth", depth),
                                                                                       ("audio", audio)))
        feats = []
        if self.depth_vision is not None:           # pretrained with depth: two branches, late fusion
            x = self.norm(torch.cat([rgb, depth], dim=2))
            feats += [self.vision(x[:, :, :3]), self.depth_vision(x[:, :, 3:])]
        elif self.vision is not None:
            x = torch.cat([v for v in (rgb, depth) if v is not None], dim=2) if rgb is not None and depth is not None \
                else (rgb if rgb is not None else depth)
            feats.append(self.vision(x if self.norm is None else self.norm(x)))
        if self.audio is not None:
            feats.append(self.audio(audio))
        return self.fusion(torch.cat(feats, dim=1) if len(feats) > 1 else feats[0])

    def branch_parameters(self) -> dict[str, int]:
        """Parameter counts of the vision branch, the audio branch and the fusion layers (``depth_vision`` and
        ``trainable`` too, for the variants that have a depth branch or frozen layers)."""
        def count(m):
            return 0 if m is None else sum(p.numel() for p in m.parameters())
        out = {"vision": count(self.vision), "audio": count(self.audio), "fusion": count(self.fusion)}
        if self.depth_vision is not None:
            out["depth_vision"] = count(self.depth_vision)
        if self.config.variant != "finonet":
            frozen = {id(q) for q in self.frozen_parameters()}
            out["trainable"] = sum(q.numel() for q in self.parameters() if id(q) not in frozen)
        return out
