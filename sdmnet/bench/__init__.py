"""Speed and memory benchmarks of SDMNet: ``sdmnet bench`` against a PSMNet reference, and the loaders' bench.

It owns the PSMNet reference network (``psmnet``), the steps both networks are timed on (``steps``), interleaved
timing and peak memory (``timing``), the worker process that measures one row (``worker``), the C heap's policy
for freed memory (``heap``), the orchestration and precision policy (``run``), the report's words and table
(``report``), and the loaders' bench (``loader``). It may import ``sdmnet.nn``, ``sdmnet.config``,
``sdmnet.window``, ``sdmnet.data`` and ``sdmnet.training`` (the loss of SDMNet's training step, the trainer of
the loaders' bench), and from below ``render.rig``, ``render.formats`` and ``phantom.common``; never
``sdmnet.evaluation``, and no CLI module: the commands live in ``sdmnet.cli.bench``.
"""
