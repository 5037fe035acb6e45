"""Datasets on disk in the FAILURE layout: layout constants, writer, reader."""

_READER = ("FailureDataset", "DatasetError", "SkippedBagsWarning", "SplitConfig")
_PREPROCESS = ("PreprocessConfig", "AugmentConfig")


def __getattr__(name):
    if name in _READER:
        from . import reader
        return getattr(reader, name)
    if name in _PREPROCESS:
        from . import preprocess
        return getattr(preprocess, name)
    if name in ("load_episode", "Observation", "Truth"):   # whole episodes, (observation, truth)
        return getattr(__import__("fino_sim.data.episodes", fromlist=["episodes"]), name)
    raise AttributeError(f"module 'fino_sim.data' has no attribute {name!r}")
