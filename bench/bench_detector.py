"""FINO-Net speed and memory: training samples/s, inference ms per episode, peak memory, per config.

    python bench/bench_detector.py                              # paper and small on the CPU
    python bench/bench_detector.py --configs small --data data/sim   # also data loading items/s, cached or not
    python bench/bench_detector.py --device cuda                # on a GPU: forward ms and peak GPU memory too

Each config runs in its own child process, so its peak resident memory (``ru_maxrss``) is its own. Inputs
are random tensors of the config's shapes (speed does not depend on their values). Training is forward +
backward + Adam step on a batch; inference is ``eval()`` forward of one episode under ``no_grad``. The
paper config is ~100 GMAC per episode forward (8 frames of 224x224 through 64/128/128-filter blocks), so
on a CPU it runs with batch 2 and two iterations by default.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time


def _inputs(cfg, b, device):
    import torch

    g = torch.Generator().manual_seed(0)
    s, t = cfg.image_size, cfg.n_frames
    return {"rgb": torch.rand(b, t, 3, s, s, generator=g).to(device),
            "depth": torch.rand(b, t, 1, s, s, generator=g).to(device),
            "audio": (100 * torch.randn(b, cfg.n_mfcc, cfg.n_windows, generator=g)).to(device)}


def _sync(device):
    import torch

    if device.type == "cuda":
        torch.cuda.synchronize()


def measure(name: str, device: str, train_batch: int, train_iters: int, infer_iters: int, threads) -> dict:
    import torch

    from fino_sim.detector import FinoNet, FinoNetConfig

    if threads:
        torch.set_num_threads(threads)
    dev = torch.device(device)
    cfg = FinoNetConfig.named(name)
    torch.manual_seed(0)
    model = FinoNet(cfg).to(dev)
    n_params = sum(p.numel() for p in model.parameters())
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    x = _inputs(cfg, train_batch, dev)
    y = torch.arange(train_batch, device=dev) % 2
    model.train()
    times = []
    for i in range(train_iters + 1):                 # the first step warms up (allocator, kernels) and is not timed
        _sync(dev)
        t0 = time.perf_counter()
        opt.zero_grad()
        torch.nn.functional.cross_entropy(model(**x), y).backward()
        opt.step()
        _sync(dev)
        if i:
            times.append(time.perf_counter() - t0)
    train_sps = train_batch * len(times) / sum(times)
    model.eval()
    x1 = _inputs(cfg, 1, dev)
    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    times = []
    with torch.no_grad():
        for i in range(infer_iters + 1):
            _sync(dev)
            t0 = time.perf_counter()
            model(**x1)
            _sync(dev)
            if i:
                times.append(time.perf_counter() - t0)
    out = {"config": name, "device": device, "params_M": round(n_params / 1e6, 3), "threads": torch.get_num_threads(),
           "train_batch": train_batch, "train_iters": train_iters, "train_samples_per_s": round(train_sps, 3),
           "infer_iters": infer_iters, "infer_ms_per_episode": round(1000 * sorted(times)[len(times) // 2], 2),
           "peak_rss_MB": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)}
    if dev.type == "cuda":
        out["peak_gpu_infer_MB"] = round(torch.cuda.max_memory_allocated() / 2**20, 1)
        out["gpu"] = torch.cuda.get_device_name()
    return out


def measure_data(root: str, name: str, n: int) -> dict:
    """Items/s of FailureDataset and of CachedFailureDataset (second pass: MFCCs from the cache)."""
    import warnings

    from fino_sim.data import FailureDataset
    from fino_sim.data.cache import CachedFailureDataset
    from fino_sim.detector import FinoNetConfig
    from fino_sim.detector.checkpoint import preprocess_for

    pre = preprocess_for(FinoNetConfig.named(name))
    out = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        plain = FailureDataset(root, split="all", preprocess=pre)
        cached = CachedFailureDataset(root, split="all", preprocess=pre)
    n = min(n, len(plain))
    plain[n % len(plain)]        # warm-up: librosa's first call loads its filters and JIT caches
    # the cache's second pass is another epoch: new frames are drawn and read, the MFCCs come from the cache
    runs = (("reader", plain, 0), ("cached, first epoch", cached, 0), ("cached, next epoch", cached, 1))
    for label, ds, epoch in runs:
        ds.set_epoch(epoch)
        t0 = time.perf_counter()
        for i in range(n):
            ds[i]
        out[label] = round(n / (time.perf_counter() - t0), 2)
    return {"config": name, "data": root, "items": n, "items_per_s": out}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--configs", default="paper,small")
    ap.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    ap.add_argument("--paper-batch", type=int, default=2)
    ap.add_argument("--paper-iters", type=int, default=2)
    ap.add_argument("--small-batch", type=int, default=8)
    ap.add_argument("--small-iters", type=int, default=5)
    ap.add_argument("--data", default=None, help="a dataset folder: also time loading items (small config's sizes)")
    ap.add_argument("--data-items", type=int, default=20)
    ap.add_argument("--one", default=None, help=argparse.SUPPRESS)      # child process: one config, JSON out
    args = ap.parse_args(argv)
    if args.one:
        paper = args.one == "paper"
        iters = args.paper_iters if paper else args.small_iters
        print(json.dumps(measure(args.one, args.device, args.paper_batch if paper else args.small_batch, iters,
                                 iters if paper else 4 * iters, args.threads)))
        return 0
    rows = []
    for name in args.configs.split(","):
        cmd = [sys.executable, __file__, "--one", name, "--device", args.device, "--paper-batch", str(args.paper_batch),
               "--paper-iters", str(args.paper_iters), "--small-batch", str(args.small_batch),
               "--small-iters", str(args.small_iters)] + (["--threads", str(args.threads)] if args.threads else [])
        res = subprocess.run(cmd, capture_output=True, text=True, env=os.environ)
        if res.returncode:
            print(res.stderr, file=sys.stderr)
            return res.returncode
        rows.append(json.loads(res.stdout.strip().splitlines()[-1]))
        print(json.dumps(rows[-1]), flush=True)
    print("\n| config | device | params (M) | threads | train batch | train samples/s | inference ms/episode "
          "| peak RSS MB |"
          + (" peak GPU MB (inference) |" if args.device == "cuda" else ""))
    print("|---|---|---:|---:|---:|---:|---:|---:|" + ("---:|" if args.device == "cuda" else ""))
    for r in rows:
        print(f"| {r['config']} | {r['device']} | {r['params_M']} | {r['threads']} | {r['train_batch']} | "
              f"{r['train_samples_per_s']} | {r['infer_ms_per_episode']} | {r['peak_rss_MB']} |"
              + (f" {r['peak_gpu_infer_MB']} |" if args.device == "cuda" else ""))
    if args.data:
        print(json.dumps(measure_data(args.data, "small", args.data_items)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
