"""Method specs, as ``sdmnet compare --method`` and :mod:`sdmnet.api` take them: ``[NAME=]KIND[:VALUE]``.

``ckpt:RUN`` (an SDMNet run folder or ``ckpt.pt``), ``sgbm`` (tuned on ``DATA/val``, never on the scored split),
``sgbm:PARAMS.json``,
``predictions:DIR`` (a folder of a user's disparities, :mod:`sdmnet.evaluation.prediction_folder`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from sdmnet.evaluation.methods import EvalError, load_checkpoint_method
from sdmnet.evaluation.prediction_folder import PredictionFolder

KINDS = ("ckpt", "sgbm", "predictions")
SPEC_FORMS = "[NAME=]ckpt:RUN, [NAME=]sgbm, [NAME=]sgbm:PARAMS.json or [NAME=]predictions:DIR"


def parse_spec(spec: str) -> tuple[str | None, str, str | None]:
    """``[NAME=]KIND[:VALUE]`` as ``(name or None, kind, value or None)``; one line for a bad spec."""
    name, sep, rest = spec.partition("=")
    if not sep:
        name, rest = None, spec
    kind, _, value = rest.partition(":")
    kind = {"checkpoint": "ckpt", "pred": "predictions"}.get(kind, kind)
    if kind not in KINDS or (name is not None and not name) or (kind != "sgbm" and not value):
        raise EvalError(f"--method {spec!r}: expected {SPEC_FORMS}")
    return name, kind, value or None


def method_from_spec(
    spec: str,
    *,
    data: str | Path,
    fmt: str | None = None,
    out: str | Path = ".",
    device: str = "cpu",
    sgbm_params: str | Path | None = None,
    name: str | None = None,
    split: str = "test",
    tune_data: str | Path | None = None,
    store_with_data: bool = False,
    precision: str = "checkpoint",
) -> Callable:
    """The method a ``--method`` spec names (see :data:`SPEC_FORMS`).

    Args:
        spec: ``[NAME=]ckpt:RUN``, ``[NAME=]sgbm``, ``[NAME=]sgbm:PARAMS.json`` or ``[NAME=]predictions:DIR``.
        data: the dataset (SGBM is tuned on samples of it that ``split`` does not hold,
            :func:`sdmnet.evaluation.sgbm.sgbm_for_split`).
        fmt: the dataset format, or None to detect it.
        out: where tuned SGBM parameters go (``out/sgbm_params.json``).
        device: torch device of a checkpoint.
        sgbm_params: parameter JSON for plain ``sgbm`` (refused if tuned on a scored sample).
        name: a name that overrides the spec's.
        split: the scored split (SGBM never tunes on it).
        tune_data: a folder to tune plain ``sgbm`` on instead of ``DATA/val``.
        store_with_data: store tuned parameters as ``DATA/sgbm_params.json`` instead of under ``out``.
        precision: inference precision of a checkpoint (``sdmnet.evaluation.inference.load_predictor``).
    """
    spec_name, kind, value = parse_spec(spec)
    name = name or spec_name
    if kind == "ckpt":
        return load_checkpoint_method(value, device, name, precision)
    if kind == "predictions":
        return PredictionFolder(value, name)
    from sdmnet.evaluation.sgbm import sgbm_for_split

    matcher = sgbm_for_split(
        data,
        split,
        fmt,
        out=out,
        params_file=value or sgbm_params,
        tune_data=None if value else tune_data,
        store_with_data=store_with_data,
    )
    if name:
        matcher.name = name
    return matcher


def predictions_spec(value: str) -> str:
    """``--predictions NAME=DIR`` (or ``DIR``, named after the folder) as the method spec ``NAME=predictions:DIR``."""
    name, sep, folder = value.partition("=")
    return f"{name}=predictions:{folder}" if sep else f"predictions:{value}"


__all__ = ["KINDS", "SPEC_FORMS", "method_from_spec", "parse_spec", "predictions_spec"]
