"""Inference with a trained SDMNet checkpoint: the API the evaluation and measurement commands call.

Example:
    >>> predictor = load_predictor("runs/sdmnet-cpu/ckpt.pt")             # doctest: +SKIP
    >>> disp = predictor(sample.im0, sample.im1, sample.calib)           # (H, W) float32 px, left view
"""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from phantom.common.config import UserError
from render.formats import Calib
from sdmnet.config import INFERENCE_PRECISIONS, INFERENCE_SETTINGS, to_dict
from sdmnet.evaluation.stereo_confidence import left_right_difference
from sdmnet.nn.checkpoint import CheckpointError, load_checkpoint_config, read_checkpoint, stored_pairs
from sdmnet.nn.device import resolve_device
from sdmnet.nn.model import SDMNet, fold_batch_norm, prefilter, use_cpu_layout
from sdmnet.nn.precision import exact_float32, native_bfloat16, resolve_precision
from sdmnet.provenance import PairRecord

log = logging.getLogger("veinstereo.sdmnet")


class InputError(UserError):
    """Images that the network cannot take (wrong rank, sizes that differ, values outside [0, 1])."""


UNCERTAINTY_MEASURES = {
    "spread_lr": (
        "spread + left-right in px: the standard deviation of SDMNet's disparity distribution plus the "
        "disagreement |d_left(x) - d_right(x - d_left(x))| of its two views (the right one from the mirrored "
        "pair); where the match leaves the other image, the pair's largest finite disagreement"
    ),
    "spread": (
        "standard deviation in px of SDMNet's softmax distribution over the full-resolution disparity levels, the "
        "distribution whose mean is the predicted disparity (wide where several disparities score alike)"
    ),
    "entropy": "entropy in nats of that distribution (0: one level; log of the number of levels: uniform)",
}
INTERVAL_MEASURES = ("spread_lr", "spread")  # px spreads: calibrated into intervals d +- scale * u


