"""The stereo data: finding pairs on disk, reading them with their labels, and feeding them to training.

It owns pair discovery (:mod:`~sdmnet.data.pairs`, with one class per on-disk layout in
:mod:`~sdmnet.data.layouts` and the header sizes of :mod:`~sdmnet.data.headers`), the readers that turn each
benchmark's files into one evaluation form (:mod:`~sdmnet.data.readers`) with its label masks
(:mod:`~sdmnet.data.masks`: what a label file says is valid, non-occluded or vessel), and the training loaders and
augmentation (:mod:`~sdmnet.data.loader`, :mod:`~sdmnet.data.memory`, :mod:`~sdmnet.data.augment`). It may import
``render.formats``, ``phantom.common`` and ``sdmnet.config``, and nothing of the network, training, scoring,
experiments, benchmarks or the command lines, so that every one of those can read data without pulling the others in.
"""
