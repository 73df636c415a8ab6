"""Experiments built from the library: the paper's perceptual loss x region strategy ablation, time to accuracy.

:mod:`sdmnet.experiments.ablation` trains the variants over several seeds and scores them (reusing only the
run folders :mod:`sdmnet.experiments.reuse` finds up to date),
:mod:`sdmnet.experiments.report` turns the scores into spreads, paired effects and tables,
:mod:`sdmnet.experiments.regions` scores the errors per image region, and
:mod:`sdmnet.experiments.time_to_accuracy` sets runs' validation MAE (read back by
:mod:`sdmnet.experiments.run_logs`) against their wall-clock minutes and SGBM.
It may import ``sdmnet.config``,
``sdmnet.data``, ``sdmnet.training`` (to train a variant), ``sdmnet.evaluation`` (to score it), ``render.formats``
and ``phantom.common``; no CLI module, and nothing but the CLI imports it.
"""
