"""Training and fine-tuning FINO-Net on FailureDataset episodes (``fino-sim train`` / ``fino-sim finetune``).

One run writes into its ``out`` folder:

- ``best.pt``: the model of the best validation epoch (weighted F1, ties broken by the lower validation loss);
- ``last.pt``: the same checkpoint format plus the training state (optimizer, epoch, batch, early-stopping
  state, torch RNG, log), written at every epoch end and every ``checkpoint_every`` batches;
- ``train_log.jsonl``: one line per finished epoch;
- ``metrics.json``: written once at the end, after the test split is scored with ``best.pt``; beside it the
  validation split and the training split scored in eval mode (``train``: no dropout, no augmentation, the
  fixed frame draw), whether the best epoch was the last allowed (``best_at_cap``), the learning check and
  the input statistics (``normalization``).

Before the first step the model's input statistics (``FinoNet.input_norm``) are computed on the training
split, or, fine-tuning, kept from the checkpoint (``renormalize`` recomputes them). After epoch
``learning_check_epoch`` the training split is scored in eval mode; an accuracy within ``LEARNING_MARGIN`` of
the majority class's is reported as a :class:`LearningCheckWarning` and in that epoch's log line.

``variant`` picks the Table I model (:data:`fino_sim.detector.model.VARIANTS`); the ``pretrained`` and ``vgg``
variants start from the VGG16 weights file ``vgg_weights`` (torchvision's format) or, without one, from random
VGG16 weights drawn from the seed, and ``metrics.json`` then says ``"vgg_weights": null``. ``train_episodes``
trains on a random subset of the train split (the validation and test splits stay whole).

Every file is written to a temporary name and renamed. Randomness: the model's initial weights and dropout
come from ``torch.manual_seed(seed)`` (its state is saved with ``last.pt``); the batch order of epoch ``e`` is a
permutation drawn from ``numpy.random.default_rng([seed, e])``; the frames and augmentation of each item come
from the dataset's own generator (seed, epoch, bag). So a run killed at any point and resumed with ``resume``
replays the same batches with the same RNG state and ends with the same metrics as an uninterrupted run (on
CPU; GPU kernels are not bit-reproducible in general). Resuming a finished run returns its metrics.json as it is.

The epoch reaches DataLoader workers through the sampler: each index is an ``(epoch, i)`` pair, and the worker's
copy of the dataset calls ``set_epoch`` before loading, so persistent workers still draw new frames each epoch.
"""
from __future__ import annotations

import json
import math
import os
import sys
import time
import warnings
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterator, Optional

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset, Sampler

from fino_sim.metrics import classification_metrics, metrics_report

from .checkpoint import (
    CheckpointError,
    atomic_write,
    check_preprocess,
    load_checkpoint,
    preprocess_for,
    preprocess_from_dict,
    read_checkpoint,
    save_checkpoint,
)
from .model import MODALITIES, VARIANTS, FinoNet, FinoNetConfig, check_variant, model_name
from .vgg import init_from_vgg, load_vgg16_weights, random_vgg16_state

FREEZE = ("none", "vision", "audio")
#: TrainOptions fields that may change when a run is resumed (they do not change what is computed on CPU).
RESUMABLE_CHANGES = ("epochs", "num_workers", "device", "progress", "checkpoint_every", "resume", "threads",
                     "learning_check_epoch")
#: TrainOptions fields left out of the fingerprint at these values, so runs started before the fields existed
#: still resume and their metrics' options read as before
FINGERPRINT_DEFAULTS = {"variant": (None, "finonet"), "vgg_weights": (None,), "train_episodes": (None,),
                        "renormalize": (False,), "recorded_phases": (False,), "normalize": (True,)}
#: the learning check's margin: a model whose eval-mode accuracy on its own training split is within this of the
#: majority class's has not started to learn
LEARNING_MARGIN = 0.05
#: the second key of the training subset's generator, default_rng([seed, SUBSET_KEY]): a number no epoch reaches,
#: so the subset is not drawn from the same stream as an epoch's batch order (default_rng([seed, epoch]))
SUBSET_KEY = 2**32 - 1


