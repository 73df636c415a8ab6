"""The network and its stored form: SDMNet (2D features, cost volume, 3D aggregation, soft-argmin), the image warp,
the VGG16 of the perceptual loss, the CPU kernel layer under them (oneDNN paths, memory layouts, activation
checkpointing), the autocast precision, the ``--device`` check, and the checkpoint format that training writes
and scoring reads. It may import torch, ``phantom.common`` and ``sdmnet.config`` (with ``sdmnet.window``);
nothing from ``sdmnet.data``, ``sdmnet.training``, ``sdmnet.evaluation``, ``sdmnet.experiments``,
``sdmnet.bench``, ``sdmnet.reconstruction``, ``sdmnet.api`` or any CLI module, so the network loads on its own.
"""
