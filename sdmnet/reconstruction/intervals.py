"""Depth with error bars: a disparity spread in px propagated through the rig into a 95 % depth interval in mm.

**Per pixel.** A method's interval measure ``u`` (a spread in px, like a standard deviation:
``method.interval_measures``) and a scale ``s`` make the disparity interval ``d +- h``, ``h = s u``. Depth
``Z(d) = focal_px * baseline_mm / (d + doffs)`` falls as ``d`` grows, so the depth interval is
``[Z(d + h), Z(d - h)]``; its upper end is ``+inf`` where ``d - h + doffs <= 0`` (the interval reaches past
infinite depth), and a pixel with a non-finite spread gets ``[0, inf]`` (nothing known).

**The scale** ``s`` of the 95 % level is, in order: a split-conformal scale fitted on held-out labelled pairs
(``sdmnet eval`` / ``compare`` write it to ``calibration.json``; ``sdmnet measure`` also fits one itself on the
dataset's ``val`` split, :func:`sdmnet.evaluation.calibration.calibrate`), else the Gaussian reading of the
spread, ``s = 1.96`` (:func:`sdmnet.evaluation.confidence.gaussian_z`), which is only nominal. The record of
the scale (:func:`file_scale`, :func:`gaussian_scale`, :func:`fitted_scale`) says which and why.

**Vessel pixels** get their own scale where the calibration fitted one on the val pairs' vessel pixels
(``vessel_scale``; :mod:`sdmnet.evaluation.calibration`): the background's errors, several times the vessels' on
these phantoms, would otherwise size the vessels' intervals.

**Per vessel** (``sdmnet measure``): over the vessel's scored pixels, its depth is the mean of ``Z_rec`` and its
interval the mean of the per-pixel lower bounds and the mean of the per-pixel upper bounds
(:data:`VESSEL_INTERVAL`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from phantom.common.config import UserError
from render.formats import Calib, check_plane, read_pfm
from sdmnet.evaluation.calibration import calibrate, read_calibration
from sdmnet.evaluation.confidence import gaussian_z
from sdmnet.evaluation.methods import EvalError
from sdmnet.evaluation.uncertainty import interval_measures
from sdmnet.provenance import PairRecord, pair_hash

log = logging.getLogger(__name__)

LEVEL = "0.95"
GAUSSIAN_WHY = "not calibrated: Gaussian reading of the spread"
PIXEL_INTERVAL = (
    "95 % depth interval of a pixel = [Z(d + h), Z(d - h)] in mm, Z(x) = focal_px * baseline_mm / (x + doffs), "
    "h = scale * spread (px); Z(d - h) = inf where d - h + doffs <= 0; a non-finite spread gives [0, inf]"
)
VESSEL_INTERVAL = (
    "vessel depth = mean of Z_rec over the vessel's scored pixels; its 95 % interval = [mean of the per-pixel "
    "lower bounds, mean of the per-pixel upper bounds] over the same pixels: the interval of the mean depth when "
    "the per-pixel errors are fully correlated along the vessel (one shared offset), the honest reading for a "
    "network's smooth disparity maps, and wider than an independent-error interval would be (null upper bound: "
    "some pixel's interval is unbounded); coverage_pct = share of the scored pixels whose true depth Z_true lies "
    "inside their own pixel's interval; mean_half_width_mm = mean of (upper - lower) / 2 over the pixels with a "
    "bounded interval"
)


# ------------------------------------------------------------------------------------------ spreads
@dataclass
class Measured:
    """What ``sdmnet measure`` measures: the disparity (H, W) px, its name, the config of the method that made it
    (None for a label or a PFM), and where known its spread (H, W) px, the spread's measure name and the method
    (to fit the spread's scale on ``DATA/val`` with; None for a given map)."""

    disp: np.ndarray
    name: str
    config: dict | None
    spread: np.ndarray | None = None
    measure: str | None = None
    method: Any = None


def read_spread(path: str | Path, shape: tuple[int, ...]) -> np.ndarray:
    """A spread map in px from a PFM, or one line when it is not the disparity's (H, W)."""
    spread = check_plane(read_pfm(path), path)
    if spread.shape != tuple(shape):
        raise EvalError(
            f"{path}: uncertainty map {spread.shape[1]} x {spread.shape[0]} but the disparity is "
            f"{shape[1]} x {shape[0]}"
        )
    return spread.astype(np.float64)


def predict_spread(method: Any, left: np.ndarray, right: np.ndarray, calib: Calib, uncertain: bool = True) -> Measured:
    """The method's disparity and, with ``uncertain`` and where it names one, its first interval measure's map."""
    name, config = getattr(method, "name", "method"), getattr(method, "config", None)
    names = interval_measures(method)
    if not (uncertain and names and hasattr(method, "predict_uncertain")):
        return Measured(np.asarray(method(left, right, calib)), name, config)
    disp, maps = method.predict_uncertain(left, right, calib)
    spread = np.asarray(maps.get(names[0]), dtype=np.float64)
    if spread.shape != np.shape(disp):
        raise EvalError(f"{name}: its {names[0]!r} map has shape {spread.shape}, its disparity {np.shape(disp)}")
    return Measured(np.asarray(disp), name, config, spread, names[0], method)


# ------------------------------------------------------------------------------------------ per pixel
def depth_interval(disp: np.ndarray, spread: np.ndarray, scale: float, calib: Calib) -> tuple[np.ndarray, np.ndarray]:
    """The per-pixel depth interval ``[Z(d + h), Z(d - h)]`` in mm, ``h = scale * spread`` (module docstring).

    Args:
        disp: (H, W) disparity in px.
        spread: (H, W) spread in px (>= 0; a non-finite one is unknown: ``h = inf``).
        scale: the interval's scale ``s`` (e.g. 1.96).
        calib: the rig (``focal_px``, ``baseline_mm``, ``doffs``).

    Returns:
        ``(z_lo, z_hi)``, each (H, W) float64 mm; nan where the disparity is not finite.
    """
    d = np.asarray(disp, dtype=np.float64)
    u = np.asarray(spread, dtype=np.float64)
    if u.shape != d.shape:
        raise ValueError(f"spread {u.shape} and disparity {d.shape} differ in shape")
    h = float(scale) * np.where(np.isfinite(u), np.abs(u), np.inf)
    fb = calib.focal_px * calib.baseline_mm
    with np.errstate(divide="ignore", invalid="ignore"):
        near, far = d + h + calib.doffs, d - h + calib.doffs
        z_lo = np.where(near > 0, fb / near, np.inf)  # near = inf gives 0
        z_hi = np.where(far > 0, fb / far, np.inf)
    bad = ~np.isfinite(d)
    z_lo[bad], z_hi[bad] = np.nan, np.nan
    return z_lo, z_hi


def interval_figures(z_rec: np.ndarray, z_true: np.ndarray, z_lo: np.ndarray, z_hi: np.ndarray) -> dict:
    """The depth, its interval, coverage and half-width over scored pixels (finite ``z_rec`` and ``z_true``)."""
    keys = ("depth_mm", "depth_lo_mm", "depth_hi_mm", "true_depth_mm", "true_depth_inside")
    if z_rec.size == 0:
        return {**dict.fromkeys(keys), "coverage_pct": None, "mean_half_width_mm": None, "unbounded_pixels": 0}
    bounded = np.isfinite(z_hi)
    hi = float(z_hi.mean()) if bounded.all() else None
    lo, true = float(z_lo.mean()), float(z_true.mean())
    return {
        "depth_mm": float(z_rec.mean()),
        "depth_lo_mm": lo,
        "depth_hi_mm": hi,
        "true_depth_mm": true,
        "true_depth_inside": bool(lo <= true <= (math.inf if hi is None else hi)),
        "coverage_pct": 100.0 * float(((z_lo <= z_true) & (z_true <= z_hi)).mean()),
        "mean_half_width_mm": float(0.5 * (z_hi[bounded] - z_lo[bounded]).mean()) if bounded.any() else None,
        "unbounded_pixels": int((~bounded).sum()),
    }


# --------------------------------------------------------------------------------------------- scales
def scale_record(measure: str, scale: float, calibration: dict) -> dict:
    """The ``interval`` entry of ``measure.json`` / ``predict.json``."""
    return {
        "measure": measure,
        "level": float(LEVEL),
        "scale": float(scale),
        "calibration": calibration,
        "definition": PIXEL_INTERVAL,
    }


def gaussian_scale(measure: str, why: str = GAUSSIAN_WHY) -> dict:
    """The nominal scale 1.96: the spread read as a Gaussian standard deviation."""
    return scale_record(measure, gaussian_z(float(LEVEL)), {"source": "gaussian", "why": why})


def file_scale(path: str | Path, measure: str) -> dict:
    """The 95 % scale of ``measure`` in a ``calibration.json`` of ``sdmnet eval`` / ``compare``.

    Raises:
        EvalError: a missing or unreadable file, none fitted, none for ``measure``, or no finite 95 % scale.
    """
    doc = read_calibration(path, measure)
    scale = doc["scales"][measure][LEVEL]
    scale = math.inf if scale is None else float(scale)  # a scale stored as null: inf, too few pixels
    if not (math.isfinite(scale) and scale > 0):
        raise EvalError(f"{path}: the {LEVEL} scale of {measure!r} is not a finite positive number (too few pixels)")
    return with_vessel_scale(scale_record(measure, scale, {"source": "file", "file": str(path)}), doc, measure)


def fitted_scale(measure: str, fitted: dict | None) -> dict:
    """The scale of a :func:`sdmnet.evaluation.calibration.calibrate` record, else the Gaussian one saying why."""
    if fitted is None:
        return gaussian_scale(measure, f"{GAUSSIAN_WHY} (the method names no interval measure)")
    scale = ((fitted.get("scales") or {}).get(measure) or {}).get(LEVEL) if fitted.get("fitted") else None
    if scale is None or not (math.isfinite(scale) and scale > 0):
        why = fitted.get("why") or f"no finite {LEVEL} scale of {measure!r} on the val pixels"
        return gaussian_scale(measure, f"{GAUSSIAN_WHY} ({why})")
    calibration = {
        "source": "fitted",
        "split": fitted.get("split", "val"),
        "pairs": len(fitted.get("pairs", [])),
        "pixels": fitted.get("pixels"),
        "procedure": fitted.get("procedure") or fitted.get("method"),
    }
    return with_vessel_scale(scale_record(measure, scale, calibration), fitted, measure)


def with_vessel_scale(record: dict, calibration: dict, measure: str) -> dict:
    """``record`` with ``vessel_scale``: the 95 % scale fitted on the val pairs' vessel pixels alone, where
    ``calibration`` has a finite positive one (``mask_scales``); vessel pixels are measured with it."""
    scale = (((calibration.get("mask_scales") or {}).get(measure) or {}).get("vessel") or {}).get(LEVEL)
    if scale is not None and math.isfinite(scale) and scale > 0:
        record["vessel_scale"] = float(scale)
    return record


def scale_for(interval: dict, vessels: bool) -> float:
    """The scale of the vessel pixels (``vessel_scale`` where fitted) or of any pixel (``scale``)."""
    return float(interval.get("vessel_scale", interval["scale"]) if vessels else interval["scale"])


def method_scale(method: Any, calibration_file: str | Path | None = None) -> dict | None:
    """The scale of ``method``'s first interval measure: from ``calibration_file``, else Gaussian; None for a
    method without interval measures.

    Raises:
        EvalError: a calibration file for a method without a spread in px, or a bad file (:func:`file_scale`).
    """
    names = interval_measures(method)
    if not names or not hasattr(method, "predict_uncertain"):
        if calibration_file is not None:
            name = getattr(method, "name", "the method")
            raise EvalError(
                f"--calibration {calibration_file}: {name} gives no spread in px to scale (its uncertainty maps, if "
                "any, are rankings only); drop --calibration or use an SDMNet checkpoint"
            )
        return None
    if calibration_file is not None:
        return file_scale(calibration_file, names[0])
    return gaussian_scale(names[0])


def sample_scale(sample_dir: Path, method: Any, measure: str, calibration_file: str | Path | None = None) -> dict:
    """The scale for measuring ``DATA/SPLIT/SAMPLE``: ``calibration_file`` if given, else fitted with ``method`` on
    ``DATA/val`` (refused where a val pair has the sample's pixels, or the sample is in val), else Gaussian.

    ``method`` None (a spread map given as a file) is never fitted: there is nothing to predict the val pairs with.

    Raises:
        EvalError: a bad ``calibration_file`` (:func:`file_scale`).
    """
    if calibration_file is not None:
        return file_scale(calibration_file, measure)
    if method is None:
        return gaussian_scale(measure, f"{GAUSSIAN_WHY} (a given spread map; give --calibration FILE to scale it)")
    data, split = sample_dir.parent.parent, sample_dir.parent.name
    try:
        record = PairRecord(sample_dir.name, split, pair_hash(sample_dir / "im0.png", sample_dir / "im1.png"))
        log.info("fitting the interval scale of %s on %s", measure, data / "val")
        fitted = calibrate(method, str(data), split, [record])
    except (UserError, ValueError, OSError) as exc:  # an unusable val split: no calibration, said why
        fitted = {"fitted": False, "why": f"no calibration on {data / 'val'}: {str(exc).splitlines()[0]}"}
    out = fitted_scale(measure, fitted)
    if out["calibration"]["source"] != "fitted":
        log.warning("%s: %s", sample_dir, out["calibration"]["why"])
    return out


# ------------------------------------------------------------------------------------------ measure.md
def interval_columns(v: dict) -> str:
    """The three interval cells of a ``measure.md`` row: depth [lo, hi], coverage, mean half-width."""

    def f(x: float | None, digits: int = 2) -> str:
        return "-" if x is None else f"{x:.{digits}f}"

    hi = "inf" if v["depth_hi_mm"] is None and v["depth_lo_mm"] is not None else f(v["depth_hi_mm"])
    depth = "-" if v["depth_mm"] is None else f"{v['depth_mm']:.2f} [{f(v['depth_lo_mm'])}, {hi}]"
    return f" {depth} | {f(v['coverage_pct'], 1)} | {f(v['mean_half_width_mm'], 3)} |"


INTERVAL_HEADER = (" depth mm [95 % interval] | coverage % | mean half-width mm |", "---|---|---|")


def interval_note(interval: dict) -> str:
    """The lines under the ``measure.md`` table that say what the interval is and where its scale came from."""
    cal = interval["calibration"]
    source = {"fitted": "fitted on DATA/val", "file": f"from {cal.get('file')}"}.get(cal["source"], cal.get("why"))
    vessel = f", vessel pixels x {interval['vessel_scale']:.4g}" if "vessel_scale" in interval else ""
    head = f"interval: {interval['measure']} x {interval['scale']:.4g}{vessel} ({source})"
    return f"{head}. {PIXEL_INTERVAL}. {VESSEL_INTERVAL}"


__all__ = [
    "GAUSSIAN_WHY",
    "INTERVAL_HEADER",
    "LEVEL",
    "PIXEL_INTERVAL",
    "VESSEL_INTERVAL",
    "Measured",
    "depth_interval",
    "file_scale",
    "fitted_scale",
    "gaussian_scale",
    "interval_columns",
    "interval_figures",
    "interval_note",
    "method_scale",
    "predict_spread",
    "read_spread",
    "sample_scale",
    "scale_for",
    "scale_record",
]
