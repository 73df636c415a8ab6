"""Score any model from Python: ``evaluate(dataset, predict)`` and ``compare(dataset, {name: method})``.

A notebook or a training loop hands over its own function; the outputs are those of ``sdmnet eval`` and
``sdmnet compare`` (``metrics.json``, ``summary.md``, the per-sample maps and figures)::

    from sdmnet.api import compare, evaluate

    def predict(left, right, calib):          # (H, W) float32 images in [0, 1], a render.formats.Calib or None
        return my_net(left, right)            # -> (H, W) left-view disparity in px (inf/nan = no prediction)
        # or: return disparity, sigma         # with a per-pixel uncertainty, a spread in px (larger = less sure)

    doc = evaluate("data/acrylic-cpu", predict, "runs/eval-mine")
    print(doc["mean"]["masks"]["vessel"]["mae_px"])
    compare("data/acrylic-cpu", {"mine": predict, "bm": "predictions:runs/bm", "sgbm": "sgbm"}, "runs/cmp")

A *method* here is any of: a callable ``(left, right, calib) -> disparity``; a method spec string as
``sdmnet compare --method`` takes it (``ckpt:RUN``, ``ckpt:RUN,view_fusion=off`` with that checkpoint's own
inference options, ``sgbm``, ``sgbm:PARAMS.json``, ``predictions:DIR``, each optionally ``NAME=...``); a
:class:`pathlib.Path` (or a string that is no spec) of a prediction folder; or a ready method object
(:class:`~sdmnet.evaluation.prediction_folder.PredictionFolder`, :class:`~sdmnet.evaluation.sgbm.SGBMMatcher`, a
checkpoint method).

A callable works on copies of the images and calibration. A disparity it returns of the image's width or more
is refused, naming the pair and pixel: a map in fixed point (OpenCV's int16 x 16), not px.

A plain callable runs twice per pair, on the pair and on the mirrored pair, for the right view's reconstruction
score (like our methods); ``right_view=False`` runs it once and scores the left view's reconstruction only,
which is what a prediction folder gets. It is timed in the process, its first pair's call being the warm-up (not
timed).

A checkpoint (``ckpt:RUN``) that trained on a scored pair (by content), or that scores a folder without split
folders, is refused with one line unless ``allow_seen=True`` (``--allow-seen`` of the commands). A method object of
your own may take part in that check: give it a ``training_pairs`` attribute, a list of
:class:`sdmnet.provenance.PairRecord` (or None: unknown).
"""

from __future__ import annotations

import copy
import inspect
import math
import re
import shutil
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from phantom.common.config import check_flags, is_count
from phantom.common.files import check_output_path
from phantom.common.replace_out import replaced
from sdmnet.config import INFERENCE_PRECISIONS, INFERENCE_SETTINGS
from sdmnet.data.readers import EvalSample
from sdmnet.evaluation.compare import compare as compare_methods
from sdmnet.evaluation.method_specs import (
    SPEC_FORMS,
    build_checked,
    check_before_scoring,
    check_method_name,
    method_from_spec,
    parse_spec,
)
from sdmnet.evaluation.methods import EvalError, check_span, naming_pair, predict_views
from sdmnet.evaluation.prediction_folder import PredictionFolder
from sdmnet.evaluation.run import evaluate as evaluate_method
from sdmnet.evaluation.uncertainty import check_spread

CALLABLE_UNCERTAINTY = (
    "the map a callable returned beside its disparity, ``(disparity, uncertainty)``: larger = less sure, read as "
    "a spread in px (a standard deviation) for the intervals"
)
CALLABLE_MEASURES = {"uncertainty": CALLABLE_UNCERTAINTY}


def _signature(predict: Callable) -> inspect.Signature | None:
    """``predict``'s signature, or None where Python cannot read one (some builtins; the call itself will tell)."""
    try:
        return inspect.signature(predict)
    except ValueError:
        return None


def _binds_three(signature: inspect.Signature) -> bool:
    """Whether a call with three positional arguments (left, right, calib) fits ``signature``."""
    try:
        signature.bind(None, None, None)
    except TypeError:
        return False
    return True


