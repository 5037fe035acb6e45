"""VGG16's convolution stack, torchvision's weight files, and the map from VGG16 weights onto FINO-Net variants.

:class:`VGG16` is torchvision's ``vgg16().features`` rebuilt layer for layer (same ``nn.Sequential`` indices,
so its state-dict keys are ``features.0.weight`` ... ``features.28.bias`` as torchvision writes them);
torchvision itself is not imported. :func:`load_vgg16_weights` reads a torchvision-format ``vgg16`` state-dict
file (``classifier.*`` entries are ignored). :func:`init_from_vgg` copies such weights into a FinoNet of the
``pretrained`` or ``vgg`` variant and reports what went where; the mapping is defined in
``docs/detector_variants.md`` (the paper does not say how shapes that differ map):

- a FINO-Net block ``b`` (0-based) takes its two convolutions from the first two convolutions of VGG16 block
  ``b``, and the input-to-hidden kernels of its convLSTM's candidate gate (``g``) from the first convolution of
  VGG16 block ``b + 1``, the layer that reads the same pooled map in VGG16;
- a narrower target takes the first output filters / input channels (``weight[:out, :in]``, ``bias[:out]``);
- an input channel is copied per modality: RGB takes VGG16's three input filters, depth their mean;
- a tensor with no VGG16 counterpart, a wider one or another kernel size keeps its default initialization
  (listed in the report): the convLSTMs' hidden-to-hidden kernels, their i/f/o gates, batch norms, blocks
  beyond VGG16's five.
"""
from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

import torch
from torch import nn

#: torchvision's ``cfgs["D"]``: output widths of VGG16's 13 convolutions, "M" a 2x2 max-pool.
VGG16_LAYOUT = (64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512, "M")
#: ImageNet statistics the VGG16 weights were trained on (torchvision's transforms); depth takes their mean.
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
DEPTH_MEAN = sum(IMAGENET_MEAN) / 3
DEPTH_STD = sum(IMAGENET_STD) / 3
FEATURES = 512                   # channels of VGG16's last convolution
MIN_IMAGE = 32                   # five 2x2 max-pools need 32 px for a 1x1 final map


def _layout() -> tuple[list[int], list[tuple[int, ...]], dict[str, tuple[int, ...]]]:
    """(conv indices in ``features``, conv indices per block, key -> shape of a 3-channel VGG16)."""
    idx, convs, blocks, block, shapes, cin = 0, [], [], [], {}, 3
    for v in VGG16_LAYOUT:
        if v == "M":
            blocks.append(tuple(block))
            block = []
            idx += 1
            continue
        convs.append(idx)
        block.append(idx)
        shapes[f"features.{idx}.weight"] = (v, cin, 3, 3)
        shapes[f"features.{idx}.bias"] = (v,)
        cin = v
        idx += 2                 # Conv2d then ReLU
    return convs, blocks, shapes


CONV_INDICES, BLOCKS, SHAPES = _layout()


class VGGWeightsError(ValueError):
    """A VGG16 weights file is missing, unreadable or does not hold VGG16's convolutions; the message names it."""


class VGG16(nn.Module):
    """torchvision's ``vgg16().features`` for ``in_channels`` inputs (3: the ImageNet layout), initialized as
    torchvision initializes it (Kaiming normal, fan-out, ReLU gain; zero biases), from ``generator`` if given.

    ``forward`` maps (N, C, H, W) to (N, 512, H // 32, W // 32).
    """

    def __init__(self, in_channels: int = 3, generator: Optional[torch.Generator] = None):
        super().__init__()
        if isinstance(in_channels, bool) or not isinstance(in_channels, int) or in_channels < 1:
            raise ValueError(f"VGG16 in_channels must be an integer >= 1, got {in_channels!r}")
        layers: list[nn.Module] = []
        c = in_channels
        for v in VGG16_LAYOUT:
            if v == "M":
                layers.append(nn.MaxPool2d(kernel_size=2, stride=2))
            else:
                # skip_init: no default init to draw and then overwrite (VGG16 holds 14.7 M weights)
                conv = nn.utils.skip_init(nn.Conv2d, c, v, kernel_size=3, padding=1)
                nn.init.kaiming_normal_(conv.weight, mode="fan_out", nonlinearity="relu", generator=generator)
                nn.init.zeros_(conv.bias)
                layers += [conv, nn.ReLU(inplace=True)]
                c = v
        self.features = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.features(x)


