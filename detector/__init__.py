"""FINO-Net, the multimodal failure detector (installed as ``fino_sim.detector``).

:class:`FinoNet` and :class:`FinoNetConfig` (named configs ``paper`` and ``small``) are the model;
:func:`save_checkpoint` / :func:`load_checkpoint` store and restore it with its config, modalities and
preprocessing; :mod:`fino_sim.detector.train` trains it (``fino-sim train``) and fine-tunes it
(``fino-sim finetune``) on :class:`fino_sim.data.FailureDataset` episodes.
"""
from .checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from .model import MODALITIES, FinoNet, FinoNetConfig

__all__ = ["FinoNet", "FinoNetConfig", "MODALITIES", "save_checkpoint", "load_checkpoint", "CheckpointError"]
