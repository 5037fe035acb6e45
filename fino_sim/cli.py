"""The ``fino-sim`` command: one verb per job (validate, generate, show, stats).

Every verb's help ends with an example. Every error goes through :func:`main`: bad input (an unknown task,
mode or robot, a value out of range, a dataset that does not read, a path that is missing, is a file where a
folder is needed or the other way round) prints ``fino-sim: error: <message>`` on stderr and exits with
status 2; a run that cannot go on (an output folder locked by another run, a dead worker, a full disk)
prints the same and exits with status 1. ``FINO_SIM_TRACEBACK=1`` re-raises instead, for a traceback.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import sys
import textwrap
from dataclasses import fields
from pathlib import Path
from typing import Optional, Sequence

from ._logging import quiet_robosuite_logs

PROG = "fino-sim"
EXIT_USAGE = 2
EXIT_FAILED = 1
EXIT_INTERRUPTED = 130      # 128 + SIGINT, what a shell reports for Ctrl-C


class _Formatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Shows defaults, except for flags and options whose default is None (their help says it)."""

    def _get_help_string(self, action):
        if action.default is None or action.default is False or action.default is argparse.SUPPRESS:
            return action.help
        return super()._get_help_string(action)


# ----------------------------------------------------------------------------- verbs
def cmd_validate(args) -> int:
    """Run episodes without injection and with every failure mode of each task (physics only) and print a
    markdown table of success/failure rates, dominant failure type, onset, near misses, invalid episodes and
    seconds per episode, then the acceptance check (the exit status is 0 even when criteria fail).

    example:
      fino-sim validate --task all --seeds 50 --robot Baxter
      fino-sim validate --task place,pour --seeds 5 --robot Panda --severities 1.0 --workers 2
      fino-sim validate --task pour --seeds 50 --severities 1.0 --log pour50.jsonl   # re-run to resume
      fino-sim validate --task all --seeds 50 --backend ray --address auto   # on the Ray cluster of this node
      fino-sim validate --task all --seeds 20 --robot Baxter --domain shifted --log shifted20.jsonl
    """
    import time

    from .validate import check_acceptance, contact_report, default_workers, format_table, unchecked_criteria, validate

    workers = default_workers() if args.workers is None else args.workers
    if args.log is not None:
        _check_file_path(args.log, "--log")
    backend = _ray_backend(args, initializer=quiet_robosuite_logs)
    with backend or contextlib.nullcontext():
        workers = workers if backend is None else backend.slots()
        t0 = time.perf_counter()
        rows = validate(args.task, args.seeds, robot=args.robot, severities=args.severities,
                        workers=workers, progress=not args.no_progress, log=args.log,
                        **({} if backend is None else {"backend": backend}),
                        **({} if args.domain is None else {"domain": args.domain}))
        wall = time.perf_counter() - t0
    print(format_table(rows))
    episodes = sum(r["n"] for r in rows)
    print(f"\n{episodes} episodes, robot {args.robot}, domain {args.domain or 'failure'}, {workers} worker(s), "
          f"{wall:.1f} s wall; "
          f"s/episode excludes building the envs ({sum(r['build_s'] for r in rows):.1f} s in all)"
          + (f"; episodes already in {args.log} were reused, not re-run" if args.log else ""))
    print("\n".join(["", *contact_report(rows)]))
    violated = check_acceptance(rows)
    for note in unchecked_criteria(rows):
        print(f"not checked: {note}")
    if violated:
        print(f"\nacceptance: {len(violated)} criteria violated:")
        print("\n".join(f"  - {v}" for v in violated))
    else:
        print("\nacceptance: all criteria met (clean success >= 90%, failure >= 90% at severity 1.0 with the aimed "
              "type dominant, invalid <= 1%)")
    return 0