@dataclass
class TrainOptions:
    """Options of one training (``checkpoint`` is None) or fine-tuning (``checkpoint`` is a ``.pt``) run."""

    data: str
    out: str
    modalities: tuple[str, ...] = MODALITIES
    config: Any = "small"                        # a FinoNetConfig or its name (train); ignored when fine-tuning
    tasks: Any = "all"
    # the recipe sweep's cap and patience (docs/detector.md): visual rows' best epochs came as late as 55
    epochs: int = 60
    patience: int = 15                           # epochs without a better validation score before stopping
    batch_size: Optional[int] = None             # None: the config's
    lr: Optional[float] = None                   # None: the config's
    num_workers: int = 0
    device: str = "auto"
    amp: bool = False
    seed: int = 0
    resume: bool = False
    checkpoint_every: int = 0                    # also save last.pt every N batches (0: at epoch ends only)
    progress: bool = True
    threads: Optional[int] = None                # torch CPU threads (None: the cores the loader workers leave)
    checkpoint: Optional[str] = None             # fine-tuning: the checkpoint to start from
    annotations: Optional[str] = None            # folder of <action>_annotation.txt files (the released labels)
    freeze: str = "none"                         # fine-tuning: "vision", "audio" or "none"
    variant: Optional[str] = None                # training: finonet / pretrained / vgg (None: the config's)
    vgg_weights: Optional[str] = None            # pretrained / vgg: a torchvision vgg16 state dict (None: random)
    train_episodes: Optional[int] = None         # train on this many episodes of the train split (None: all)
    renormalize: bool = False                    # fine-tuning: recompute the input statistics on the new train split
    normalize: bool = True                       # training: compute input statistics (False: raw inputs, measured)
    recorded_phases: bool = False                # training: frames from the phases in episodes.jsonl, not the filter
    learning_check_epoch: int = 5                # after this epoch, warn if the train split is scored near majority

    def __post_init__(self):
        mods = (self.modalities,) if isinstance(self.modalities, str) else tuple(self.modalities)
        mods = tuple(m.strip() for part in mods for m in part.split(",") if m.strip())
        for m in mods:
            if m not in MODALITIES:
                raise ValueError(f"unknown modality {m!r}; valid: {', '.join(MODALITIES)}")
        if not mods:
            raise ValueError(f"modalities is empty; choose from {', '.join(MODALITIES)}")
        self.modalities = tuple(m for m in MODALITIES if m in mods)
        if isinstance(self.tasks, str) and self.tasks != "all":
            self.tasks = tuple(t.strip() for t in self.tasks.split(",") if t.strip())
        elif not isinstance(self.tasks, str):
            self.tasks = tuple(self.tasks)
        for name in ("threads", "batch_size", "train_episodes"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        for name, minimum in (("epochs", 1), ("patience", 1), ("num_workers", 0), ("seed", 0), ("checkpoint_every", 0),
                              ("learning_check_epoch", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < minimum:
                raise ValueError(f"{name} must be an integer >= {minimum}, got {v!r}")
        if self.lr is not None and not (isinstance(self.lr, (int, float)) and math.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f"lr must be a positive number, got {self.lr!r}")
        if self.device not in ("auto", "cpu", "cuda"):
            raise ValueError(f"device must be auto, cpu or cuda, got {self.device!r}")
        if self.freeze not in FREEZE:
            raise ValueError(f"freeze must be one of {', '.join(FREEZE)}, got {self.freeze!r}")
        if self.variant is not None and self.variant not in VARIANTS:
            raise ValueError(f"unknown variant {self.variant!r}; valid variants: {', '.join(VARIANTS)}")
        if self.vgg_weights is not None:
            self.vgg_weights = str(self.vgg_weights)
        if self.checkpoint is None:
            cfg = self.model_config()                  # raises on an unknown name or a conflicting variant
            check_variant(cfg.variant, self.modalities)
            if self.vgg_weights is not None and cfg.variant == "finonet":
                raise ValueError("vgg_weights applies to the pretrained and vgg variants; this run trains finonet")
            if self.freeze != "none":
                raise ValueError("freeze applies to fine-tuning (a checkpoint to start from); "
                                 "training starts from scratch")
            if self.renormalize:
                raise ValueError("renormalize applies to fine-tuning; training computes the input statistics on "
                                 "its train split (unless normalize is False)")
        else:
            if not self.normalize:
                raise ValueError("normalize applies to training; fine-tuning keeps the checkpoint's statistics "
                                 "or recomputes them (renormalize)")
            if self.recorded_phases:
                raise ValueError("recorded_phases applies to training; fine-tuning takes the preprocessing from "
                                 f"the checkpoint {self.checkpoint}")
            for name in ("variant", "vgg_weights"):
                if getattr(self, name) is not None:
                    raise ValueError(f"{name} applies to training; fine-tuning takes the model (and its weights) "
                                     f"from the checkpoint {self.checkpoint}")

    def model_config(self) -> FinoNetConfig:
        """The training run's FinoNetConfig: ``config`` (an object or a name) with ``variant`` applied."""
        cfg = self.config if isinstance(self.config, FinoNetConfig) else FinoNetConfig.named(self.config)
        if self.variant is None or self.variant == cfg.variant:
            return cfg
        if isinstance(self.config, FinoNetConfig) and cfg.variant != "finonet":
            raise ValueError(f"variant {self.variant!r} conflicts with the config's variant {cfg.variant!r}; "
                             f"give one of them")
        return replace(cfg, variant=self.variant)

    def fingerprint(self) -> dict:
        d = asdict(self)
        if isinstance(self.config, FinoNetConfig):
            d["config"] = self.config.to_dict()
        for k in RESUMABLE_CHANGES:
            d.pop(k)
        for k, defaults in FINGERPRINT_DEFAULTS.items():
            if d[k] in defaults:
                d.pop(k)
        d["modalities"] = list(d["modalities"])
        d["tasks"] = d["tasks"] if isinstance(d["tasks"], str) else list(d["tasks"])
        return d


# ---- data ----------------------------------------------------------------------------------------

class EpochDataset(Dataset):
    """Wraps a FailureDataset so that an index ``(epoch, i)`` loads item ``i`` as drawn in that epoch."""

    def __init__(self, dataset):
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, key) -> dict:
        epoch, i = key
        if self.dataset.epoch != epoch:
            self.dataset.set_epoch(int(epoch))
        return self.dataset[int(i)]


class EpochSampler(Sampler):
    """Yields ``(epoch, i)``; shuffled by ``default_rng([seed, epoch])`` when ``shuffle``; ``start`` skips items."""

    def __init__(self, n: int, seed: int, shuffle: bool):
        self.n, self.seed, self.shuffle = n, seed, shuffle
        self.epoch, self.start = 0, 0

    def set_epoch(self, epoch: int, start: int = 0) -> None:
        self.epoch, self.start = int(epoch), int(start)

    def order(self) -> np.ndarray:
        return np.random.default_rng([self.seed, self.epoch]).permutation(self.n) if self.shuffle else np.arange(self.n)

    def __iter__(self) -> Iterator[tuple[int, int]]:
        for i in self.order()[self.start:]:
            yield self.epoch, int(i)

    def __len__(self) -> int:
        return self.n - self.start


def _worker_init(_):
    torch.set_num_threads(1)     # workers decode; the main process's threads run the model


def make_loader(dataset, batch_size: int, seed: int, shuffle: bool,
                num_workers: int = 0) -> tuple[DataLoader, EpochSampler]:
    """A DataLoader over ``dataset`` whose sampler carries the epoch to (persistent) workers."""
    sampler = EpochSampler(len(dataset), seed, shuffle)
    # the loader's own generator: creating an iterator draws a worker base seed, which must not advance the
    # global torch RNG that dropout uses (a resumed run re-creates its iterator mid-epoch)
    loader = DataLoader(EpochDataset(dataset), batch_size=batch_size, sampler=sampler, num_workers=num_workers,
                        persistent_workers=num_workers > 0, worker_init_fn=_worker_init if num_workers else None,
                        generator=torch.Generator().manual_seed(seed))
    return loader, sampler


def model_inputs(batch: dict, modalities, device) -> dict:
    return {m: batch[m].to(device, non_blocking=True) for m in modalities}


# ---- evaluation ---------------------------------------------------------------------------------

@torch.no_grad()
def predict(model: FinoNet, loader: DataLoader, device, amp: bool = False) -> dict:
    """Failure probabilities of every item: labels, scores, tasks, bags and the mean cross-entropy."""
    model.eval()
    ys, scores, tasks, bags, loss_sum = [], [], [], [], 0.0
    for batch in loader:
        with torch.autocast(device_type=device.type, enabled=amp):
            logits = model(**model_inputs(batch, model.modalities, device))
        logits = logits.float()
        y = batch["label"].to(device)
        loss_sum += float(nn.functional.cross_entropy(logits, y, reduction="sum"))
        scores.append(torch.softmax(logits, dim=1)[:, 1].cpu().double().numpy())
        ys.append(batch["label"].numpy())
        tasks += list(batch["task"])
        bags += list(batch["bag"])
    y = np.concatenate(ys) if ys else np.zeros(0, np.int64)
    return {"y": y, "score": np.concatenate(scores) if scores else np.zeros(0), "task": tasks, "bag": bags,
            "loss": loss_sum / max(len(y), 1)}


def evaluate(model: FinoNet, dataset, batch_size: int = 8, device="cpu", num_workers: int = 0,
             threshold: float = 0.5) -> dict:
    """metrics_report of ``model`` on a FailureDataset (frames as drawn in the dataset's current epoch)."""
    device = torch.device(device)
    loader, sampler = make_loader(dataset, batch_size, seed=0, shuffle=False, num_workers=num_workers)
    sampler.set_epoch(dataset.epoch)
    p = predict(model.to(device), loader, device)
    rep = metrics_report(p["y"], p["score"], p["task"], threshold)
    rep["loss"] = p["loss"]
    return rep


# ---- run ------------------------------------------------------------------------------------------

def _atomic_text(path: Path, text: str) -> None:
    atomic_write(path, lambda f: f.write(text), mode="w")


def _resolve_device(opts: TrainOptions) -> torch.device:
    if opts.device == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda: no CUDA device is available here (torch.cuda.is_available() is False)")
    cuda = opts.device == "cuda" or (opts.device == "auto" and torch.cuda.is_available())
    dev = torch.device("cuda" if cuda else "cpu")
    if opts.amp and dev.type != "cuda":
        raise ValueError("--amp (mixed precision) needs a CUDA device; this run is on the CPU")
    return dev


def _branches(model: FinoNet, freeze: str) -> list[nn.Module]:
    """The modules ``freeze`` names: "vision", every visual branch (RGB-D, or RGB and depth); "audio", the audio one."""
    found = {"vision": [model.vision, model.depth_vision], "audio": [model.audio]}.get(freeze, [])
    return [m for m in found if m is not None]


def apply_freeze(model: FinoNet, freeze: str) -> list[nn.Parameter]:
    """Freeze a branch (no gradients; its batch-norm statistics stay as trained); returns the trainable parameters.

    The parameters the model's variant keeps frozen (:meth:`FinoNet.frozen_parameters`) stay frozen in any case.
    """
    if freeze not in FREEZE:
        raise ValueError(f"freeze must be one of {', '.join(FREEZE)}, got {freeze!r}")
    branches = _branches(model, freeze)
    if freeze != "none" and not branches:
        raise ValueError(f"--freeze {freeze}: the checkpoint's model has no {freeze} branch "
                         f"(modalities {', '.join(model.modalities)})")
    frozen = {id(p) for p in model.frozen_parameters()}
    frozen |= {id(p) for m in branches for p in m.parameters()}
    for p in model.parameters():
        p.requires_grad_(id(p) not in frozen)
    return [p for p in model.parameters() if p.requires_grad]


def _train_mode(model: FinoNet, freeze: str) -> None:
    model.train()                      # keeps the variant's frozen modules in eval mode
    for branch in _branches(model, freeze):
        branch.eval()


def subset_train(dataset, n: int, seed: int) -> None:
    """Keep ``n`` episodes of a (Cached)FailureDataset, drawn by ``default_rng([seed, SUBSET_KEY])``, in place.

    The draw is the first ``n`` of one permutation, so for one seed a smaller subset lies inside a larger one
    (a learning curve adds episodes instead of drawing new ones). ``n`` at or above the split's size keeps all.
    """
    base = getattr(dataset, "base", dataset)     # CachedFailureDataset indexes through its FailureDataset
    eps = list(base.episodes)
    if n >= len(eps):
        return
    keep = np.random.default_rng([seed, SUBSET_KEY]).permutation(len(eps))[:n]
    base.episodes = [eps[i] for i in sorted(keep)]


def _split_summary(ds) -> dict:
    labels = [r.label for r in ds.episodes]
    return {"n": len(labels), "success": labels.count(0), "failure": labels.count(1), "per_task": ds.counts()}


@dataclass
class _State:
    epoch: int = 0                       # the epoch in progress (or next to start)
    batch: int = 0                       # batches of that epoch already done
    loss_sum: float = 0.0                # train loss summed over that epoch's items so far
    seen: int = 0
    correct: int = 0
    best_f1: float = -1.0
    best_loss: float = math.inf
    best_epoch: int = -1
    bad_epochs: int = 0
    finished: bool = False
    stopped_early: bool = False
    log: list = field(default_factory=list)
    data_s: float = 0.0                  # this epoch's time waiting for batches
    compute_s: float = 0.0               # this epoch's forward/backward time


def _datasets(opts: TrainOptions, modalities, pre):
    """The train split as trained on (random frame draws, augmentation), and the train, val and test splits as
    scored (the fixed draw, no augmentation: what ``fino-sim eval`` feeds the model)."""
    from fino_sim.data.cache import CachedFailureDataset
    from fino_sim.data.preprocess import AugmentConfig

    common = dict(tasks=opts.tasks, modalities=modalities, preprocess=pre, seed=opts.seed, annotations=opts.annotations)
    train = CachedFailureDataset(opts.data, split="train", augment=AugmentConfig.paper(), **common)
    train_eval = CachedFailureDataset(opts.data, split="train", draw="fixed", **common)
    val = CachedFailureDataset(opts.data, split="val", draw="fixed", **common)
    test = CachedFailureDataset(opts.data, split="test", draw="fixed", **common)
    for name, ds in (("train", train), ("val", val), ("test", test)):
        if len(ds) == 0:
            raise ValueError(f"the {name} split of {opts.data} is empty ({len(train)} train, {len(val)} val, "
                             f"{len(test)} test episodes); the reference split needs a few episodes of each label "
                             f"per task")
        check_preprocess(pre, ds.preprocess, what=f"the {name} dataset's preprocessing")
    return train, train_eval, val, test


@torch.no_grad()
def input_stats(dataset, modalities, batch_size: int = 8) -> dict:
    """modality -> (mean, std) per channel (RGB, depth) or MFCC coefficient (audio) over ``dataset``'s items.

    Frames: every pixel of every frame drawn. MFCCs: the windows that hold MFCCs (the zero padding is left
    out). Sums in float64, one pass (the population standard deviation).
    """
    loader, sampler = make_loader(dataset, batch_size, seed=0, shuffle=False)
    sampler.set_epoch(dataset.epoch)
    sums: dict[str, list] = {}
    for batch in loader:
        for m in modalities:
            x = batch[m].double()
            if m == "audio":                                   # (B, n_mfcc, windows) -> (n_mfcc, held windows)
                held = (x != 0).any(dim=1)
                v = x.permute(1, 0, 2)[:, held]
            else:                                              # (B, T, C, S, S) -> (C, pixels)
                v = x.transpose(0, 2).reshape(x.shape[2], -1)
            acc = sums.setdefault(m, [0, 0.0, 0.0])
            acc[0] += v.shape[1]
            acc[1] = acc[1] + v.sum(dim=1)
            acc[2] = acc[2] + (v * v).sum(dim=1)
    out = {}
    for m in modalities:
        n, s1, s2 = sums[m]
        if n == 0:
            raise ValueError(f"no {m} input to compute statistics from in {dataset.root} ({len(dataset)} episodes)")
        mean = s1 / n
        out[m] = (mean.float(), (s2 / n - mean * mean).clamp(min=0).sqrt().float())
    return out


def lr_at(step: int, total: int, base: float, cfg: FinoNetConfig, steps_per_epoch: int) -> float:
    """The learning rate of optimizer step ``step`` (0-based) of ``total``: a linear warm-up over
    ``cfg.warmup_epochs``, then constant or a cosine decay to zero at the end of the epoch cap."""
    warm = cfg.warmup_epochs * steps_per_epoch
    if step < warm:
        return base * (step + 1) / warm
    if cfg.lr_schedule == "constant" or total <= warm:
        return base
    return base * 0.5 * (1.0 + math.cos(math.pi * (step - warm) / (total - warm)))


def class_weights(dataset) -> torch.Tensor:
    """Inverse class frequency of the split, ``n / (2 n_c)`` (1, 1 for a balanced split)."""
    labels = np.array([r.label for r in dataset.episodes])
    counts = np.array([(labels == c).sum() for c in (0, 1)], dtype=np.float64)
    return torch.tensor(len(labels) / (2 * np.maximum(counts, 1)), dtype=torch.float32)


def run(opts: TrainOptions, after_batch: Optional[Callable[[int, int], None]] = None, log=None) -> dict:
    """Train or fine-tune as ``opts`` says; returns the content of ``metrics.json``.

    ``after_batch(epoch, batch)`` is called after every optimizer step (tests use it to kill a run).
    ``log``: where progress lines go (default stderr). ``opts.threads`` applies for this call only.
    """
    threads = torch.get_num_threads()
    try:
        return _run(opts, after_batch, log or sys.stderr)
    finally:
        torch.set_num_threads(threads)


def _run(opts: TrainOptions, after_batch, log) -> dict:
    out = Path(opts.out)
    state_path, best_path = out / "last.pt", out / "best.pt"
    metrics_path, log_path = out / "metrics.json", out / "train_log.jsonl"
    device = _resolve_device(opts)
    # Threads beyond the free cores cost far more than they give: on this 2-core machine, with another process
    # busy, the small model's forward took 14 ms on 1 thread and 400-500 ms on 2 (threads waiting on each other).
    torch.set_num_threads(opts.threads or max(1, (os.cpu_count() or 1) - opts.num_workers))
    resume = opts.resume and state_path.exists()
    if not opts.resume and (state_path.exists() or metrics_path.exists()):
        raise ValueError(f"{out} already holds a run (last.pt / metrics.json); pass --resume to continue it "
                         f"or choose another --out")

    # model and preprocessing
    start_ckpt = None
    if opts.checkpoint is not None:
        model, start_ckpt = load_checkpoint(opts.checkpoint)
        cfg, modalities = model.config, model.modalities
        pre = preprocess_from_dict(start_ckpt["preprocess"], where=f"checkpoint {opts.checkpoint}")
        pre_expected = preprocess_for(cfg, pre)
        check_preprocess(pre, pre_expected, what=f"the sizes of checkpoint {opts.checkpoint}'s model config")
    else:
        cfg = opts.model_config()
        modalities = opts.modalities
        torch.manual_seed(opts.seed)
        model = FinoNet(cfg, modalities)
        from fino_sim.data.preprocess import PreprocessConfig
        pre = preprocess_for(cfg, PreprocessConfig(use_recorded_phases=opts.recorded_phases))
    vgg_init = None
    if opts.checkpoint is None and cfg.variant != "finonet":
        # the file's weights, or random VGG16 weights from the run's seed (a generator of their own: the global
        # torch RNG, which dropout draws from, is left where torch.manual_seed put it); a resumed run then loads
        # its last.pt over them, and its metrics still describe the initialization
        vgg = load_vgg16_weights(opts.vgg_weights) if opts.vgg_weights else random_vgg16_state(opts.seed)
        vgg_init = init_from_vgg(model, vgg).summary()
    batch_size = opts.batch_size or cfg.batch_size
    lr = opts.lr or cfg.lr
    train_ds, train_eval_ds, val_ds, test_ds = _datasets(opts, modalities, pre)
    if opts.train_episodes is not None:
        for ds in (train_ds, train_eval_ds):
            subset_train(ds, opts.train_episodes, opts.seed)
    if opts.checkpoint is None:
        norm_source = "train split" if opts.normalize else "none"
    else:
        norm_source = "train split" if opts.renormalize else "checkpoint"
    if not resume and norm_source == "train split":
        # before any step: the statistics are part of the model from its first forward pass on (a resumed run
        # has them in its last.pt)
        model.input_norm.set_stats(input_stats(train_eval_ds, model.input_norm.modalities, batch_size))
    params = apply_freeze(model, opts.freeze)
    model.to(device)
    optimizer = torch.optim.Adam(params, lr=lr, weight_decay=cfg.weight_decay)
    scaler = torch.amp.GradScaler("cuda", enabled=opts.amp)
    st = _State()
    if resume:
        saved = read_checkpoint(state_path)
        ts = saved.get("train_state")
        if ts is None:
            raise CheckpointError(f"{state_path} holds no training state; it is not a run's last.pt")
        old, new = ts["options"], opts.fingerprint()
        diffs = [f"{k}: {old.get(k)!r} then, {new.get(k)!r} now"
                 for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k)]
        if not diffs and cfg.lr_schedule != "constant" and ts.get("epochs", opts.epochs) != opts.epochs:
            diffs = [f"epochs: {ts['epochs']!r} then, {opts.epochs!r} now (the {cfg.lr_schedule} learning-rate "
                     f"schedule spans the epoch cap)"]
        if diffs:
            raise ValueError(f"--resume: {out} was started with other options ({'; '.join(diffs)}); "
                             f"only {', '.join(RESUMABLE_CHANGES)} may change")
        model.load_state_dict(saved["state_dict"], strict=True)
        model.to(device)
        optimizer.load_state_dict(ts["optimizer"])
        scaler.load_state_dict(ts["scaler"])
        torch.set_rng_state(ts["torch_rng"])
        if device.type == "cuda" and ts.get("cuda_rng") is not None:
            torch.cuda.set_rng_state(ts["cuda_rng"])
        st = _State(**ts["state"])
    out.mkdir(parents=True, exist_ok=True)

    train_loader, train_sampler = make_loader(train_ds, batch_size, opts.seed, shuffle=True,
                                              num_workers=opts.num_workers)
    val_loader, _ = make_loader(val_ds, batch_size, opts.seed, shuffle=False, num_workers=opts.num_workers)
    fit_loader, _ = make_loader(train_eval_ds, batch_size, opts.seed, shuffle=False, num_workers=opts.num_workers)
    test_loader, _ = make_loader(test_ds, batch_size, opts.seed, shuffle=False, num_workers=opts.num_workers)
    n_batches = math.ceil(len(train_ds) / batch_size)
    info = {"config": cfg.to_dict(), "modalities": list(modalities), "preprocess": pre.to_dict(), "lr": lr,
            "batch_size": batch_size, "options": opts.fingerprint()}
    if cfg.variant != "finonet":
        info["vgg_weights"] = opts.vgg_weights

    def save_state():
        ts = {"options": opts.fingerprint(), "epochs": opts.epochs,
              "optimizer": optimizer.state_dict(), "scaler": scaler.state_dict(),
              "torch_rng": torch.get_rng_state(),
              "cuda_rng": torch.cuda.get_rng_state() if device.type == "cuda" else None,
              "state": asdict(st)}
        save_checkpoint(state_path, model, preprocess=pre, train_state=ts)

    def write_log():
        _atomic_text(log_path, "".join(json.dumps(e) + "\n" for e in st.log))

    from tqdm import tqdm

    weights = class_weights(train_ds) if cfg.class_balance else None
    loss_fn = nn.CrossEntropyLoss(weight=None if weights is None else weights.to(device))
    total_steps = opts.epochs * n_batches
    majority_acc = _majority_accuracy(train_eval_ds)
    bar = tqdm(total=opts.epochs * n_batches, initial=min(st.epoch, opts.epochs) * n_batches + st.batch,
               disable=not opts.progress, file=log, dynamic_ncols=True,
               desc="fine-tune" if opts.checkpoint else "train")
    t_run = time.perf_counter()
    try:
        while not st.finished and st.epoch < opts.epochs:
            epoch = st.epoch
            train_sampler.set_epoch(epoch, start=st.batch * batch_size)
            _train_mode(model, opts.freeze)
            t_epoch = t_wait = time.perf_counter()
            for batch in train_loader:
                t_got = time.perf_counter()
                st.data_s += t_got - t_wait
                inputs = model_inputs(batch, modalities, device)
                y = batch["label"].to(device)
                for group in optimizer.param_groups:
                    group["lr"] = lr_at(epoch * n_batches + st.batch, total_steps, lr, cfg, n_batches)
                optimizer.zero_grad(set_to_none=True)
                with torch.autocast(device_type=device.type, enabled=opts.amp):
                    logits = model(**inputs)
                    loss = loss_fn(logits.float(), y)
                scaler.scale(loss).backward()
                scaler.step(optimizer)
                scaler.update()
                st.loss_sum += float(loss.detach()) * len(y)
                st.seen += len(y)
                st.correct += int((logits.detach().argmax(1) == y).sum())
                st.batch += 1
                t_wait = time.perf_counter()
                st.compute_s += t_wait - t_got
                bar.update(1)
                bar.set_postfix(epoch=epoch + 1, loss=f"{st.loss_sum / st.seen:.4f}",
                                val_f1="-" if not st.log else f"{st.log[-1]['val_f1']:.3f}")
                if opts.checkpoint_every and st.batch % opts.checkpoint_every == 0 and st.batch < n_batches:
                    save_state()
                if after_batch is not None:
                    after_batch(epoch, st.batch)
                t_wait = time.perf_counter()
            train_s = time.perf_counter() - t_epoch
            p = predict(model, val_loader, device, opts.amp)
            val = classification_metrics(p["y"], p["score"])
            entry = {"epoch": epoch + 1, "train_loss": st.loss_sum / max(st.seen, 1),
                     "train_acc": st.correct / max(st.seen, 1), "val_loss": p["loss"], "val_f1": val["f1"],
                     "val_acc": val["accuracy"], "val_auroc": val["auroc"], "train_s": round(train_s, 3),
                     "data_wait_s": round(st.data_s, 3), "compute_s": round(st.compute_s, 3),
                     "samples_per_s": round(st.seen / train_s, 3) if train_s > 0 else None}
            better = val["f1"] > st.best_f1 or (val["f1"] == st.best_f1 and p["loss"] < st.best_loss)
            if better:
                st.best_f1, st.best_loss, st.best_epoch, st.bad_epochs = val["f1"], p["loss"], epoch + 1, 0
                save_checkpoint(best_path, model, preprocess=pre, epoch=epoch + 1, val=val, val_loss=p["loss"],
                                train=info)
            else:
                st.bad_epochs += 1
            entry["best"] = better
            entry["lr"] = optimizer.param_groups[0]["lr"]
            if epoch + 1 == opts.learning_check_epoch:
                fit = predict(model, fit_loader, device, opts.amp)
                fit_m = classification_metrics(fit["y"], fit["score"])
                entry.update(train_eval_acc=fit_m["accuracy"], train_eval_f1=fit_m["f1"],
                             majority_acc=majority_acc)
                if fit_m["accuracy"] < majority_acc + LEARNING_MARGIN:
                    msg = (f"learning check: after epoch {epoch + 1} the model scores its own training split "
                           f"(eval mode: no dropout, no augmentation) at accuracy {fit_m['accuracy']:.3f}, within "
                           f"{LEARNING_MARGIN} of the majority class's {majority_acc:.3f}: it is not learning; "
                           f"check the inputs and the learning rate before reading its scores")
                    entry["learning_warning"] = msg
                    warnings.warn(msg, LearningCheckWarning, stacklevel=2)
                    print(msg, file=log)
            st.log.append(entry)
            st_wait = st.data_s
            st.epoch, st.batch, st.loss_sum, st.seen, st.correct = epoch + 1, 0, 0.0, 0, 0
            st.data_s = st.compute_s = 0.0
            if st.bad_epochs >= opts.patience:
                st.finished = st.stopped_early = True
            write_log()
            save_state()
            line = (f"epoch {epoch + 1}: train loss {entry['train_loss']:.4f}, val F1 {val['f1']:.3f} "
                    f"(loss {p['loss']:.4f}){' (best)' if better else ''}; {entry['samples_per_s']} samples/s, "
                    f"waited {st_wait:.1f} s for data of {train_s:.1f} s")
            if opts.progress:
                bar.write(line, file=log)
            else:
                print(line, file=log)
    finally:
        bar.close()

    if metrics_path.exists() and st.finished:
        return json.loads(metrics_path.read_text())
    best_model, best = load_checkpoint(best_path)
    best_model.to(device)
    p = predict(best_model, test_loader, device, opts.amp)
    test = metrics_report(p["y"], p["score"], p["task"])
    test["loss"] = p["loss"]
    val_p = predict(best_model, val_loader, device, opts.amp)
    val = metrics_report(val_p["y"], val_p["score"], val_p["task"])
    val["loss"] = val_p["loss"]
    fit_p = predict(best_model, fit_loader, device, opts.amp)
    fit = metrics_report(fit_p["y"], fit_p["score"], fit_p["task"])
    fit["loss"] = fit_p["loss"]
    check = next((e for e in st.log if "train_eval_acc" in e), None)
    if best["epoch"] == opts.epochs and opts.epochs > 1:
        print(f"the best validation epoch is the last allowed ({opts.epochs}): the model may still be improving; "
              f"train longer (--epochs)", file=log)
    from fino_sim import __version__

    result = {"command": "finetune" if opts.checkpoint else "train", "data": str(opts.data), "out": str(out),
              "modalities": list(modalities), "config": cfg.to_dict(), "preprocess": _jsonable(pre.to_dict()),
              "options": _jsonable(opts.fingerprint()), "lr": lr, "batch_size": batch_size, "seed": opts.seed,
              "start_checkpoint": opts.checkpoint, "freeze": opts.freeze,
              "variant": cfg.variant, "model_name": model_name(cfg.variant, modalities),
              "vgg_weights": opts.vgg_weights if cfg.variant != "finonet" else None, "vgg_init": vgg_init,
              "train_episodes": opts.train_episodes,
              "splits": {name: _split_summary(ds)
                         for name, ds in (("train", train_ds), ("val", val_ds), ("test", test_ds))},
              "best_epoch": best["epoch"], "epochs_run": st.epoch, "stopped_early": st.stopped_early,
              "best_at_cap": best["epoch"] == opts.epochs,
              "train": fit, "val": val, "test": test,
              "learning_check": None if check is None else {
                  "epoch": check["epoch"], "train_eval_accuracy": check["train_eval_acc"],
                  "majority_accuracy": check["majority_acc"], "warned": "learning_warning" in check},
              "normalization": {"source": norm_source, "stats": best_model.input_norm.stats()},
              "test_predictions": [{"task": t, "bag": b, "label": int(yy), "score": float(s)}
                                   for t, b, yy, s in zip(p["task"], p["bag"], p["y"], p["score"], strict=True)],
              "wall_s_this_process": round(time.perf_counter() - t_run, 2), "fino_sim_version": __version__}
    st.finished = True
    _atomic_text(metrics_path, json.dumps(result, indent=1) + "\n")
    save_state()
    return result


class LearningCheckWarning(UserWarning):
    """A training run whose model scores its own training split near the majority class's accuracy."""


def _majority_accuracy(dataset) -> float:
    labels = [r.label for r in dataset.episodes]
    return max(labels.count(0), labels.count(1)) / max(len(labels), 1)


def _jsonable(d):
    if isinstance(d, dict):
        return {k: _jsonable(v) for k, v in d.items()}
    if isinstance(d, (list, tuple)):
        return [_jsonable(v) for v in d]
    return d
