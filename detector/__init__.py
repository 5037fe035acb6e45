"""FINO-Net, the multimodal failure detector (installed as ``fino_sim.detector``).

The model, its training and fine-tuning arrive with the detector issue; the dataset reader it
consumes is :class:`fino_sim.data.FailureDataset`.
"""
