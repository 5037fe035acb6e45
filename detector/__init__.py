"""FINO-Net, the multimodal failure detector (installed as ``fino_sim.detector``).

:class:`FinoNet` and :class:`FinoNetConfig` (named configs ``paper`` and ``small``; ``variant`` picks the paper's
Table I model: ``finonet``, ``pretrained`` for FINO-Net-F, ``vgg`` for the VGG16 + LSTM baselines) are the model;
:func:`save_checkpoint` / :func:`load_checkpoint` store and restore it with its config, modalities and
preprocessing; :mod:`fino_sim.detector.train` trains it (``fino-sim train``) and fine-tunes it
(``fino-sim finetune``) on :class:`fino_sim.data.FailureDataset` episodes; :mod:`fino_sim.detector.vgg` holds
VGG16's convolutions, the loader of torchvision's ``vgg16`` weight files and their map onto the variants.
"""
from .checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from .model import MODALITIES, VARIANTS, FinoNet, FinoNetConfig, model_name
from .vgg import VGG16, VGGWeightsError, init_from_vgg, load_vgg16_weights

__all__ = ["FinoNet", "FinoNetConfig", "MODALITIES", "VARIANTS", "model_name", "save_checkpoint", "load_checkpoint",
           "CheckpointError", "VGG16", "VGGWeightsError", "load_vgg16_weights", "init_from_vgg"]
