"""Datasets on disk in the FAILURE layout: layout constants, writer, reader."""


def __getattr__(name):
    if name == "FailureDataset":
        from .reader import FailureDataset
        return FailureDataset
    raise AttributeError(f"module 'fino_sim.data' has no attribute {name!r}")
