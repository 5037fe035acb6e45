"""``assert_detects`` / ``assert_no_false_alarms``: a detector's recall and false alarms on cached generated episodes.

Which episodes count. ``assert_detects(task, mode)`` generates ``n`` episodes with ``mode`` injected into every
one (``failure_rate`` 1): an injected episode that failed is a failure the detector must catch; one that
succeeded anyway is a *near miss*, listed in the report and counted neither as a miss nor as a detection.
With ``max_false_alarms`` each injected episode also gets its clean twin (same seed, nothing injected,
``generate --twins``): twins that succeeded are the successes the false-alarm rate is measured on, and a
twin that failed by itself is listed apart. ``assert_no_false_alarms(task)`` generates ``n`` episodes with
nothing injected (``failure_rate`` 0) and measures the false-alarm rate on those that succeeded.

A detector "says failure" when its score is at or above ``threshold`` (the bench's rule); recall and the
false-alarm rate come from :func:`fino_sim.metrics.classification_metrics`' confusion matrix. A failed check
raises :class:`DetectionAssertionError` (an AssertionError, so pytest reports it as a test failure) whose
message names each missed episode (or false alarm) with its bag, simulator seed, onset, score and the path
of a GIF of it drawn by ``fino-sim show`` (:func:`fino_sim.data.show.show_episode`). A passed check returns
the :class:`DetectionResult`.

The defaults make a CI run cheap: Panda (a smaller scene than Baxter), 64x64 frames, 10 fps, severity 1.0
(the strongest injection, so few injections end as near misses), seed 0, one worker (in this process).
"""
from __future__ import annotations

import contextlib
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Optional, Union

import numpy as np

__all__ = [
    "EpisodeSet",
    "EpisodeScore",
    "DetectionResult",
    "DetectionAssertionError",
    "cached_dataset",
    "episodes",
    "assert_detects",
    "assert_no_false_alarms",
]

#: Roles of an episode in a check (see the module docstring).
ROLES = ("failure", "near_miss", "success", "natural_failure")


# ---- which episodes ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EpisodeSet:
    """The generated episodes of one check: ``n`` episodes of ``task``, ``mode`` injected into each (None: nothing).

    ``twins``: each injected episode also gets its clean twin. ``severity`` (a number or ``"lo:hi"``) applies to
    injections only; without a mode it is not used (and not part of the cache key). Every option is checked
    by :class:`fino_sim.data.generate.GenerateConfig`, whose errors name the option and the valid values.
    """

    task: str
    mode: Optional[str] = None
    n: int = 8
    severity: Union[float, str] = 1.0
    robot: str = "Panda"
    size: int = 64
    fps: float = 10.0
    seed: int = 0
    twins: bool = False
    workers: int = 1

    def __post_init__(self):
        from ..config import TASKS

        if not isinstance(self.task, str) or self.task not in TASKS:
            raise ValueError(f"task must name one task ({', '.join(TASKS)}), got {self.task!r}")
        if self.mode is not None and not isinstance(self.mode, str):
            raise ValueError(f"mode must be one failure mode of {self.task!r} or None, got {self.mode!r}")
        if self.twins and self.mode is None:
            raise ValueError("twins are the clean twins of injected episodes: give a mode, or twins=False")
        self.generate_config()

    def generate_config(self):
        """The :class:`~fino_sim.data.generate.GenerateConfig` of these episodes (its content is the cache key)."""
        from ..data.generate import GenerateConfig

        return GenerateConfig(tasks=self.task, n=self.n, failure_rate=1.0 if self.mode else 0.0, modes=self.mode,
                              severity=self.severity if self.mode else 1.0, seed=self.seed, robot=self.robot,
                              size=self.size, fps=self.fps, twins=self.twins, workers=self.workers)

    def describe(self) -> str:
        config = self.generate_config()
        lo, hi = config.severity
        what = (f"{self.task}/{self.mode} at severity {lo:g}" + (f":{hi:g}" if hi != lo else "")
                if self.mode else f"{self.task} with nothing injected")
        twins = " plus their clean twins" if self.twins else ""
        frames = f"{config.size}x{config.size} at {config.fps:g} fps"
        return f"{self.n} {what}{twins}, {self.robot} {frames}, seed {self.seed}"


