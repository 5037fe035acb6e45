"""``fino-sim eval``: a test bench for any failure detector.

A detector has ``predict(obs) -> p(failure)`` and, optionally, ``predict_partial(obs, t, rng)``
(:mod:`fino_sim.eval.protocol`). :func:`evaluate` scores it on a dataset's episodes read from disk and
returns the report (episode metrics, online detection and delay, stress curves, sensor faults, twins,
latency); :func:`write_report` writes report.json, report.md and the plots. The reference detectors
(:mod:`fino_sim.eval.reference`) are scored beside it on the same episodes.
"""

_NAMES = {
    "evaluate": "bench",
    "EvalConfig": "bench",
    "score_episode": "bench",
    "load_detector": "protocol",
    "check_score": "protocol",
    "Detector": "protocol",
    "DetectorError": "protocol",
    "AlwaysFailure": "reference",
    "AudioEnergy": "reference",
    "FinoNetDetector": "finonet",
    "FAULTS": "faults",
    "FaultConfig": "faults",
    "apply_fault": "faults",
    "detection_delay": "online",
    "write_report": "report",
    "dataset_for": "cache",
    "parse_generate_spec": "cache",
    "cache_root": "cache",
    "Observation": "episodes",
    "Truth": "episodes",
    "load_episode": "episodes",
}

__all__ = sorted(_NAMES)


def __getattr__(name):
    module = _NAMES.get(name)
    if module is None:
        raise AttributeError(f"module 'fino_sim.eval' has no attribute {name!r}")
    import importlib

    if module == "episodes":
        return getattr(importlib.import_module("fino_sim.data.episodes"), name)
    return getattr(importlib.import_module(f"fino_sim.eval.{module}"), name)