class CallableMethod:
    """A user's ``predict(left, right, calib) -> disparity`` as a method, timed per sample.

    Attributes:
        name: the method's name in the outputs.
        predict: the user's callable.
        right_view: also run it on the mirrored pair for the right view's reconstruction score.
        config: what ``metrics.json`` records as ``method_config``.
    """

    def __init__(self, predict: Callable, name: str | None = None, *, right_view: bool = True) -> None:
        if not callable(predict):
            kind = type(predict).__name__
            raise EvalError(f"predict must be a callable (left, right, calib) -> disparity, got {kind}")
        signature = _signature(predict)
        if signature is not None and not _binds_three(signature):
            raise EvalError(
                f"predict{signature} cannot be called as predict(left, right, calib); "
                "allowed: a callable taking the two images and the calibration (calib may be ignored)"
            )
        check_flags({"right_view": right_view}, EvalError)
        self.predict = predict
        own = getattr(predict, "name", None) or getattr(predict, "__name__", None) or ""
        self.name = name or (own if own and not own.startswith("<") else "callable")  # "<lambda>" is no name
        self.right_view = right_view
        where = f"{getattr(predict, '__module__', '?')}.{getattr(predict, '__qualname__', type(predict).__name__)}"
        self.config = {"callable": where, **dict(getattr(predict, "config", {}) or {}), "right_view": right_view}

    uncertainty_measures = CALLABLE_MEASURES
    interval_measures = ("uncertainty",)

    def __call__(self, left: np.ndarray, right: np.ndarray, calib: Any = None) -> np.ndarray:
        return self.predict_uncertain(left, right, calib)[0]

    def predict_uncertain(
        self, left: np.ndarray, right: np.ndarray, calib: Any = None
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The callable's disparity and, when it returned ``(disparity, uncertainty)``, ``{"uncertainty": map}``.

        The callable gets copies of the images and the calibration: one that normalises its inputs in place would
        otherwise change the images the reconstruction score (SSIM, L1) and the figures read afterwards.
        """
        out = self.predict(np.array(left, copy=True), np.array(right, copy=True), copy.deepcopy(calib))
        if isinstance(out, tuple):
            if len(out) != 2:
                allowed = "disparity or (disparity, uncertainty)"
                raise EvalError(f"{self.name} returned {len(out)} values; allowed: {allowed}")
            disp, spread = self._as_map(out[0], "disparity", left.shape), self._as_map(out[1], "uncertainty")
            if spread.shape == disp.shape:  # a map of another shape is refused, by name, where the maps are read
                check_spread(spread, disp, f"{self.name} (its returned uncertainty)", EvalError)
            return disp, {"uncertainty": spread}
        return self._as_map(out, "disparity", left.shape), {}

    def _as_map(self, value: Any, what: str, shape: tuple[int, ...] | None = None) -> np.ndarray:
        """``value`` as float32, or one line where it is not a map of real numbers (text, objects, complex, bool),
        or, for a disparity of the images' ``shape``, where it reaches their width (:func:`check_span`).

        Complex values would lose their imaginary part and booleans read as 0 / 1 px without a word; an integer map
        is taken (integer disparities are disparities), but OpenCV's int16 x 16 output fails the width check.
        """
        try:
            array = np.asarray(value)
        except (TypeError, ValueError) as exc:
            raise EvalError(f"{self.name} returned a {what} numpy cannot read ({exc})") from None
        if array.dtype.kind not in "iuf":
            raise EvalError(
                f"{self.name} returned a {what} of dtype {array.dtype}; allowed: real numbers (float or integer)"
            )
        disp = array.astype(np.float32)
        if shape is not None and disp.shape == tuple(shape):  # another shape is refused where the maps are read
            check_span(disp, f"{what} of {self.name} ({array.dtype})")
        return disp

    def predict_sample(self, sample: EvalSample) -> tuple[np.ndarray, np.ndarray | None, float, dict]:
        """Both views' disparities (the right one None with ``right_view=False``), the seconds they took and the
        left view's uncertainty map, if the callable gave one."""
        start = time.perf_counter()
        with naming_pair(sample.path):
            views = predict_views(self, sample.left, sample.right, sample.calib, right_view=self.right_view)
        d_left, d_right, maps = views
        return d_left, d_right, time.perf_counter() - start, maps


def as_method(
    method: Any,
    name: str | None = None,
    *,
    data: str | Path,
    fmt: str | None = None,
    out: str | Path = ".",
    device: str = "cpu",
    right_view: bool = True,
    inference: Mapping[str, str] | None = None,
) -> Callable:
    """Any method-like value (see the module docstring) as a method with a ``name`` and a ``config``;
    ``inference``: a checkpoint spec's ``precision``, ``border_fill`` and ``view_fusion``
    (``sdmnet.evaluation.inference.load_predictor``; missing: the checkpoint's own)."""
    if isinstance(method, Path):
        return PredictionFolder(method, name)
    if isinstance(method, str):
        try:
            parse_spec(method)
        except EvalError:
            if Path(method).exists():  # a plain path: a prediction folder (a file or run folder says what to give)
                return PredictionFolder(method, name)
            raise
        return method_from_spec(method, data=data, fmt=fmt, out=out, device=device, name=name, inference=inference)
    if hasattr(method, "predict_sample") or (hasattr(method, "name") and hasattr(method, "config")):
        if name:
            method.name = name
        return method
    return CallableMethod(method, name, right_view=right_view)


def evaluate(
    dataset: str | Path,
    predict: Any,
    out: str | Path | None = None,
    *,
    split: str = "test",
    name: str | None = None,
    fmt: str | None = None,
    error_max: float = 3.0,
    limit: int | None = None,
    right_view: bool = True,
    device: str = "cpu",
    precision: str = "checkpoint",
    border_fill: str = "checkpoint",
    view_fusion: str = "checkpoint",
    allow_seen: bool = False,
) -> dict:
    """Score one method on a split and write what ``sdmnet eval`` writes.

    Args:
        dataset: the dataset folder (ours, KITTI 2012/2015 or Middlebury 2014).
        predict: ``predict(left, right, calib) -> disparity`` taking (H, W) float32 images in [0, 1] and
            returning the (H, W) left-view disparity in px; or any method-like value (module docstring).
        out: output folder; default ``runs/eval-NAME``.
        split: ``train``, ``val`` or ``test``.
        name: the method's name in the outputs (default: the callable's ``__name__`` or the folder's name).
        fmt: the dataset format, or None to detect it.
        error_max: top of the error colour scale in px.
        limit: score only the first ``limit`` samples.
        right_view: run a callable on the mirrored pair too (the right view's reconstruction score).
        device: torch device of a checkpoint spec. It and the three options below change only checkpoints, but
            are checked for every method (:func:`check_switches`).
        precision: its inference precision: ``checkpoint`` (the one it was trained at), ``float32``,
            ``bfloat16`` or ``auto`` (``sdmnet.evaluation.inference.load_predictor``).
        border_fill: its border fill: ``checkpoint`` (the run's ``model.border_fill``), ``off`` or ``row``.
        view_fusion: its view fusion: ``checkpoint`` (the run's ``model.view_fusion``), ``off`` or ``mean``.
        allow_seen: let a checkpoint score pairs it trained on, or a folder without split folders.

    Returns:
        The ``metrics.json`` document (``doc["mean"]["masks"][mask]["mae_px"]`` ...).

    Raises:
        SeenError: without ``allow_seen``, a checkpoint trained on a scored pair or scores a folder read whole.
    """
    check_arguments(dataset, out, split=split, limit=limit, error_max=error_max)
    inference = {"precision": precision, "border_fill": border_fill, "view_fusion": view_fusion}
    check_switches(right_view=right_view, allow_seen=allow_seen, device=device, **inference)
    if name is not None:
        check_method_name(str(name), "name")
    options = {"data": dataset, "fmt": fmt, "device": device, "right_view": right_view}
    scoring = {"fmt": fmt, "error_max": error_max, "limit": limit, "allow_seen": allow_seen}
    if out is not None:  # checked with the other arguments; filled afresh as the command fills its --out
        with replaced(out, "sdmnet eval"):  # (SGBM's tuned parameters, written while the method is made, too)
            method = as_method(predict, name, inference=inference, out=out, **options)
            return evaluate_method(dataset, split, method, out, **scoring)
    with tempfile.TemporaryDirectory() as made_in:  # the name, hence the folder, is known once the method is made
        method = as_method(predict, name, inference=inference, out=made_in, **options)
        out = Path("runs") / f"eval-{check_method_name(method.name, 'name')}"
        check_output_path(out, "out")
        with replaced(out, "sdmnet eval"):
            out.mkdir(parents=True, exist_ok=True)
            for made in Path(made_in).iterdir():  # SGBM's tuned parameters, written while the method was made
                shutil.move(made, out / made.name)
            return evaluate_method(dataset, split, method, out, **scoring)


def compare(
    dataset: str | Path,
    methods: Mapping[str, Any] | Sequence[Any],
    out: str | Path,
    *,
    split: str = "test",
    fmt: str | None = None,
    error_max: float = 3.0,
    limit: int | None = None,
    right_view: bool = True,
    device: str = "cpu",
    precision: str = "checkpoint",
    border_fill: str = "checkpoint",
    view_fusion: str = "checkpoint",
    allow_seen: bool = False,
) -> dict[str, dict]:
    """Score several methods side by side and write what ``sdmnet compare`` writes.

    Args:
        dataset: the dataset folder.
        methods: ``{name: method-like}`` (or a list of them, named by themselves), see the module docstring.
        out: output folder (``comparison.md``, ``comparison.json``, ``comparison.png``, ``methods/NAME/``).
        split, fmt, error_max, limit, right_view, device, precision, border_fill, view_fusion, allow_seen: as for
            :func:`evaluate`.

    Returns:
        ``{method name: its metrics.json document}``.
    """
    check_arguments(dataset, out, split=split, limit=limit, error_max=error_max)
    inference = {"precision": precision, "border_fill": border_fill, "view_fusion": view_fusion}
    check_switches(right_view=right_view, allow_seen=allow_seen, device=device, **inference)
    if out is None:
        raise EvalError("out: compare needs an output folder")
    if methods is None or isinstance(methods, str | Path) or not isinstance(methods, Mapping | Sequence):
        raise EvalError(
            f"methods = {methods!r}: allowed: a mapping {{name: method}} or a list of methods (for one method, "
            "a list of one, or evaluate)"
        )
    items = list(methods.items()) if isinstance(methods, Mapping) else [(None, m) for m in methods]
    for name, _ in items:  # before any method is made (made ones may tune SGBM and store its parameters)
        if name is not None and not isinstance(name, str):
            raise EvalError(f"methods: key {name!r} is not a name; allowed: str keys, each naming one method")
        if name is not None:
            check_method_name(name)
    options = {"data": dataset, "fmt": fmt, "out": out, "device": device, "right_view": right_view}
    makers = [(_tunes(m), lambda m=m, n=n: as_method(m, n, inference=inference, **options)) for n, m in items]
    with replaced(out, "sdmnet compare"):  # as the command fills its --out (SGBM's tuned parameters included)
        made = build_checked(
            makers,
            lambda built: check_before_scoring(dataset, split, built, fmt=fmt, limit=limit, allow_seen=allow_seen),
        )
        return compare_methods(
            dataset, split, made, out, fmt=fmt, error_max=error_max, limit=limit, allow_seen=allow_seen
        )


def check_arguments(dataset: Any, out: Any, *, split: Any, limit: Any, error_max: Any) -> None:
    """Refuse, in one :class:`EvalError` line, the arguments of :func:`evaluate` and :func:`compare` that the
    command line's types would have refused, before anything is read or written: ``out`` checked as the CLI
    checks ``--out`` (not a file, not a dataset's root or sample folder)."""
    if not isinstance(dataset, str | Path):
        raise EvalError(f"dataset = {dataset!r}: allowed: a folder path (str or pathlib.Path)")
    if out is not None and not isinstance(out, str | Path):
        raise EvalError(f"out = {out!r}: allowed: a folder path (str or pathlib.Path)")
    if not isinstance(split, str):
        raise EvalError(f"split = {split!r}: allowed: a split name such as 'test' (a str)")
    if limit is not None and not is_count(limit):
        raise EvalError(f"limit = {limit!r}: allowed: None (every sample) or an integer >= 1")
    if isinstance(error_max, bool) or not isinstance(error_max, int | float) or not 0 < error_max < math.inf:
        raise EvalError(f"error_max = {error_max!r}: allowed: a finite number of px > 0")
    if out is not None:
        check_output_path(out, "out")


def check_switches(*, right_view: Any, allow_seen: Any, device: Any, **inference: Any) -> None:
    """The switches of :func:`evaluate` and :func:`compare`: two bools (:func:`check_flags`), the device's name and
    the checkpoint inference options (``precision``, ``border_fill``, ``view_fusion``), one :class:`EvalError` line.

    The device and options are checked for every method, before any is made: they only change a checkpoint, but a
    comparison may hold one beside a callable, and ``device='gpu'`` or ``precision='fp16'`` given with a callable
    alone was taken without a word. Whether CUDA is there is checked where a checkpoint loads.
    """
    check_flags({"right_view": right_view, "allow_seen": allow_seen}, EvalError)
    if not isinstance(device, str) or not re.fullmatch(r"cpu|cuda(:\d+)?", device):
        raise EvalError(f"device = {device!r}: allowed: cpu, cuda, cuda:N (a str)")
    allowed = {"precision": INFERENCE_PRECISIONS, **{k: ("checkpoint", *v) for k, v in INFERENCE_SETTINGS.items()}}
    for key, value in inference.items():
        if not isinstance(value, str) or value not in allowed[key]:
            raise EvalError(f"{key} = {value!r}: allowed: {', '.join(allowed[key])}")


def _tunes(method: Any) -> bool:
    """Whether making ``method`` may tune SGBM (and store its parameters): an ``sgbm`` spec string."""
    if not isinstance(method, str):
        return False
    try:
        return parse_spec(method)[1] == "sgbm"
    except EvalError:
        return False


__all__ = ["SPEC_FORMS", "CallableMethod", "as_method", "compare", "evaluate", "method_from_spec", "parse_spec"]
