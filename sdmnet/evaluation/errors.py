"""The evaluation's error class, in a module of its own so that the metrics, which the methods' modules import,
can raise it without an import cycle (:mod:`sdmnet.evaluation.methods` re-exports it)."""

from __future__ import annotations

from phantom.common.config import UserError


class EvalError(UserError, ValueError):
    """Bad input to an evaluation, worded as one line."""


__all__ = ["EvalError"]
