"""Validation during training: the self-supervised loss (and the MAE where labels exist) on held-out pairs.

The validation pairs are, in order of preference: the folder given with ``--val`` (any layout), the ``val``
split of the training data, or a held-out share of the training pairs (``train.val_fraction``, at most
``train.val_pairs``; drawn with ``np.random.default_rng([seed, VAL_STREAM])`` and left out of training). With a
single training pair nothing can be held out and that pair is validated on (logged). A large split is thinned
to ``val_pairs`` evenly spaced pairs.

Each validation pair is cut once to the training crop, centred (the same window every time, so the figures of
two iterations compare), and kept in memory: at most ``val_pairs`` crops. Its loss is the training loss of
:class:`sdmnet.training.losses.SelfSupervisedLoss` with the network in eval mode; labels are read only here, for the MAE
(mean |d - label| in px over the labelled pixels of the crop), and never reach the loss.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from render.formats import FormatError
from sdmnet.config import TrainConfig
from sdmnet.data.pairs import Discovery, PairRef, find_pairs, has_split

log = logging.getLogger("veinstereo.sdmnet")

VAL_STREAM = 0x76616C  # "val": the hold-out draw's generator key, apart from the crops'


@dataclass
class ValidationPair:
    """One validation crop: (h, w) float32 views in [0, 1], the label in px (inf = none) or None, vessel pixels."""

    name: str
    left: np.ndarray
    right: np.ndarray
    disp: np.ndarray | None
    vessel: np.ndarray | None = None


@dataclass
class ValidationSplit:
    """The training pairs after the hold-out, the validation pairs, where these came from, and the split each list
    was read from (``""``: a folder read whole), as the run's pair records name them."""

    train: list[PairRef]
    val: list[PairRef]
    source: str
    train_split: str = "train"
    val_split: str = "val"


def evenly(refs: list[PairRef], count: int) -> list[PairRef]:
    """At most ``count`` pairs spread evenly over ``refs`` (first and last included)."""
    if len(refs) <= count:
        return list(refs)
    return [refs[i] for i in np.unique(np.linspace(0, len(refs) - 1, count).round().astype(int))]


def split_validation(
    found: Discovery,
    *,
    data: str | Path | None,
    val_dir: str | Path | None,
    seed: int,
    fraction: float,
    max_pairs: int,
    skip_bad: bool = False,
    skip_hint: bool = True,
) -> ValidationSplit:
    """Choose the validation pairs of a run (see the module docstring).

    Args:
        found: the training pairs.
        data: the training data folder (its ``val`` split is used when it has one), or None.
        val_dir: a validation folder given by the user, or None.
        seed: the run's seed (the hold-out draw).
        fraction: share of the training pairs held out when there is no validation folder; 0 = no validation.
        max_pairs: at most this many validation pairs.
        skip_bad: leave out bad validation pairs instead of stopping.
        skip_hint: whether a bad pair's error names ``--skip-bad`` (False: a caller without it, the ablation).
    """
    train, split = list(found.pairs), found.split
    if val_dir is not None:
        listed = find_pairs(val_dir, "val" if has_split(val_dir, "val") else "", skip_bad=skip_bad, skip_hint=skip_hint)
        return ValidationSplit(train, evenly(listed.pairs, max_pairs), f"--val {val_dir}", split, listed.split)
    if data is not None and has_split(data, "val"):
        val = find_pairs(data, "val", found.fmt, skip_bad=skip_bad, skip_hint=skip_hint).pairs
        return ValidationSplit(train, evenly(val, max_pairs), f"the val split of {data}", split, "val")
    if fraction <= 0:
        return ValidationSplit(train, [], "none (val_fraction = 0 and no val split)", split, split)
    if len(train) < 2:
        log.warning("one training pair: nothing to hold out, validating on the training pair itself")
        return ValidationSplit(train, train[:1], "the training pair (only one: nothing held out)", split, split)
    count = min(max_pairs, max(1, round(fraction * len(train))), len(train) - 1)
    held = set(np.random.default_rng([seed, VAL_STREAM]).choice(len(train), size=count, replace=False).tolist())
    val = [ref for i, ref in enumerate(train) if i in held]
    rest = [ref for i, ref in enumerate(train) if i not in held]
    source = f"{count} of {len(train)} training pairs held out (val_fraction {fraction})"
    return ValidationSplit(rest, val, source, split, split)