def cmd_generate(args) -> int:
    """Simulate episodes (RGB-D frames, contact audio, physics labels) and write them in the FAILURE dataset
    layout. Re-running the same command resumes: finished episodes are kept, missing ones generated.

    example:
      fino-sim generate --task all --n 2 --robot Panda --out data/sim
      fino-sim generate --task pour --n 500 --out data/sim --failure-rate 0.6 --modes spill,drop --workers 2
      fino-sim generate --task all --n 10000 --out /shared/sim --backend ray --address HEAD_IP:6379   # Ray cluster
      fino-sim generate --task all --n 200 --domain randomized --audio-background recordings/ --out data/pretrain
    """
    from .data import generate as gen

    config = gen.GenerateConfig(
        tasks=args.task, n=args.n, out=args.out, failure_rate=args.failure_rate, modes=args.modes,
        severity=args.severity, seed=args.seed, workers=args.workers, robot=args.robot, size=args.size,
        fps=args.fps, arm_camera=args.arm_camera, twins=args.twins, domain=args.domain,
        audio_background=args.audio_background)
    _check_folder_path(args.out, "--out")
    backend = _ray_backend(args)
    try:
        with backend or contextlib.nullcontext():
            if backend is not None:
                config.workers = backend.slots()    # what dataset.json records as this run's workers
            summary = gen.generate(config, progress=not args.no_progress,
                                   **({} if backend is None else {"backend": backend}))
    except KeyboardInterrupt:
        print(f"\n{PROG}: interrupted; re-run the same command to resume", file=sys.stderr)
        return EXIT_INTERRUPTED
    print(gen.summary_line(summary))
    return 0


def cmd_show(args) -> int:
    """Look at a dataset: an animated GIF of one bag (RGB | depth, phase and label overlaid) plus its audio
    plot, or a contact sheet of several episodes (first / middle / last frame, label, failure type).

    example:
      fino-sim show data/sim --bag pour/12 --out show/
      fino-sim show data/sim --sheet 20 --out show/
    """
    from .data.show import contact_sheet, show_episode

    root = _dataset_dir(args.data)
    _check_folder_path(args.out, "--out")
    if args.bag is not None:
        written = show_episode(root, args.bag, args.out)
        print(f"wrote {written['gif']}" + (f" and {written['audio_png']}" if written["audio_png"] else ""))
    else:
        if args.sheet < 1:
            raise ValueError(f"--sheet must be >= 1 episodes, got {args.sheet}")
        print(f"wrote {contact_sheet(root, args.sheet, Path(args.out) / 'contact_sheet.png')}")
    return 0


def cmd_stats(args) -> int:
    """Print what a dataset holds: counts per task x label x failure type, mean episode length, onset
    distribution and the near-miss share (generated data from its meta files, real FAILURE data from its
    annotation.txt files).

    example:
      fino-sim stats data/sim
    """
    from .data.stats import dataset_stats, format_stats

    print(format_stats(dataset_stats(_dataset_dir(args.data))))
    return 0


def _run_training(args, **kw) -> int:
    from .detector.train import TrainOptions, run

    opts = TrainOptions(data=args.data, out=args.out, epochs=args.epochs, patience=args.patience, tasks=args.tasks,
                        batch_size=args.batch_size, lr=args.lr, num_workers=args.num_workers, device=args.device,
                        amp=args.amp, seed=args.seed, resume=args.resume, checkpoint_every=args.checkpoint_every,
                        threads=args.threads, progress=not args.no_progress, annotations=args.annotations, **kw)
    res = run(opts)
    t = res["test"]["overall"]
    sizes = ", ".join(f"{s} {res['splits'][s]['n']}" for s in ("train", "val", "test"))
    model = ""         # finonet runs print the line as they always have
    if res.get("variant", "finonet") != "finonet":
        weights = res["vgg_weights"] or "random VGG weights"
        model = f" [{res['model_name']}{', ' + weights if res['command'] == 'train' else ''}]"
    print(f"train (eval mode): weighted F1 {res['train']['overall']['f1']:.3f} (majority class "
          f"{res['train']['overall']['majority']['f1']:.3f}) on {res['train']['overall']['n']} episodes")
    print(f"test{model}: weighted F1 {t['f1']:.3f} (majority class {t['majority']['f1']:.3f}), "
          f"accuracy {t['accuracy']:.3f}, AUROC {'-' if t['auroc'] is None else format(t['auroc'], '.3f')} "
          f"on {t['n']} episodes; best epoch "
          f"{res['best_epoch']} of {res['epochs_run']}; splits {sizes} -> {Path(args.out) / 'metrics.json'}")
    return 0