@contextlib.contextmanager
def _file_lock(path: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``path`` (waiting for it): concurrent checks (pytest-xdist) generate one at a time."""
    import fcntl

    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _is_complete(folder: Path, config) -> bool:
    """True when ``folder`` holds a finished generation of exactly ``config``'s content (then nothing is to do)."""
    from ..data import layout, writer
    from ..data.generate import CONTENT_FIELDS

    try:
        info = writer.read_dataset_info(folder)
    except ValueError:
        return False  # unreadable dataset.json: let generate look at the folder and say what is wrong
    if not info or not info.get("complete") or info.get("schema_version") != layout.SCHEMA_VERSION:
        return False
    recorded = info.get("config") or {}
    return {k: recorded.get(k) for k in CONTENT_FIELDS} == config.content_dict()


def _root(cache) -> Path:
    from ..config import cache_root

    return Path(cache).expanduser() if cache is not None else cache_root()


def cached_dataset(spec: EpisodeSet, cache: Optional[os.PathLike] = None, progress: bool = False) -> tuple[Path, int]:
    """``(folder, generated)``: the dataset of ``spec`` in the cache, generated first where it is missing or partial.

    ``generated`` is how many episodes this call made (0 on a warm cache). The folder is
    :func:`fino_sim.eval.cache.dataset_for`'s, ``<cache>/datasets/<key>``; a complete one is read without
    calling the generator at all (no lock taken there, no index rewritten). ``cache``: default
    ``$FINO_SIM_CACHE``, else ``$XDG_CACHE_HOME/fino-sim``, else ``~/.cache/fino-sim``.
    """
    from ..eval.cache import dataset_for, dataset_key

    config = spec.generate_config()
    root = _root(cache)
    key = dataset_key(config)
    folder = root / "datasets" / key
    folder.parent.mkdir(parents=True, exist_ok=True)
    with _file_lock(folder.parent / f"{key}.lock"):
        if _is_complete(folder, config):
            return folder, 0
        made, summary = dataset_for(config, cache=root, progress=progress)
    if Path(made) != folder:  # dataset_for and this module must agree on the folder, or the cache would never hit
        raise RuntimeError(f"dataset_for wrote {made}, expected {folder}")
    return folder, int(summary["generated"])


def _load(folder: Path, task: str) -> list[tuple[Any, Any]]:
    """Every (observation, truth) of ``task`` in ``folder``, in bag order, through the bench's episode loader."""
    from ..data.episodes import index_episodes, load_record

    index = index_episodes(folder, tasks=(task,))
    if index.skipped:
        bad = "; ".join(f"{t}/{b}: {why}" for t, b, why in index.skipped[:3])
        raise RuntimeError(f"cached episodes in {folder} cannot be read ({bad}); delete the folder to regenerate them")
    return [load_record(index.root, rec, generated=index.generated) for rec in index.records]


def episodes(task: str, mode: Optional[str] = None, n: int = 8, *, severity: Union[float, str] = 1.0,
             robot: str = "Panda", size: int = 64, fps: float = 10.0, seed: int = 0, twins: bool = False,
             workers: int = 1, cache: Optional[os.PathLike] = None) -> list[tuple[Any, Any]]:
    """``[(observation, truth), ...]`` of the cached generated episodes (what the ``fino_episodes`` fixture hands out).

    ``mode`` None: ``n`` episodes with nothing injected; else ``mode`` injected into each (plus clean twins with
    ``twins``). Observations are label-free (:class:`fino_sim.data.episodes.Observation`); the truth holds
    the label, the onset, the injection and the near-miss flag.
    """
    spec = EpisodeSet(task, mode, n, severity, robot, size, fps, seed, twins, workers)
    folder, _ = cached_dataset(spec, cache)
    return _load(folder, task)


# ---- scores and the result -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class EpisodeScore:
    """One scored episode: where it is, what happened in it, and what the detector said."""

    task: str
    bag: int
    seed: Optional[int]
    label: int
    role: str  # one of ROLES
    onset: Optional[float]
    score: float
    flagged: bool  # score >= threshold: the detector says failure
    injection: Optional[dict]
    gif: Optional[str] = None

    def line(self) -> str:
        """``place/3  seed 123  onset 4.30 s  score 0.120  gif <path>`` (onset for failures, gif when drawn)."""
        parts = [f"{self.task}/{self.bag}", f"seed {self.seed}"]
        if self.label == 1:
            parts.append("onset unknown" if self.onset is None else f"onset {self.onset:.2f} s")
        if self.role == "near_miss" and self.injection:
            parts.append(f"injected {self.injection.get('mode')} severity {self.injection.get('severity')}, no failure")
        parts.append(f"score {self.score:.3f}")
        if self.gif:
            parts.append(f"gif {self.gif}")
        return "  ".join(parts)


@dataclass
class DetectionResult:
    """What a check measured. ``recall`` / ``false_alarm_rate``: None where the check did not measure it."""

    check: str  # "assert_detects" or "assert_no_false_alarms"
    detector: str
    spec: EpisodeSet
    dataset: Path
    generated: int  # episodes generated by this call (0: all came from the cache)
    threshold: float
    episodes: list[EpisodeScore]
    recall: Optional[float] = None
    false_alarm_rate: Optional[float] = None
    passed: bool = True
    message: str = ""
    seconds: dict = field(default_factory=dict)  # "generate" (cache look-up included) and "score", wall clock

    def _role(self, role: str) -> list[EpisodeScore]:
        return [e for e in self.episodes if e.role == role]

    @property
    def failures(self) -> list[EpisodeScore]:
        return self._role("failure")

    @property
    def near_misses(self) -> list[EpisodeScore]:
        return self._role("near_miss")

    @property
    def successes(self) -> list[EpisodeScore]:
        return self._role("success")

    @property
    def natural_failures(self) -> list[EpisodeScore]:
        return self._role("natural_failure")

    @property
    def missed(self) -> list[EpisodeScore]:
        return [e for e in self.failures if not e.flagged]

    @property
    def false_alarms(self) -> list[EpisodeScore]:
        return [e for e in self.successes if e.flagged]


class DetectionAssertionError(AssertionError):
    """A detection check failed; ``result`` holds every score behind the message."""

    def __init__(self, message: str, result: DetectionResult):
        super().__init__(message)
        self.result = result


def _fraction(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number in [0, 1], got {value!r}")
    v = float(value)
    if not 0.0 <= v <= 1.0:
        raise ValueError(f"{name} must be in [0, 1], got {value!r}")
    return v


def _role(truth, spec: EpisodeSet) -> str:
    if truth.injection is None:
        return "natural_failure" if truth.label == 1 else "success"
    if truth.injection.get("mode") != spec.mode:
        raise RuntimeError(f"{truth.key}: injected {truth.injection.get('mode')!r}, but these episodes inject "
                           f"{spec.mode!r}; the cached dataset is not what its key says: delete it")
    return "failure" if truth.label == 1 else "near_miss"


def _score_all(detector, spec: EpisodeSet, threshold: float, cache, device: str) -> DetectionResult:
    from ..data.show import parse_bag
    from ..eval.bench import EvalConfig, score_episode
    from ..eval.protocol import load_detector

    det, ident = load_detector(detector, device=device)
    config = EvalConfig(threshold=threshold, online_steps=0, faults="none", references=False)
    t0 = time.perf_counter()
    folder, generated = cached_dataset(spec, cache)
    t1 = time.perf_counter()
    scored = []
    for obs, truth in _load(folder, spec.task):
        score = score_episode(det, obs, truth, config, name=ident["name"])["score"]
        scored.append(EpisodeScore(task=truth.task, bag=parse_bag(truth.key)[1], seed=truth.seed, label=truth.label,
                                   role=_role(truth, spec), onset=truth.onset, score=score,
                                   flagged=score >= config.threshold, injection=truth.injection))
    return DetectionResult(check="", detector=ident["name"], spec=spec, dataset=folder, generated=generated,
                           threshold=config.threshold, episodes=scored,
                           seconds={"generate": round(t1 - t0, 3), "score": round(time.perf_counter() - t1, 3)})


def _flag_rate(group: list[EpisodeScore], label: int, threshold: float) -> float:
    """Share of ``group`` said to be failures: recall on failures (label 1), false-alarm rate on successes (0)."""
    from ..metrics import classification_metrics

    m = classification_metrics(np.full(len(group), label), [e.score for e in group], threshold)
    (tn, fp), (fn, tp) = m["confusion"]
    return tp / (tp + fn) if label == 1 else fp / (tn + fp)


def _with_gifs(result: DetectionResult, named: list[EpisodeScore], cache) -> None:
    """Draw a GIF of each episode in ``named`` (cached beside the dataset) and record its path in the result."""
    from ..data.show import show_episode

    out_dir = _root(cache) / "gifs" / result.dataset.name
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {}
    for e in named:
        gif = out_dir / f"{e.task}_{e.bag}.gif"
        if not gif.is_file():  # drawn in a scratch folder and renamed: an interrupted drawing leaves no GIF
            with tempfile.TemporaryDirectory(dir=out_dir, prefix=".show-") as tmp:
                made = show_episode(result.dataset, f"{e.task}/{e.bag}", out_dir=tmp)
                if made.get("audio_png"):
                    os.replace(made["audio_png"], out_dir / Path(made["audio_png"]).name)
                os.replace(made["gif"], gif)
        paths[(e.task, e.bag)] = str(gif)
    result.episodes = [e if (e.task, e.bag) not in paths else
                       EpisodeScore(**{**e.__dict__, "gif": paths[(e.task, e.bag)]}) for e in result.episodes]


def _block(title: str, group: list[EpisodeScore]) -> list[str]:
    return [title] + [f"  {e.line()}" for e in group] if group else []


def _footer(result: DetectionResult) -> str:
    return (f"episodes: {result.spec.describe()}; cached in {result.dataset} "
            f"({result.generated} generated by this call)")


def assert_detects(detector, task: str, mode: str, n: int, min_recall: float,
                   max_false_alarms: Optional[float] = None, *, severity: Union[float, str] = 1.0,
                   robot: str = "Panda", size: int = 64, fps: float = 10.0, seed: int = 0, threshold: float = 0.5,
                   cache: Optional[os.PathLike] = None, workers: int = 1, gifs: bool = True,
                   device: str = "cpu") -> DetectionResult:
    """Assert that ``detector`` catches at least ``min_recall`` of the failures ``mode`` causes in ``task``.

    ``n`` episodes get ``mode`` injected at ``severity``; the injected episodes that failed are counted, those
    that succeeded (near misses) are listed apart. ``max_false_alarms``: also the highest false-alarm rate
    (in [0, 1]) allowed on the injected episodes' clean twins that succeeded; None: no twins, not checked.
    ``detector``: an object with ``predict(obs) -> p(failure)``, a FINO-Net checkpoint path, ``module:attr`` or
    ``always-failure`` / ``audio-energy``. Raises :class:`DetectionAssertionError` naming every missed episode
    (and false alarm), or when no injection made an episode fail; returns the :class:`DetectionResult`.
    """
    __tracebackhide__ = True  # pytest shows the user's call and the message, not this function's source
    min_recall = _fraction("min_recall", min_recall)
    if max_false_alarms is not None:
        max_false_alarms = _fraction("max_false_alarms", max_false_alarms)
    if not isinstance(mode, str):
        raise ValueError(f"mode must be one failure mode of {task!r}, got {mode!r}")
    spec = EpisodeSet(task, mode, n, severity, robot, size, fps, seed, max_false_alarms is not None, workers)
    result = _score_all(detector, spec, threshold, cache, device)
    result.check = "assert_detects"
    failures, twins = result.failures, result.successes
    problems = []
    if not failures:
        problems.append(f"none of the {n} {task}/{mode} injections made its episode fail (all near misses), so there "
                        "is no failure to measure recall on: raise severity or n")
    else:
        result.recall = _flag_rate(failures, 1, result.threshold)
        if result.recall < min_recall:
            problems.append(f"{result.detector} detected {len(failures) - len(result.missed)} of {len(failures)} "
                            f"{task}/{mode} failures: recall {result.recall:.2f} < min_recall {min_recall:.2f}")
    if max_false_alarms is not None:
        if not twins:
            problems.append(f"none of the clean twins of the {task}/{mode} episodes succeeded: no success to measure "
                            "false alarms on")
        else:
            result.false_alarm_rate = _flag_rate(twins, 0, result.threshold)
            if result.false_alarm_rate > max_false_alarms:
                problems.append(f"{result.detector} said failure on {len(result.false_alarms)} of {len(twins)} clean "
                                f"twins that succeeded: false-alarm rate {result.false_alarm_rate:.2f} > "
                                f"max_false_alarms {max_false_alarms:.2f}")
    result.passed = not problems
    if problems and gifs:
        _with_gifs(result, result.missed + result.false_alarms, cache)
    rule = f"(a score >= {result.threshold:g} says failure)"
    head = "; ".join(problems) if problems else (
        f"{result.detector} detected {len(failures) - len(result.missed)} of {len(failures)} {task}/{mode} failures: "
        f"recall {result.recall:.2f} >= min_recall {min_recall:.2f}")
    lines = [f"{head} {rule}"]
    lines += _block("missed failures:", result.missed)
    lines += _block("false alarms on clean twins:", result.false_alarms)
    lines += _block(f"near misses (injected {mode}, the episode succeeded; not counted as misses):", result.near_misses)
    lines += _block("clean twins that failed by themselves (not counted):", result.natural_failures)
    lines.append(_footer(result))
    result.message = "\n".join(lines)
    if problems:
        raise DetectionAssertionError(result.message, result)
    return result


def assert_no_false_alarms(detector, task: str, n: int, max_rate: float, *, robot: str = "Panda", size: int = 64,
                           fps: float = 10.0, seed: int = 0, threshold: float = 0.5,
                           cache: Optional[os.PathLike] = None, workers: int = 1, gifs: bool = True,
                           device: str = "cpu") -> DetectionResult:
    """Assert that ``detector`` says failure on at most ``max_rate`` of the successful episodes of ``task``.

    ``n`` episodes are generated with nothing injected; those that failed by themselves are listed apart and
    not counted. Raises :class:`DetectionAssertionError` naming every false alarm (bag, seed, score, GIF), or
    when no episode succeeded; returns the :class:`DetectionResult`.
    """
    __tracebackhide__ = True
    max_rate = _fraction("max_rate", max_rate)
    spec = EpisodeSet(task, None, n, 1.0, robot, size, fps, seed, False, workers)
    result = _score_all(detector, spec, threshold, cache, device)
    result.check = "assert_no_false_alarms"
    successes = result.successes
    if not successes:
        problem = f"none of the {n} {task} episodes succeeded: no success to measure false alarms on"
    else:
        result.false_alarm_rate = _flag_rate(successes, 0, result.threshold)
        problem = None if result.false_alarm_rate <= max_rate else (
            f"{result.detector} said failure on {len(result.false_alarms)} of {len(successes)} successful {task} "
            f"episodes: false-alarm rate {result.false_alarm_rate:.2f} > max_rate {max_rate:.2f}")
    result.passed = problem is None
    if problem and gifs:
        _with_gifs(result, result.false_alarms, cache)
    head = problem or (f"{result.detector} said failure on {len(result.false_alarms)} of {len(successes)} successful "
                       f"{task} episodes: false-alarm rate {result.false_alarm_rate:.2f} <= max_rate {max_rate:.2f}")
    lines = [f"{head} (a score >= {result.threshold:g} says failure)"]
    lines += _block("false alarms:", result.false_alarms)
    lines += _block("episodes that failed by themselves (not counted):", result.natural_failures)
    lines.append(_footer(result))
    result.message = "\n".join(lines)
    if problem:
        raise DetectionAssertionError(result.message, result)
    return result
