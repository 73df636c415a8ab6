"""Method specs, as ``sdmnet compare --method`` and :mod:`sdmnet.api` take them: ``[NAME=]KIND[:VALUE]``.

``ckpt:RUN`` (an SDMNet run folder or ``ckpt.pt``), ``sgbm`` (tuned once on ``DATA/val``), ``sgbm:PARAMS.json``,
``predictions:DIR`` (a folder of a user's disparities, :mod:`sdmnet.prediction_folder`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from sdmnet.methods import EvalError, load_checkpoint_method
from sdmnet.prediction_folder import PredictionFolder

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
) -> Callable:
    """The method a ``--method`` spec names (see :data:`SPEC_FORMS`).

    Args:
        spec: ``[NAME=]ckpt:RUN``, ``[NAME=]sgbm``, ``[NAME=]sgbm:PARAMS.json`` or ``[NAME=]predictions:DIR``.
        data: the dataset (plain ``sgbm`` is tuned once on ``DATA/val``, stored as ``DATA/sgbm_params.json``).
        fmt: the dataset format, or None to detect it.
        out: where the tuned SGBM parameters go if ``DATA`` is not writable.
        device: torch device of a checkpoint.
        sgbm_params: parameter JSON for plain ``sgbm`` (default ``DATA/sgbm_params.json``).
        name: a name that overrides the spec's.
    """
    spec_name, kind, value = parse_spec(spec)
    name = name or spec_name
    if kind == "ckpt":
        return load_checkpoint_method(value, device, name)
    if kind == "predictions":
        return PredictionFolder(value, name)
    from sdmnet.sgbm import SGBMMatcher, load_params, tuned_params

    matcher = SGBMMatcher(load_params(value) if value else tuned_params(data, fmt, sgbm_params, out))
    if name:
        matcher.name = name
    return matcher


def predictions_spec(value: str) -> str:
    """``--predictions NAME=DIR`` (or ``DIR``, named after the folder) as the method spec ``NAME=predictions:DIR``."""
    name, sep, folder = value.partition("=")
    return f"{name}=predictions:{folder}" if sep else f"predictions:{value}"


__all__ = ["KINDS", "SPEC_FORMS", "method_from_spec", "parse_spec", "predictions_spec"]
