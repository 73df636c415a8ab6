"""Scoring disparity maps: metrics, oracles, intervals, the methods scored, and the reports they make.

It owns the figures and their definitions (:mod:`~sdmnet.evaluation.metrics`, the flat-map and plane oracles of
:mod:`~sdmnet.evaluation.oracles`), the bootstrap intervals (:mod:`~sdmnet.evaluation.intervals`), the methods
that produce disparities (a checkpoint through :mod:`~sdmnet.evaluation.inference`, SGBM, a folder of predictions,
a callable), scoring a dataset with one method (:mod:`~sdmnet.evaluation.run`) or several
(:mod:`~sdmnet.evaluation.compare`, :mod:`~sdmnet.evaluation.pool`), and the written reports and figures. It may
import ``sdmnet.nn`` (to run a checkpoint), ``sdmnet.data`` (to read the samples), ``sdmnet.config``,
``sdmnet.window``, ``render.formats`` and ``phantom.common``; never ``sdmnet.training``, so that scoring a
checkpoint does not load the training stack, and no command-line module.
"""