class Predictor:
    """A loaded SDMNet in eval mode; call it on a pair to get the left view's disparity.

    ``predict_uncertain`` also gives the uncertainty maps of :data:`UNCERTAINTY_MEASURES` (larger = less sure).

    Attributes:
        config: the resolved run configuration of the checkpoint, as a plain dict (``model``, ``loss``,
            ``train``), plus ``checkpoint``, ``iteration``, ``perceptual``, ``precision`` and ``trained_on`` (the
            number of training pairs, None where unknown, and the dataset hash).
        training_pairs: the checkpoint's training pairs (:class:`sdmnet.provenance.PairRecord`), None for a
            checkpoint that predates pair records (unknown).
    """

    uncertainty_measures = UNCERTAINTY_MEASURES
    interval_measures = INTERVAL_MEASURES

    def __init__(
        self,
        model: SDMNet,
        config: dict[str, Any],
        device: torch.device,
        training_pairs: list[PairRecord] | None = None,
    ) -> None:
        self.model = model.eval()
        self.config = config
        self.device = device
        self.training_pairs = training_pairs

    def __call__(self, left: np.ndarray, right: np.ndarray, calib: Calib | None = None) -> np.ndarray:
        """Disparity of the left view.

        Args:
            left, right: (H, W) float32 images in [0, 1] (rectified pair).
            calib: the pair's calibration, if known: its size must match the images, and a warning is logged
                when its disparity range ``[vmin, vmax]`` leaves the network's search window.

        Returns:
            (H, W) float32 disparity in px of the left view, ``x_right = x_left - d``.
        """
        left_t, right_t = self._inputs(left, right, calib)
        with torch.inference_mode():
            disp = self.model(left_t, right_t)
        return disp[0, 0].float().cpu().numpy().astype(np.float32)

    def predict_both_views(
        self, left: np.ndarray, right: np.ndarray, calib: Calib | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Both views' disparities, (H, W) float32 each: the left one ``__call__`` gives and the right one it gives on
        the mirrored pair, ``flip(self(flip(I_r), flip(I_l)))``, from two passes together
        (:meth:`sdmnet.nn.model.SDMNet.inference_views`); with the view fusion the two calls would take four."""
        left_t, right_t = self._inputs(left, right, calib)
        with torch.inference_mode():
            views = self.model.inference_views(left_t, right_t)
        d_left, d_right = (view[0, 0].float().cpu().numpy().astype(np.float32) for view in views)
        return d_left, d_right

    def predict_uncertain(
        self,
        left: np.ndarray,
        right: np.ndarray,
        calib: Calib | None = None,
        right_disparity: np.ndarray | None = None,
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Disparity of the left view and its uncertainty maps (:data:`UNCERTAINTY_MEASURES`), each (H, W) float32.

        The disparity is the mean of the network's distribution, the one ``__call__`` returns (to float rounding);
        ``spread`` is its standard deviation in px and ``entropy`` its entropy in nats
        (:mod:`sdmnet.nn.distribution`); ``spread_lr`` adds the two views' disagreement to the spread, which costs
        one more pass (the mirrored pair; none more with the view fusion, which makes that pass anyway,
        :meth:`sdmnet.nn.model.SDMNet.distribution`). A spread alone misses where the network is sure and wrong (a
        smooth surface matched at the wrong depth); the two views disagree there, since each view's error is its
        own. ``right_disparity``, the right view's disparity where the caller already has it (the scoring does),
        saves that pass.
        """
        left_t, right_t = self._inputs(left, right, calib)
        with torch.inference_mode():
            dist = self.model.distribution(left_t, right_t, right_view=right_disparity is None)
        as_numpy = {key: value[0, 0].float().cpu().numpy().astype(np.float32) for key, value in dist.items()}
        d_right = as_numpy.pop("right") if right_disparity is None else np.asarray(right_disparity, dtype=np.float32)
        disagreement = left_right_difference(as_numpy["mean"], d_right)
        finite = np.isfinite(disagreement)
        worst = float(disagreement[finite].max()) if finite.any() else 0.0
        disagreement = np.where(finite, disagreement, worst).astype(np.float32)
        maps = {
            "spread_lr": as_numpy["std"] + disagreement,
            "spread": as_numpy["std"],
            "entropy": as_numpy["entropy"],
        }
        return as_numpy["mean"], maps

    def _inputs(self, left: np.ndarray, right: np.ndarray, calib: Calib | None) -> list[torch.Tensor]:
        """The checked pair as prefiltered (1, 1, H, W) tensors on the device."""
        if not all(isinstance(im, np.ndarray) for im in (left, right)):
            kinds = f"{type(left).__name__} and {type(right).__name__}"
            raise InputError(
                f"need two (H, W) images as numpy arrays, got {kinds} (read files with sdmnet.data.readers.read_grey)"
            )
        left = np.asarray(left, dtype=np.float32)
        right = np.asarray(right, dtype=np.float32)
        if left.ndim != 2 or right.shape != left.shape:
            raise InputError(f"need two (H, W) images of one size, got {left.shape} and {right.shape}")
        if calib is not None:
            self.check_calib(calib, left.shape)
        sigma = self.model.config.prefilter_sigma_px
        tensors = [torch.from_numpy(np.ascontiguousarray(im))[None, None].to(self.device) for im in (left, right)]
        with torch.inference_mode():
            return [prefilter(t, sigma) for t in tensors]

    def check_calib(self, calib: Calib, shape: tuple[int, int]) -> None:
        """A calib of another image size is an error; a label range outside the window is a warning."""
        if calib.width and calib.height and (calib.height, calib.width) != tuple(shape):
            raise InputError(f"calib says {calib.width}x{calib.height} px but the images are {shape[1]}x{shape[0]} px")
        lo, hi = self.model.config.min_disp, self.model.config.min_disp + self.model.config.max_disp
        if calib.vmax > calib.vmin and (calib.vmin < lo or calib.vmax > hi):
            log.warning(
                "calib disparity range [%.1f, %.1f] px leaves the network's window [%d, %d] px",
                calib.vmin,
                calib.vmax,
                lo,
                hi,
            )


def inference_precision(trained: str, requested: str, device: torch.device) -> str:
    """The autocast precision a checkpoint trained at ``trained`` runs at on ``device`` when ``requested``.

    ``checkpoint`` keeps ``trained``; ``float32`` and ``bfloat16`` are used as given; ``auto`` takes bfloat16
    exactly where ``device`` computes it natively (:func:`sdmnet.nn.precision.resolve_precision`).

    Raises:
        CheckpointError: ``requested`` outside :data:`INFERENCE_PRECISIONS`.
    """
    if requested not in INFERENCE_PRECISIONS:
        raise CheckpointError(f"precision {requested!r}: allowed {', '.join(INFERENCE_PRECISIONS)}")
    return resolve_precision(trained if requested == "checkpoint" else requested, device)


def load_predictor(
    checkpoint: str | Path,
    device: str = "cpu",
    precision: str = "checkpoint",
    border_fill: str = "checkpoint",
    view_fusion: str = "checkpoint",
) -> Predictor:
    """Load an SDMNet checkpoint written by ``sdmnet train`` for inference.

    Args:
        checkpoint: the run's ``ckpt.pt``; a run trained with ``train.ema_decay`` > 0 runs its weight average
            (:mod:`sdmnet.training.averaging`), as its validation did.
        device: ``cpu``, ``cuda`` or ``cuda:N``.
        precision: the autocast precision of inference (:func:`inference_precision`): ``checkpoint`` (the one
            it was trained at), ``float32``, ``bfloat16`` or ``auto``. Another precision than the training's
            moves the disparities by rounding.
        border_fill: ``checkpoint`` (the run's ``model.border_fill``), ``off`` or ``row``
            (:func:`sdmnet.nn.model.fill_unmatched`); it changes inference only, so any checkpoint can take either.
        view_fusion: ``checkpoint`` (the run's ``model.view_fusion``), ``off`` or ``mean``
            (:func:`sdmnet.nn.model.fuse_views`); inference only as well.

    Raises:
        CheckpointError: a missing file, not an SDMNet checkpoint, one of another configuration, or an unknown
            precision (one line).
    """
    requested = {"border_fill": border_fill, "view_fusion": view_fusion}
    for key, allowed in INFERENCE_SETTINGS.items():
        if requested[key] not in ("checkpoint", *allowed):
            raise CheckpointError(f"{key} {requested[key]!r}: allowed checkpoint, {', '.join(allowed)}")
    if not isinstance(checkpoint, str | Path):
        raise CheckpointError(f"checkpoint = {checkpoint!r}: allowed: a checkpoint file's path (str or pathlib.Path)")
    path = Path(checkpoint)
    dev = resolve_device(device)
    config = load_checkpoint_config(path)
    trained = config.model.precision
    used = inference_precision(trained, precision, dev)
    ckpt = read_checkpoint(path)
    # what this predictor does: the run's own settings where the caller keeps them, overrides included
    settings = {key: getattr(config.model, key) if value == "checkpoint" else value for key, value in requested.items()}
    model = SDMNet(replace(config.model, precision=used, **settings))
    try:
        model.load_state_dict(ckpt["ema"]["weights"] if "ema" in ckpt else ckpt["model"])
    except RuntimeError as exc:
        first = str(exc).splitlines()[1].strip() if len(str(exc).splitlines()) > 1 else str(exc)
        raise CheckpointError(f"{path}: weights do not fit the stored config ({first})") from None
    fold_batch_norm(model)  # inference only: same disparities to float rounding, less work
    model.to(dev)
    exact_float32(dev)
    if dev.type == "cpu":
        use_cpu_layout(model)
    if used == "bfloat16":
        native, why = native_bfloat16(dev)
        if not native:
            log.warning(
                "%s runs in bfloat16 (trained in %s), but %s; --precision float32 runs faster here", path, trained, why
            )
    if used != trained:
        log.info("%s was trained in %s and runs in %s", path, trained, used)
    info = to_dict(config)
    info["model"].update(settings)
    info.update(
        checkpoint=str(path),
        iteration=int(ckpt["iteration"]),
        perceptual=ckpt.get("perceptual", ""),
        precision={"trained": trained, "used": used},
        weights="average" if "ema" in ckpt else "trained",
    )
    training = stored_pairs(ckpt, "training_pairs", str(path))
    info["trained_on"] = {
        "pairs": None if training is None else len(training),
        "dataset_hash": ckpt.get("dataset_hash"),
    }
    return Predictor(model, info, dev, training)
