"""The disparity that ``sdmnet measure`` measures: a label, a PFM, SGBM or a checkpoint's prediction, with its
spread where it has one.

With ``--method sgbm`` and no ``--sgbm-params``, the dataset's ``DATA/sgbm_params.json`` (``DATA`` = the sample's
grandparent folder) is used only when its content hash is that of ``DATA/val`` as it is now
(:func:`sdmnet.evaluation.sgbm.stored_matches`); a file tuned on other images, or written before content hashes, is
stale: it is not used and SGBM runs with its documented defaults, with one warning line. ``measure.json`` records the
method's config, for SGBM its ``tuning`` (``tuned_on_hash``, ``tuned_on_matches``).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from render.formats import check_label, check_plane, load_sample, read_pfm
from sdmnet.evaluation.methods import load_method
from sdmnet.evaluation.uncertainty import check_spread
from sdmnet.reconstruction.intervals import Measured, predict_spread, read_spread
from sdmnet.reconstruction.measure import MeasureError

if TYPE_CHECKING:
    from sdmnet.evaluation.sgbm import SGBMMatcher

log = logging.getLogger("sdmnet.reconstruction.measure")  # the command's logger, as in sdmnet.cli.measure

SAMPLE_FOLDER = "a sample folder of a simulated dataset (DATA/SPLIT/NNNNN, with phantom.json)"
CHECKPOINT_ONLY = {"device": "cpu", "precision": "checkpoint", "border_fill": "checkpoint", "view_fusion": "checkpoint"}
"""The options of how a checkpoint runs (``inference``), with the defaults that mean "not given"."""


def check_sample_folder(sample_dir: Path, phantom: bool = True) -> None:
    """One line unless ``sample_dir`` is a simulated sample folder: missing, a file, a dataset or a split folder of
    one (naming a sample of it), or, with ``phantom``, a folder without ``phantom.json``. Checked before anything is
    read or loaded, where the first file read (``disp0.pfm`` of ``--label``) would be named instead."""
    if not sample_dir.exists():
        raise MeasureError(f"--sample {sample_dir}: no such folder; allowed: {SAMPLE_FOLDER}")
    if not sample_dir.is_dir():
        raise MeasureError(f"--sample {sample_dir}: is a file, not a sample folder; allowed: {SAMPLE_FOLDER}")
    if (sample_dir / "phantom.json").exists():
        return
    inside = sorted(sample_dir.glob("*/phantom.json")) or sorted(sample_dir.glob("*/*/phantom.json"))
    if inside:
        raise MeasureError(
            f"--sample {sample_dir}: is a dataset or a split folder, not a sample folder; allowed: one of its "
            f"samples, such as {inside[0].parent}"
        )
    if phantom:
        raise MeasureError(
            f"{sample_dir / 'phantom.json'}: not found (measure needs a simulated sample with its phantom); allowed: "
            f"--sample {SAMPLE_FOLDER}"
        )


def refuse_ignored(checkpoint: str | None, method: str | None, sgbm_params: object, inference: dict | None) -> None:
    """One line for an option that the chosen disparity would ignore: ``--sgbm-params`` without ``--method sgbm``,
    and ``--device``, ``--precision``, ``--border-fill`` or ``--view-fusion`` (other than their defaults) without
    ``--checkpoint``."""
    if sgbm_params is not None and method != "sgbm":
        raise MeasureError(
            f"--sgbm-params {sgbm_params}: sets SGBM's parameters, which only --method sgbm runs; drop it"
        )
    if checkpoint is None:
        for key, value in (inference or {}).items():
            if key in CHECKPOINT_ONLY and value != CHECKPOINT_ONLY[key]:
                option = "--" + key.replace("_", "-")
                raise MeasureError(
                    f"{option} {value}: sets how a checkpoint runs, which only --checkpoint gives; drop it"
                )


def refuse_tuned_on(params_file: Path, sample_dir: Path) -> None:
    """One line if the SGBM parameters in ``params_file`` were tuned on the sample being measured."""
    from sdmnet.evaluation.sgbm import tuning_record  # an unreadable file is load_params' to report, in its own words

    if str(sample_dir.resolve()) in tuning_record(params_file).get("sample_paths", []):
        raise MeasureError(
            f"{params_file}: these SGBM parameters were tuned on {sample_dir}, the sample being measured; "
            "measure a sample they were not tuned on, or give --sgbm-params tuned elsewhere"
        )


def sample_disparity(sample_dir: Path, **kwargs: Any) -> tuple[np.ndarray, str, dict | None]:
    """The left-view disparity (H, W) px to measure, its name and the config of the method that made it (None
    for a label or a PFM): :func:`sample_prediction` (same arguments) without the spread."""
    measured = sample_prediction(sample_dir, uncertain=False, **kwargs)
    return measured.disp, measured.name, measured.config


def sample_prediction(
    sample_dir: Path,
    *,
    checkpoint: str | None = None,
    method: str | None = None,
    disparity: str | Path | None = None,
    label: bool = False,
    uncertainty: str | Path | None = None,
    sgbm_params: str | Path | None = None,
    inference: dict[str, str] | None = None,
    uncertain: bool = True,
    phantom: bool = False,
) -> Measured:
    """The disparity to measure (the label, a PFM, or a method's prediction) and, with ``uncertain``, its spread:
    a method's first interval measure (:meth:`predict_uncertain`), or the ``uncertainty`` PFM (px) given with
    ``disparity`` or ``label``. ``inference``: how a checkpoint runs (``device``, and ``load_predictor``'s options
    that :func:`sdmnet.evaluation.methods.load_method` passes on: ``precision``, ``border_fill``, ``view_fusion``).
    ``phantom``: the sample must hold its ``phantom.json`` (``sdmnet measure``), checked with the folder first.

    Raises:
        MeasureError: not exactly one of ``checkpoint``, ``method``, ``disparity`` and ``label``; an option the
            chosen one would ignore (:func:`refuse_ignored`); a ``sample_dir`` that is not a (simulated) sample
            folder (:func:`check_sample_folder`); ``uncertainty`` with a method, or of another size than
            the disparity, or NaN, infinite or negative where the disparity is finite, or all NaN
            (:func:`check_spread`); SGBM parameters tuned on the sample being measured.
    """
    chosen = [x is not None for x in (checkpoint, method, disparity)] + [label]
    if sum(chosen) != 1:
        raise MeasureError("give exactly one of --checkpoint, --method sgbm, --disparity FILE.pfm, --label")
    if uncertainty is not None and not (label or disparity is not None):
        raise MeasureError(f"--uncertainty {uncertainty}: goes with --disparity or --label (a method gives its own)")
    refuse_ignored(checkpoint, method, sgbm_params, inference)
    check_sample_folder(Path(sample_dir), phantom)
    if label or disparity is not None:
        if label:
            name = "disp0_vessel.pfm" if (sample_dir / "disp0_vessel.pfm").exists() else "disp0.pfm"
            disp, title = check_label(read_pfm(sample_dir / name), sample_dir / name), f"label ({name})"
        else:
            disp, title = check_label(check_plane(read_pfm(disparity), disparity), disparity), str(disparity)
            if not np.isfinite(disp).any():  # it measured "mean None mm over 0 px" and exited 0
                raise MeasureError(
                    f"--disparity {disparity}: no pixel has a finite disparity (all +inf: no value); allowed: a map "
                    "with finite disparities on the vessels"
                )
        if uncertainty is None or not uncertain:
            return Measured(disp, title, None)
        spread = check_spread(read_spread(uncertainty, disp.shape), disp, uncertainty, MeasureError)
        return Measured(disp, title, None, spread, "spread")
    if method == "sgbm":
        matcher = sgbm_matcher(sample_dir, sgbm_params)
    else:
        options = dict(inference or {})
        matcher = load_method(
            checkpoint=checkpoint, method=method, device=options.pop("device", "cpu"), inference=options
        )
    sample = load_sample(sample_dir, labels=False)
    return predict_spread(matcher, sample.im0, sample.im1, sample.calib, uncertain)


def sgbm_matcher(sample_dir: Path, sgbm_params: str | Path | None) -> SGBMMatcher:
    """SGBM for one sample of ``DATA/SPLIT/SAMPLE``: with ``sgbm_params`` (as given), else with
    ``DATA/sgbm_params.json`` where it was tuned on ``DATA/val`` as it is now, else with the documented defaults.
    ``matcher.config["tuning"]`` says which and, for a file, ``tuned_on_hash`` and ``tuned_on_matches``."""
    from sdmnet.data.pairs import has_split
    from sdmnet.evaluation.sgbm import (
        SGBMMatcher,
        SGBMParams,
        given_file_tuning,
        load_params,
        split_record,
        stored_matches,
    )

    data = sample_dir.parent.parent
    params_file = Path(sgbm_params) if sgbm_params is not None else None
    implicit = data / "sgbm_params.json"
    current = None  # DATA/val as it is now, read only where there is a file to check against it
    if (params_file is not None or implicit.is_file()) and has_split(data, "val") and sample_dir.parent.name != "val":
        current = split_record(data, "val")
    tuning: dict = {"tuned": False, "reason": "no --sgbm-params and no DATA/sgbm_params.json", "samples": []}
    if params_file is None and implicit.is_file():
        if current is not None and stored_matches(implicit, current):
            params_file = implicit
        else:
            reason = (
                f"{implicit}: tuned on other images than {data / 'val'} holds now, or before content hashes"
                if current is not None
                else f"{implicit}: {data} has no val split, apart from the measured sample's, to check it against"
            )
            log.warning(
                "%s; not used: SGBM runs with its documented defaults (give --sgbm-params FILE to use it)", reason
            )
            tuning = {"tuned": False, "reason": f"{reason}; not used", "samples": []}
    if params_file is None:
        matcher = SGBMMatcher(SGBMParams())
    else:
        refuse_tuned_on(params_file, sample_dir)
        matcher = SGBMMatcher(load_params(params_file))
        tuning = given_file_tuning(params_file, current)
    matcher.config["tuning"] = tuning
    return matcher


__all__ = [
    "check_sample_folder",
    "refuse_ignored",
    "refuse_tuned_on",
    "sample_disparity",
    "sample_prediction",
    "sgbm_matcher",
]
