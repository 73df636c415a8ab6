"""Self-supervised training of SDMNet: the :class:`~sdmnet.training.train.Trainer` (a resumable run folder), the
loss terms, validation and the best checkpoint, the choice of loader, the ``torchrun`` set-up and the loss
curves. It may import ``sdmnet.nn`` (the network and the checkpoint format), ``sdmnet.data``, ``sdmnet.config``,
``phantom.common`` and ``render.formats``; nothing from ``sdmnet.evaluation``, ``sdmnet.experiments``,
``sdmnet.bench``, ``sdmnet.reconstruction`` or any CLI module, so scoring and training stay apart (both read
checkpoints through :mod:`sdmnet.nn.checkpoint`).
"""