def cmd_train(args) -> int:
    """Train FINO-Net on a dataset in the FAILURE layout: early stopping on the validation split, the test split
    scored once at the end with the best-validation checkpoint. Writes best.pt, last.pt (resumable state),
    train_log.jsonl (one line per epoch) and metrics.json (class-weighted precision/recall/F1, accuracy, AUROC,
    confusion, overall and per task, beside the majority class) into --out.

    example:
      fino-sim train --data data/sim --modalities rgb,depth,audio --config small --epochs 50 --out runs/sim
      fino-sim train --data data/sim --config paper --device cuda --amp --num-workers 4 --out runs/paper --resume
      fino-sim train --data data/sim --modalities rgb,depth --variant pretrained --vgg-weights vgg16.pth --out runs/f
    """
    return _run_training(args, modalities=args.modalities, config=args.config, variant=args.variant,
                         vgg_weights=args.vgg_weights, recorded_phases=args.recorded_phases)


def cmd_finetune(args) -> int:
    """Fine-tune a trained FINO-Net checkpoint on other data, e.g. the real FAILURE dataset (640x480 frames are
    cropped as the reference does; annotation.txt with or without onset times, or the released label files via
    --annotations; only bags with every modality the model needs). The model's modalities, sizes and
    preprocessing come from the checkpoint. Same outputs as train.

    example:
      fino-sim finetune --checkpoint runs/sim/best.pt --data FAILURE --annotations labels --freeze vision --out ft
      fino-sim finetune --checkpoint runs/sim/best.pt --data FAILURE --freeze none --lr 1e-4 --epochs 30 --out runs/real
      fino-sim finetune --checkpoint runs/sim/best.pt --data FAILURE --renormalize --out runs/real_renorm
    """
    return _run_training(args, checkpoint=args.checkpoint, freeze=args.freeze, renormalize=args.renormalize)


def _add_domain_option(p: argparse.ArgumentParser) -> None:
    from .domains import PRESETS

    p.add_argument("--domain", default=None, metavar="NAME|FILE",
                   help=f"what the randomized quantities are drawn from: a preset ({', '.join(PRESETS)}) or a "
                        ".toml/.json file that starts from one (docs/domains.md); default: failure")


def _add_training_options(p: argparse.ArgumentParser, tasks_help: str) -> None:
    p.add_argument("--data", required=True, help="dataset folder in the FAILURE layout (generated or real)")
    p.add_argument("--out", required=True, help="run folder (best.pt, last.pt, train_log.jsonl, metrics.json)")
    # TrainOptions' defaults (not imported here: that would load torch for every verb)
    p.add_argument("--epochs", type=int, default=60, help="most epochs to train")
    p.add_argument("--patience", type=int, default=15, help="stop after this many epochs without a better val F1")
    p.add_argument("--tasks", default="all", help=tasks_help)
    p.add_argument("--batch-size", type=int, default=None, help="batch size (default: the config's)")
    p.add_argument("--lr", type=float, default=None, help="Adam learning rate (default: the config's)")
    p.add_argument("--num-workers", type=int, default=0, help="persistent DataLoader workers (0: load in this process)")
    p.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"), help="auto: cuda when available")
    p.add_argument("--amp", action="store_true", help="mixed precision (CUDA only)")
    p.add_argument("--seed", type=int, default=0, help="seed of the weights, batch order, frame draws and augmentation")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last.pt (same options)")
    p.add_argument("--checkpoint-every", type=int, default=0, help="also save last.pt every N batches (0: epoch ends)")
    p.add_argument("--threads", type=int, default=None,
                   help="torch CPU threads (default: the cores --num-workers leaves; 1 on a busy shared machine)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar; one line per epoch instead")