def run_validation_split(
    found: Discovery,
    train: TrainConfig,
    data: str | Path | None,
    val_dir: str | Path | None = None,
    *,
    skip_bad: bool = False,
    skip_hint: bool = True,
) -> ValidationSplit:
    """:func:`split_validation` with the seed, ``val_fraction`` and ``val_pairs`` of a run's ``train`` config (a
    :class:`sdmnet.config.TrainConfig`): the one choice that training and the ablation's staleness check share."""
    return split_validation(
        found,
        data=data,
        val_dir=val_dir,
        seed=train.seed,
        fraction=train.val_fraction,
        max_pairs=train.val_pairs,
        skip_bad=skip_bad,
        skip_hint=skip_hint,
    )


def centre_crop(array: np.ndarray, crop: tuple[int, int]) -> np.ndarray:
    """The centred (min(h, H), min(w, W)) window of an (H, W) array."""
    h, w = min(crop[0], array.shape[0]), min(crop[1], array.shape[1])
    y0, x0 = (array.shape[0] - h) // 2, (array.shape[1] - w) // 2
    return np.ascontiguousarray(array[y0 : y0 + h, x0 : x0 + w])


def load_validation(refs: list[PairRef], crop: tuple[int, int]) -> list[ValidationPair]:
    """Read every validation pair once (labels where the layout has them) and cut its centred crop.

    An unreadable label costs that pair its MAE (logged), not the run.
    """
    pairs = []
    for ref in refs:
        left, right = ref.load_images()
        try:
            sample = ref.load()
            label, vessel = sample.disp, sample.masks.get("vessel")
        except FormatError as exc:  # the MAE is a bonus: an unreadable label must not stop the training
            log.warning("validation pair %s: no MAE (%s)", ref.name, exc)
            label = vessel = None
        disp = None if label is None else centre_crop(label, crop)
        vessel = None if vessel is None or label is None else centre_crop(vessel, crop)
        pairs.append(ValidationPair(ref.name, centre_crop(left, crop), centre_crop(right, crop), disp, vessel))
    return pairs


def validate(
    pairs: list[ValidationPair],
    terms_of: Callable[[dict, torch.nn.Module], tuple[dict[str, torch.Tensor], torch.Tensor]],
    model: torch.nn.Module,
    device: torch.device,
) -> dict[str, float]:
    """Mean loss terms (``val_<term>``) and, where labels exist, ``val_mae_px`` over the validation pairs.

    ``val_mae_px`` pools |d - label| over every labelled pixel of the crops; ``val_vessel_mae_px`` over the
    labelled vessel pixels, where the layout marks vessels.

    Args:
        pairs: the validation crops.
        terms_of: ``terms_of(batch, net) -> (terms, disp_left)``, the trainer's forward pass and loss.
        model: the network (set to eval mode here, back to train mode after).
        device: where the network runs.
    """
    was_training = model.training
    model.eval()
    sums: dict[str, float] = {}
    errors, pixels = np.zeros(2), np.zeros(2, dtype=np.int64)  # all labelled pixels, vessel pixels
    try:
        with torch.no_grad():
            for pair in pairs:
                batch = {
                    "left": torch.from_numpy(pair.left)[None, None].to(device),
                    "right": torch.from_numpy(pair.right)[None, None].to(device),
                }
                terms, disp = terms_of(batch, model)
                for name, value in terms.items():
                    sums[name] = sums.get(name, 0.0) + float(value)
                if pair.disp is not None:
                    labelled = np.isfinite(pair.disp)
                    error = np.abs(disp[0, 0].float().cpu().numpy() - pair.disp)
                    vessel = (
                        labelled & (np.asarray(pair.vessel) > 0) if pair.vessel is not None else np.zeros_like(labelled)
                    )
                    for i, mask in enumerate((labelled, vessel)):
                        errors[i] += float(error[mask].sum())
                        pixels[i] += int(mask.sum())
    finally:
        model.train(was_training)
    record = {f"val_{name}": value / len(pairs) for name, value in sums.items()}
    if pixels[0]:
        record["val_mae_px"] = float(errors[0] / pixels[0])
    if pixels[1]:
        record["val_vessel_mae_px"] = float(errors[1] / pixels[1])
    return record


__all__ = [
    "VAL_STREAM",
    "ValidationPair",
    "ValidationSplit",
    "centre_crop",
    "evenly",
    "load_validation",
    "run_validation_split",
    "split_validation",
    "validate",
]