def random_vgg16_state(seed: int) -> "OrderedDict[str, torch.Tensor]":
    """The convolution weights of a randomly initialized VGG16 (torchvision's init, drawn from ``seed``):
    what the pretrained and vgg variants start from when no weights file is given."""
    g = torch.Generator().manual_seed(int(seed))
    return OrderedDict((k, v.detach()) for k, v in VGG16(3, generator=g).state_dict().items())


def check_vgg16_state(state, where: str = "VGG16 state dict") -> "OrderedDict[str, torch.Tensor]":
    """VGG16's 26 convolution tensors (float32) out of a torchvision-format state dict; ``classifier.*`` keys are
    ignored, anything else missing, extra or of another shape raises :class:`VGGWeightsError` naming ``where``."""
    if not isinstance(state, dict):
        raise VGGWeightsError(f"{where} holds a {type(state).__name__}; expected a torchvision vgg16 state dict "
                              f"(a dict of tensors, as torch.save(vgg16().state_dict(), path) writes it)")
    missing = [k for k in SHAPES if k not in state]
    extra = sorted(k for k in state if k not in SHAPES and not str(k).startswith("classifier."))
    problems = []
    if missing:
        problems.append(f"missing {', '.join(missing[:4])}{' ...' if len(missing) > 4 else ''} "
                        f"({len(missing)} of VGG16's {len(SHAPES)} convolution tensors)")
    if extra:
        hint = " (batch-norm entries: a vgg16_bn file? expected plain vgg16)" if any(
            "running_mean" in str(k) for k in extra) else ""
        problems.append(f"unexpected {', '.join(map(str, extra[:4]))}{' ...' if len(extra) > 4 else ''} "
                        f"({len(extra)} in all){hint}")
    for k, shape in SHAPES.items():
        v = state.get(k)
        if v is None:
            continue
        if not isinstance(v, torch.Tensor):
            problems.append(f"{k} is a {type(v).__name__}, not a tensor")
        elif tuple(v.shape) != shape:
            problems.append(f"{k} has shape {tuple(v.shape)}; VGG16's is {shape}")
        elif not v.is_floating_point():
            problems.append(f"{k} has dtype {v.dtype}; expected floating point weights")
    if problems:
        raise VGGWeightsError(f"{where} is not a torchvision vgg16 state dict: " + "; ".join(problems))
    return OrderedDict((k, state[k].detach().to(torch.float32).clone()) for k in SHAPES)


def load_vgg16_weights(path) -> "OrderedDict[str, torch.Tensor]":
    """Read a torchvision ``vgg16`` state-dict file (``torch.load(weights_only=True)``) and return its convolution
    tensors, keyed ``features.<i>.weight`` / ``.bias`` as torchvision writes them, checked by
    :func:`check_vgg16_state`. Raises :class:`VGGWeightsError` naming the file and the key or shape at fault."""
    path = Path(path)
    if not path.is_file():
        raise VGGWeightsError(f"VGG16 weights file {path} does not exist; expected a torchvision vgg16 state dict "
                              f"saved with torch.save (e.g. vgg16-397923af.pth), or leave --vgg-weights out for "
                              f"random VGG weights")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:      # zip / pickle errors of a truncated or foreign file
        raise VGGWeightsError(f"VGG16 weights file {path} is unreadable ({type(e).__name__}: {e}); expected a "
                              f"torchvision vgg16 state dict saved with torch.save") from None
    return check_vgg16_state(state, where=f"VGG16 weights file {path}")


# ---- the mapping onto FINO-Net variants -------------------------------------------------------

@dataclass
class VGGInit:
    """What :func:`init_from_vgg` did: ``copied`` (target parameter, VGG16 source with its slice) and ``default``
    (parameters of the visual convolutions that kept their default initialization, with why)."""

    copied: list[tuple[str, str]] = field(default_factory=list)
    default: list[tuple[str, str]] = field(default_factory=list)

    def summary(self) -> dict:
        return {"copied": len(self.copied), "default_init": [f"{k} ({why})" for k, why in self.default]}


def adapt_input(weight: torch.Tensor, channels: Sequence[str]) -> torch.Tensor:
    """VGG16's first-layer weight (out, 3, k, k) for inputs of ``channels`` (each "rgb" or "depth", in input
    order): "rgb" takes the three RGB filters, "depth" one filter, their mean over R, G and B."""
    parts = []
    for c in channels:
        if c == "rgb":
            parts.append(weight)
        elif c == "depth":
            parts.append(weight.mean(dim=1, keepdim=True))
        else:
            raise ValueError(f"input channel group {c!r}; expected 'rgb' or 'depth'")
    return torch.cat(parts, dim=1)