def cmd_eval(args) -> int:
    """Put a failure detector (a FINO-Net checkpoint, 'module:attr', or a reference detector: always-failure,
    audio-energy) through a dataset's episodes, read from disk, and write report.json, report.md and PNG plots:
    episode metrics beside the reference detectors and the majority class, recall per failure type, false alarms,
    online accuracy and detection delay, stress curves, sensor faults, twins, latency. --generate makes the data
    first (cached by its options and the fino-sim version). Exit status 1 when the detector failed on some episode
    (the report lists them).

    example:
      fino-sim eval --detector runs/sim/best.pt --data data/sim --out report/
      fino-sim eval --detector audio-energy --generate "task=place,n=50,modes=drop,severity=0:1,robot=Panda" --out rep/
      fino-sim eval --detector mypkg.detectors:MyDetector --data data/sim --faults audio_off,noise --split test
    """
    from .eval.bench import EvalConfig, evaluate
    from .eval.protocol import load_detector
    from .eval.report import write_report

    config = EvalConfig(threshold=args.threshold, online_steps=args.online_steps, samplings=args.samplings,
                        faults=args.faults, stress_bins=args.stress_bins, seed=args.seed, tasks=args.tasks,
                        split=args.split, references=not args.no_references)
    device = args.device
    if device == "auto":
        import torch

        device = "cuda" if torch.cuda.is_available() else "cpu"
    _check_folder_path(args.out, "--out")
    detector, identity = load_detector(args.detector, device=device)
    if args.generate is not None:
        from .eval.cache import dataset_for

        root, summary = dataset_for(args.generate, cache=args.cache, progress=not args.no_progress)
        print(f"data: {root} ({summary['complete']} episodes, {summary['generated']} generated now)")
    else:
        root = _dataset_dir(args.data)
    failures: list[str] = []

    def on_error(message: str) -> None:
        failures.append(message)
        print(f"{PROG}: episode failed: {message}", file=sys.stderr)

    report = evaluate(detector, root, config, device=device, progress=not args.no_progress,
                      annotations=args.annotations, on_error=on_error, identity=identity)
    written = write_report(report, args.out)
    m = report["metrics"]
    refs = ", ".join(f"{k} {v['metrics']['overall']['f1']:.2f}"
                     for k, v in report["references"].items() if v["metrics"])
    head = (f"weighted F1 {m['overall']['f1']:.2f} on {m['overall']['n']} episodes (majority class "
            f"{m['overall']['majority']['f1']:.2f}" + (f", {refs}" if refs else "") + ")") if m else "no episode scored"
    print(f"{identity['name']}: {head}; {len(failures)} episode(s) failed -> {written['md']}")
    return 1 if failures else 0


