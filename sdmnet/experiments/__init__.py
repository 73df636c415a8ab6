"""Experiments of the paper built from the library: the perceptual loss x region strategy ablation.

:mod:`sdmnet.experiments.ablation` trains the variants over several seeds and scores them,
:mod:`sdmnet.experiments.report` turns the scores into spreads, paired effects and tables, and
:mod:`sdmnet.experiments.regions` scores the errors per image region. It may import ``sdmnet.config``,
``sdmnet.data``, ``sdmnet.training`` (to train a variant), ``sdmnet.evaluation`` (to score it), ``render.formats``
and ``phantom.common``; no CLI module, and nothing but the CLI imports it.
"""
