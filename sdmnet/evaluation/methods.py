"""The methods that ``eval``, ``compare``, ``predict`` and ``measure`` run: an SDMNet checkpoint or SGBM.

A *method* is any callable ``method(left, right, calib) -> (H, W) disparity`` with a ``name`` and a ``config``.
The right view's disparity, needed for the right view's reconstruction score, comes from the mirrored pair:
``d_r = flip(method(flip(I_r), flip(I_l)))`` (mirroring keeps disparities positive and in the same window).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from phantom.common.files import given_path
from render.formats import Calib, check_disparity_span
from sdmnet.evaluation.errors import EvalError
from sdmnet.provenance import PairRecord

FIXED_POINT_HINT = (
    "a map in px was expected: is it fixed point? OpenCV's StereoBM/StereoSGBM compute() gives int16 disparity "
    "x 16 (divide by 16.0; its -16 = no match), a KITTI PNG disparity x 256"
)


class SpanError(EvalError):
    """A predicted disparity of the image's width or more (:func:`check_span`); the scorer, which knows the pair,
    adds its name (:func:`naming_pair`)."""


def check_span(disp: np.ndarray, where: str) -> np.ndarray:
    """An (H, W) predicted disparity unchanged, or one :class:`SpanError` line where a finite value is W px or more
    either way (the labels' rule, :func:`render.formats.check_disparity_span`).

    Such a match lies outside the other image, so the map cannot be a disparity of these images in px: OpenCV's raw
    x 16 output scored an MAE of 317 px at a density of 100 % without a word.
    """
    return check_disparity_span(
        disp, where, unset="inf or nan for no prediction", error=SpanError, hint=FIXED_POINT_HINT
    )


@contextmanager
def naming_pair(path: Path | str) -> Iterator[None]:
    """Run a method on one pair: a :class:`SpanError` of what it returned is raised again naming the pair."""
    try:
        yield
    except SpanError as exc:
        raise SpanError(f"{path}: {exc}") from None


@dataclass
class CheckpointMethod:
    """An SDMNet checkpoint as a method (``sdmnet.evaluation.inference.load_predictor``).

    ``checkpoint`` is its file and ``training_pairs`` the pairs it trained on (None: the checkpoint predates pair
    records); scoring counts the scored pairs among them (:func:`sdmnet.evaluation.scoring.check_unseen`).
    """

    name: str
    predictor: Any
    config: dict
    checkpoint: Path | None = None
    training_pairs: list[PairRecord] | None = None

    def __call__(self, left: np.ndarray, right: np.ndarray, calib: Calib | None = None) -> np.ndarray:
        return np.asarray(self.predictor(left, right, calib), dtype=np.float32)

    @property
    def uncertainty_measures(self) -> dict[str, str]:
        return dict(getattr(self.predictor, "uncertainty_measures", {}))

    @property
    def interval_measures(self) -> tuple[str, ...]:
        return tuple(getattr(self.predictor, "interval_measures", ()))

    def predict_both_views(
        self, left: np.ndarray, right: np.ndarray, calib: Calib | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Both views' disparities at once (:meth:`Predictor.predict_both_views`)."""
        d_left, d_right = self.predictor.predict_both_views(left, right, calib)
        return np.asarray(d_left, dtype=np.float32), np.asarray(d_right, dtype=np.float32)

    def predict_uncertain(
        self,
        left: np.ndarray,
        right: np.ndarray,
        calib: Calib | None = None,
        right_disparity: np.ndarray | None = None,
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The disparity and the predictor's uncertainty maps (:meth:`Predictor.predict_uncertain`)."""
        disp, maps = self.predictor.predict_uncertain(left, right, calib, right_disparity)
        return np.asarray(disp, dtype=np.float32), maps


def checkpoint_file(path: str | Path) -> Path:
    """A checkpoint file, or ``RUN/ckpt.pt`` for a run folder; one line if neither exists (or if ``path`` is the
    empty string, which would name the working folder's ``ckpt.pt``)."""
    path = given_path(path, "checkpoint", "a checkpoint file or run folder")
    if path.is_dir():
        path = path / "ckpt.pt"
    if not path.is_file():
        raise EvalError(f"{path}: checkpoint not found (give RUN/ckpt.pt or the run folder)")
    return path


def load_checkpoint_method(
    checkpoint: str | Path,
    device: str = "cpu",
    name: str | None = None,
    inference: Mapping[str, str] | None = None,
) -> CheckpointMethod:
    """Wrap :func:`sdmnet.evaluation.inference.load_predictor` as a method named after its run; ``inference``
    holds the predictor's other keyword arguments (``precision``, ``border_fill``, ``view_fusion``; missing: the
    checkpoint's own)."""
    path = checkpoint_file(checkpoint)
    try:
        from sdmnet.evaluation.inference import load_predictor
    except ImportError as exc:
        raise EvalError(f"SDMNet inference is not available ({exc}); use --method sgbm") from None
    predictor = load_predictor(path, device=device, **(inference or {}))
    config = dict(getattr(predictor, "config", {}) or {})
    name = name or path.parent.name or "sdmnet"
    training = getattr(predictor, "training_pairs", None)
    return CheckpointMethod(name, predictor, {"checkpoint": str(path), **config}, path, training)


def load_method(
    *,
    checkpoint: str | Path | None = None,
    method: str | None = None,
    data: str | Path | None = None,
    fmt: str | None = None,
    sgbm_params: str | Path | None = None,
    out: str | Path = ".",
    device: str = "cpu",
    split: str = "test",
    tune_data: str | Path | None = None,
    store_with_data: bool = False,
    skip_bad: bool = False,
    inference: Mapping[str, str] | None = None,
) -> Callable:
    """The method a command line asks for: ``--checkpoint`` or ``--method sgbm``.

    With ``data``, SGBM is tuned on samples that ``split`` does not hold
    (:func:`sdmnet.evaluation.sgbm.sgbm_for_split`). ``inference``: a checkpoint's inference options
    (:func:`load_checkpoint_method`).
    """
    if (checkpoint is None) == (method is None):
        raise EvalError("give exactly one of --checkpoint RUN/ckpt.pt and --method sgbm")
    if checkpoint is not None:
        return load_checkpoint_method(checkpoint, device, inference=inference)
    if method != "sgbm":
        raise EvalError(f"--method {method!r} is unknown; allowed: sgbm")
    from sdmnet.evaluation.sgbm import SGBMParams, load_params, sgbm_for_split
    from sdmnet.evaluation.stereo_confidence import ConfidentSGBM

    if data is not None:
        return sgbm_for_split(
            data,
            split,
            fmt,
            out=out,
            params_file=sgbm_params,
            tune_data=tune_data,
            store_with_data=store_with_data,
            skip_bad=skip_bad,
        )
    return ConfidentSGBM(load_params(sgbm_params) if sgbm_params else SGBMParams())


def predict_both(
    method: Callable, left: np.ndarray, right: np.ndarray, calib: Calib | None, *, right_view: bool = True
) -> tuple:
    """Left- and right-view disparities of one pair (the right one from the mirrored pair), (H, W) px each.

    With ``right_view=False`` the method runs once and the right view's disparity is None.
    """
    d_left, d_right, _ = predict_views(method, left, right, calib, right_view=right_view, uncertain=False)
    return d_left, d_right


def predict_views(
    method: Callable,
    left: np.ndarray,
    right: np.ndarray,
    calib: Calib | None,
    *,
    right_view: bool = True,
    uncertain: bool = True,
    right_disparity: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray | None, dict[str, np.ndarray]]:
    """:func:`predict_both` and the left view's uncertainty maps of a method that gives them.

    A method with ``predict_uncertain(left, right, calib) -> (disparity, {measure: (H, W) map})`` is asked for
    the left view (with ``uncertain``); any other gives no maps (``{}``). ``right_disparity``, the right view's
    disparity already at hand, is handed to ``predict_uncertain`` (keyword ``right_disparity``) for a method that
    needs it for its maps. A method with ``predict_both_views(left, right, calib) -> (d_left, d_right)`` gives
    both views in one call where no maps are asked for.
    """
    where = getattr(method, "name", "method")
    maps: dict[str, np.ndarray] = {}
    d_right = None
    if uncertain and hasattr(method, "predict_uncertain"):
        known = {} if right_disparity is None else {"right_disparity": right_disparity}
        d_left, maps = method.predict_uncertain(left, right, calib, **known)
        maps = {name: np.asarray(m, dtype=np.float32) for name, m in maps.items()}
        for name, m in maps.items():
            if m.shape != left.shape:
                raise EvalError(f"{where} returned an uncertainty map {name!r} of shape {m.shape} for {left.shape}")
    elif right_view and hasattr(method, "predict_both_views"):
        d_left, d_right = method.predict_both_views(left, right, calib)
    else:
        d_left = method(left, right, calib)
    d_left = np.asarray(d_left, dtype=np.float32)
    if d_left.shape != left.shape:
        raise EvalError(f"{where} returned shape {d_left.shape} for images {left.shape}")
    if not right_view:
        return d_left, None, maps
    if d_right is None:
        d_right = np.fliplr(np.asarray(method(np.fliplr(right).copy(), np.fliplr(left).copy(), calib), np.float32))
    return d_left, np.ascontiguousarray(d_right), maps