def _check_file_path(path: str, option: str) -> None:
    """Reject a file path that cannot be written before any work is done (not after the first episode)."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{option} {path}: is a folder; expected a file path")
    if not p.parent.is_dir():
        raise ValueError(f"{option} {path}: folder {p.parent} does not exist")


def _check_folder_path(path: str, option: str) -> None:
    """Reject an output folder path that is a file, or lies under one, before any work is done."""
    p = Path(path)
    for q in (p, *p.parents):
        if q.exists():
            if not q.is_dir():
                raise ValueError(f"{option} {path}: {q} is a file; expected a folder (created if missing)")
            return


def _ray_backend(args, initializer=None):
    """The Ray backend of ``--backend ray`` (connected on entering it), or None for ``--backend local``."""
    if args.backend == "local":
        if args.address is not None:
            raise ValueError(f"--address {args.address} is the Ray cluster of --backend ray; "
                             "add --backend ray (or leave --address out)")
        return None
    from .jobs_ray import RayBackend

    return RayBackend(address=args.address, workers=args.workers, initializer=initializer)


def _add_backend_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="where the episodes run: worker processes here, or Ray tasks (pip install 'fino-sim[ray]'); "
                        "with ray, --workers caps the tasks running at once (default: every CPU of the cluster)")
    p.add_argument("--address", default=None,
                   help="with --backend ray: 'auto' (the cluster `ray start` runs on this machine), HOST:PORT of "
                        "the head node, 'local' (a new Ray instance here for this run), or none: $RAY_ADDRESS, else "
                        "the cluster `ray start` runs here, else a new instance")


def _dataset_dir(path: str) -> Path:
    root = Path(path)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such dataset folder" if not root.exists()
                                else f"{root}: is a file; expected a dataset folder")
    return root


# ----------------------------------------------------------------------------- parser
def _add_verb(sub, name: str, func, help_text: str) -> argparse.ArgumentParser:
    doc = func.__doc__ or ""
    description, _, example = doc.partition("example:")
    p = sub.add_parser(name, help=help_text, formatter_class=_Formatter,
                       description=" ".join(description.split()),
                       epilog="example:\n" + textwrap.indent(textwrap.dedent(example).strip("\n"), "  "))
    p.set_defaults(func=func)
    return p


def _generate_defaults() -> dict:
    from .data.generate import GenerateConfig

    return {f.name: f.default for f in fields(GenerateConfig)}


def build_parser() -> argparse.ArgumentParser:
    from . import __version__
    from .config import DEFAULT_ROBOT, ROBOTS, TASKS
    parser = argparse.ArgumentParser(
        prog=PROG, formatter_class=_Formatter,
        description="Simulated manipulation failures (RGB-D + contact audio) in the FAILURE dataset layout.",
        epilog="example:\n  fino-sim generate --task all --n 2 --robot Panda --out data/sim\n"
               "run 'fino-sim <verb> --help' for a verb's options")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="verb", metavar="verb", required=True)
    tasks_help = f"one task, a comma list, or 'all' ({', '.join(TASKS)})"

    p = _add_verb(sub, "validate", cmd_validate, "check that clean runs succeed and injections fail (physics only)")
    p.add_argument("--task", default="all", help=tasks_help)
    p.add_argument("--seeds", type=int, default=50, help="episodes per (task, mode, severity): seeds 0..SEEDS-1")
    p.add_argument("--robot", default=DEFAULT_ROBOT, help=f"robot ({', '.join(ROBOTS)})")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: number of cores)")
    p.add_argument("--severities", default="1.0,0.5", help="comma list of severities in [0, 1]")
    p.add_argument("--log", default=None, help="JSON-lines file of per-episode outcomes, appended as they finish; "
                                               "episodes already in it are not run again (resume)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_domain_option(p)
    _add_backend_options(p)

    d = _generate_defaults()
    p = _add_verb(sub, "generate", cmd_generate, "simulate episodes and write a dataset in the FAILURE layout")
    p.add_argument("--task", default=d["tasks"], help=tasks_help)
    p.add_argument("--n", type=int, default=d["n"], help="episodes per task (twins come on top)")
    p.add_argument("--out", default=d["out"], help="dataset folder (created; an existing one is resumed)")
    p.add_argument("--failure-rate", type=float, default=d["failure_rate"],
                   help="share of episodes with an injected failure")
    p.add_argument("--modes", default=d["modes"],
                   help="comma list of failure modes to inject (default: every mode of each task)")
    p.add_argument("--severity", default=d["severity"], help="severity range 'lo:hi' (uniform) or one value")
    p.add_argument("--seed", type=int, default=d["seed"],
                   help="dataset seed; episode seeds derive from it and the index")
    p.add_argument("--workers", type=int, default=d["workers"], help="worker processes (default: number of cores)")
    p.add_argument("--robot", default=d["robot"], help=f"robot ({', '.join(ROBOTS)})")
    p.add_argument("--size", type=int, default=d["size"], help="224 = FAILURE's 224x224 crop, 640 = full 640x480 frame")
    p.add_argument("--fps", type=float, default=d["fps"], help="camera frames per second")
    p.add_argument("--arm-camera", action="store_true", help="also record the arm (wrist) camera into arm_imgs/")
    p.add_argument("--twins", action="store_true",
                   help="also write each injected episode's same-seed twin without injection")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_domain_option(p)
    p.add_argument("--audio-background", default=None, metavar="DIR",
                   help="folder of WAV recordings mixed in as acoustic background (resampled to 16 kHz, looped; "
                        "file and level in each episode's meta); sets the domain's background_dir")
    _add_backend_options(p)

    p = _add_verb(sub, "show", cmd_show, "write a GIF + audio plot of one bag, or a contact sheet")
    p.add_argument("data", help="dataset folder (generated or real FAILURE data)")
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--bag", help="one bag, '<action>/<number>', e.g. pour/12")
    what.add_argument("--sheet", type=int, metavar="N", help="a contact sheet of N episodes")
    p.add_argument("--out", default="show", help="output folder")

    p = _add_verb(sub, "stats", cmd_stats, "print counts per task x label x failure type, lengths, onsets")
    p.add_argument("data", help="dataset folder (generated or real FAILURE data)")

    p = _add_verb(sub, "train", cmd_train, "train FINO-Net (early stopping on val, test scored once)")
    _add_training_options(p, tasks_help)
    p.add_argument("--modalities", default="rgb,depth,audio", help="comma list of rgb, depth, audio")
    p.add_argument("--config", default="small", choices=("small", "paper"), help="model sizes and optimizer settings")
    p.add_argument("--variant", default="finonet", choices=("finonet", "pretrained", "vgg"),
                   help="the paper's Table I model: finonet (FINO-Net-*), pretrained (FINO-Net-F-*: VGG16-initialized, "
                        "frozen but the last convLSTM; rgb, rgb+depth, rgb+depth+audio), vgg (VGG16 + LSTM 1024 "
                        "baselines; rgb, depth, rgb+depth, rgb+depth+audio)")
    p.add_argument("--vgg-weights", default=None, metavar="PATH",
                   help="a torchvision vgg16 state dict (.pth) for --variant pretrained or vgg "
                        "(default: random VGG weights)")
    p.add_argument("--recorded-phases", action="store_true",
                   help="draw frames from the phases recorded in episodes.jsonl (approach, retreat) instead of the "
                        "depth filter's thirds that real data and fino-sim eval use")
    p.set_defaults(annotations=None)

    p = _add_verb(sub, "finetune", cmd_finetune, "fine-tune a FINO-Net checkpoint, e.g. on the real FAILURE data")
    p.add_argument("--checkpoint", required=True, help="the checkpoint to start from, e.g. runs/sim/best.pt")
    _add_training_options(p, tasks_help)
    p.add_argument("--annotations", default=None,
                   help="folder of the released <action>_annotation.txt files, used instead of annotation.txt")
    p.add_argument("--freeze", default="none", choices=("none", "vision", "audio"), help="branch kept as trained")
    p.add_argument("--renormalize", action="store_true",
                   help="recompute the model's input statistics on this training split (default: keep the "
                        "checkpoint's, computed on the data it was trained on)")

    p = _add_verb(sub, "eval", cmd_eval,
                  "test a failure detector on episodes: metrics, online delay, stress, faults, twins")
    p.add_argument("--detector", required=True,
                   help="a FINO-Net checkpoint (.pt), 'module:attr' (a class or factory), "
                        "always-failure or audio-energy")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--data", help="dataset folder in the FAILURE layout (generated or real)")
    src.add_argument("--generate", metavar="SPEC",
                     help="generate the data first, e.g. 'task=place,n=50,modes=drop,severity=0:1' "
                          "(keys: task n modes severity robot size fps seed failure_rate twins workers)")
    p.add_argument("--out", default="report", help="output folder for report.json, report.md and the plots")
    p.add_argument("--device", default="auto", help="cpu, cuda or auto (cuda when available)")
    p.add_argument("--faults", default="all",
                   help="comma list of sensor faults (audio_off, depth_off, occlude, noise), all or none")
    p.add_argument("--threshold", type=float, default=0.5, help="p(failure) at or above this counts as a failure")
    p.add_argument("--online-steps", type=int, default=10,
                   help="observed fractions 1/N .. 1 for online detection (0: none)")
    p.add_argument("--samplings", type=int, default=10, help="seeded predict_partial calls per observed fraction")
    p.add_argument("--stress-bins", type=int, default=4, help="bins over each mode's injected magnitude")
    p.add_argument("--seed", type=int, default=0, help="seed of the online frame samplings and the faults' noise")
    p.add_argument("--tasks", default="all", help=tasks_help)
    p.add_argument("--split", default="all", choices=("all", "train", "val", "test"),
                   help="the reference split to evaluate")
    p.add_argument("--annotations", default=None, help="folder of released <action>_annotation.txt files (real data)")
    p.add_argument("--cache", default=None,
                   help="cache folder for --generate (default: $FINO_SIM_CACHE, else $XDG_CACHE_HOME/fino-sim, "
                        "else ~/.cache/fino-sim)")
    p.add_argument("--no-references", action="store_true", help="do not score the reference detectors beside it")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of the ``fino-sim`` console script; returns the exit status."""
    quiet_robosuite_logs()     # before any verb imports robosuite
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print(f"\n{PROG}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as e:
        status = error_status(e)
        if status is None or os.environ.get("FINO_SIM_TRACEBACK"):
            raise
        print(f"{PROG}: error: {error_message(e)}", file=sys.stderr)
        return status


#: Errors that mean the input was bad: ValueError covers the library's checks (configs, choices, and
#: ``DatasetError`` / ``CheckpointError``, which derive from it); the OSErrors are paths given on the command line.
USAGE_ERRORS = (ValueError, FileNotFoundError, FileExistsError, IsADirectoryError, NotADirectoryError,
                PermissionError)
#: Errors that stop a run with valid input: a held lock, an episode that stayed invalid, a dead worker (RuntimeError),
#: a full disk (OSError).
RUN_ERRORS = (RuntimeError, OSError)


def error_status(e: BaseException) -> Optional[int]:
    """The exit status for ``e``: EXIT_USAGE for bad input, EXIT_FAILED for a failed run, None for a bug
    (anything else, which keeps its traceback)."""
    if isinstance(e, USAGE_ERRORS):
        return EXIT_USAGE
    if isinstance(e, RUN_ERRORS):
        return EXIT_FAILED
    return None


def error_message(e: BaseException) -> str:
    """One line for ``e``; an OSError raised on a path names the path and what is wrong with it."""
    path = getattr(e, "filename", None)
    if not isinstance(e, OSError) or path is None:
        return str(e)
    if isinstance(e, FileExistsError) and not Path(path).is_dir():
        what = "exists and is not a folder; expected a folder (or a path that does not exist yet)"
    elif isinstance(e, NotADirectoryError):
        what = "a part of this path is a file, not a folder"
    elif isinstance(e, IsADirectoryError):
        what = "is a folder; expected a file"
    else:
        what = (e.strerror or str(e)).lower()
    return f"{path}: {what}"


if __name__ == "__main__":   # pragma: no cover
    sys.exit(main())