def _slice_copy(target: nn.Conv2d, weight: torch.Tensor, bias: torch.Tensor, out_rows: slice, in_cols: int,
                name: str, source: str, report: VGGInit) -> None:
    """Copy ``weight[:n, :in_cols]`` and ``bias[:n]`` into ``target.weight[out_rows, :in_cols]`` and
    ``target.bias[out_rows]`` (``n``: the rows of ``out_rows``) when the kernels match and the source is wide enough."""
    n_out = out_rows.stop - out_rows.start
    k = tuple(target.weight.shape[2:])
    if k != tuple(weight.shape[2:]):
        report.default.append((name, f"kernel {k}, VGG16's {tuple(weight.shape[2:])}"))
        return
    if n_out > weight.shape[0] or in_cols > weight.shape[1]:
        report.default.append((name, f"{n_out} x {in_cols} filters, wider than {source}'s "
                                     f"{weight.shape[0]} x {weight.shape[1]}"))
        return
    with torch.no_grad():
        target.weight[out_rows, :in_cols].copy_(weight[:n_out, :in_cols])
        target.bias[out_rows].copy_(bias[:n_out])
    full = n_out == weight.shape[0] and in_cols == weight.shape[1]
    report.copied.append((name, source if full else f"{source}[:{n_out}, :{in_cols}]"))


def _init_vision_branch(branch: nn.Module, prefix: str, state: dict, channels: Sequence[str],
                        report: VGGInit) -> None:
    """Map VGG16 onto one FINO-Net VisionBranch whose input holds ``channels`` (see the module docstring)."""
    for b, block in enumerate(branch.blocks):
        p = f"{prefix}.blocks.{b}"
        convs = (block.convs[0][0], block.convs[1][0])
        for j, conv in enumerate(convs):
            name = f"{p}.convs.{j}.0.weight"
            if b >= len(BLOCKS):
                report.default.append((name, f"VGG16 has {len(BLOCKS)} blocks"))
                continue
            src = f"features.{BLOCKS[b][j]}"
            w, label = state[f"{src}.weight"], src
            if b == 0 and j == 0:
                w = adapt_input(w, channels)
                label = {("rgb",): src, ("depth",): f"RGB mean of {src}"}.get(
                    tuple(channels), f"{src} adapted to {'+'.join(channels)}")
            _slice_copy(conv, w, state[f"{src}.bias"], slice(0, conv.out_channels), conv.in_channels, name,
                        label, report)
        cell = block.lstm.cell
        name = f"{p}.lstm.cell.gates.weight[g, input]"
        if b + 1 >= len(BLOCKS):
            report.default.append((name, "no VGG16 block after it"))
        else:
            src = f"features.{BLOCKS[b + 1][0]}"
            h = cell.hidden
            cin = cell.gates.in_channels - h
            # gates are i, f, o, g (ConvLSTMCell's chunk order); the candidate g reads the input like a conv
            _slice_copy(cell.gates, state[f"{src}.weight"], state[f"{src}.bias"], slice(3 * h, 4 * h), cin,
                        name, src, report)
        report.default.append((f"{p}.lstm.cell.gates.weight[i/f/o, hidden]", "no VGG16 counterpart"))


def init_from_vgg(model: nn.Module, state: dict) -> VGGInit:
    """Copy VGG16 convolution weights (``state`` as :func:`load_vgg16_weights` returns it) into a FinoNet of the
    ``pretrained`` or ``vgg`` variant, in place; returns the :class:`VGGInit` report.

    ``pretrained``: the RGB visual branch and (F-RGB-D) the depth branch, mapped as the module docstring says.
    ``vgg``: the feature extractor takes every VGG16 tensor as is, its first layer adapted to the input channels
    (:func:`adapt_input`).
    """
    variant = model.config.variant
    state = check_vgg16_state(state)
    report = VGGInit()
    if variant == "pretrained":
        _init_vision_branch(model.vision, "vision", state, ("rgb",), report)
        if model.depth_vision is not None:
            _init_vision_branch(model.depth_vision, "depth_vision", state, ("depth",), report)
    elif variant == "vgg":
        channels = [m for m in ("rgb", "depth") if m in model.modalities]
        own = model.vision.vgg.state_dict()
        new = OrderedDict((k, adapt_input(v, channels) if k == "features.0.weight" else v) for k, v in state.items())
        model.vision.vgg.load_state_dict(new, strict=True)
        report.copied += [(f"vision.vgg.{k}", k if tuple(own[k].shape) == tuple(state[k].shape) else f"{k} (adapted)")
                          for k in state]
    else:
        raise ValueError(f"init_from_vgg: a FinoNet of variant {variant!r} has no VGG16 weights; "
                         f"expected variant 'pretrained' or 'vgg'")
    return report
