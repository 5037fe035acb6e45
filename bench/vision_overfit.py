"""How fast the small FINO-Net's visual branch can memorise a few episodes, per variant (run by hand).

    python bench/vision_overfit.py --data data/recipe200                       # every variant
    python bench/vision_overfit.py --data data/recipe200 --variants small,lr1e-3

40 training episodes (every third of the train split), RGB-D, the fixed frame draw, no augmentation, the training
split's input statistics; a plain loop of Adam steps on batches of 8 in an order from ``default_rng(0)``, the
weights from ``torch.manual_seed(0)``. Prints the eval-mode accuracy on those 40 episodes every 5 epochs: a
model that needs many epochs here starts slowly whatever the data's difficulty.
"""
import argparse
import time
from dataclasses import replace

import numpy as np
import torch

from fino_sim.data.cache import CachedFailureDataset
from fino_sim.detector.checkpoint import preprocess_for
from fino_sim.detector.model import FinoNet, FinoNetConfig
from fino_sim.detector.train import input_stats

MODS = ("rgb", "depth")
#: name -> (FinoNetConfig fields over small(), normalise the inputs)
VARIANTS = {
    "small": ({}, True),
    "pooled": (dict(visual_feature="pool", feature_norm=False), True),     # small's visual feature before the sweep
    "pooled-fnorm": (dict(visual_feature="pool"), True),
    "flat-nofnorm": (dict(feature_norm=False), True),
    "dropout0": (dict(dropout=0.0), True),
    "lr1e-3": (dict(lr=1e-3), True),
    "nobn": (dict(batch_norm=False), True),
    "fb1": (dict(forget_bias=1.0), True),
    "raw": ({}, False),
}


def trial(cfg: FinoNetConfig, normalize: bool, stats, x: dict, y: torch.Tensor, epochs: int) -> list[float]:
    torch.manual_seed(0)
    model = FinoNet(cfg, MODS)
    if normalize:
        model.input_norm.set_stats(stats)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    order, accs = np.random.default_rng(0), []
    for epoch in range(epochs):
        model.train()
        for b in np.array_split(order.permutation(len(y)), len(y) // 8):
            b = torch.from_numpy(b)
            loss = torch.nn.functional.cross_entropy(model(**{m: x[m][b] for m in MODS}), y[b])
            opt.zero_grad()
            loss.backward()
            opt.step()
        if epoch % 5 == 4:
            model.eval()
            with torch.no_grad():
                accs.append(round(float((model(**x).argmax(1) == y).float().mean()), 2))
    return accs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--epochs", type=int, default=25)
    args = ap.parse_args()
    torch.set_num_threads(1)
    small = FinoNetConfig.small()
    ds = CachedFailureDataset(args.data, split="train", modalities=MODS, preprocess=preprocess_for(small), draw="fixed")
    items = [ds[i] for i in range(0, len(ds), 3)][:40]
    x = {m: torch.stack([it[m] for it in items]) for m in MODS}
    y = torch.stack([it["label"] for it in items])
    stats = input_stats(ds, MODS)
    print(f"{len(y)} episodes, {int(y.sum())} failures; eval-mode accuracy every 5 epochs")
    for name in args.variants.split(","):
        fields, normalize = VARIANTS[name]
        t0 = time.perf_counter()
        accs = trial(replace(small, **fields), normalize, stats, x, y, args.epochs)
        print(f"{name}: {accs} ({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
