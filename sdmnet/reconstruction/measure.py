"""``sdmnet measure``: the reconstructed vessel surface of a simulated sample against the phantom's true vessels.

For every vessel ``k`` of ``phantom.json`` (its main centreline and branches, each with its diameter, in mm in
the left camera's frame) and every pixel with ``vessel0 == k``:

- the reconstructed depth ``Z_rec = focal_px * baseline_mm / (d + doffs)`` of the predicted disparity;
- the true depth ``Z_true`` of the vessel's top surface on that pixel's ray (the surface facing the camera): a
  swept tube is the union of the balls of its radius centred on its centreline, so the ray's first hit is the
  nearest ray-ball entry point over the centreline, sampled every ``radius / 8`` (at most 0.1 mm): for a ball at
  ``c``, ``t = c.v - sqrt(r^2 - |c - (c.v) v|^2)`` along the unit ray ``v``, and ``Z_true = t v_z``. Where the
  ray passes within ``r`` of the centreline this is the centreline depth minus the radius along the view
  direction, to within 0.003 mm of the exact tube.

Per vessel: mean and 95th percentile of ``|Z_rec - Z_true|`` in mm, the signed mean (bias; positive = the
reconstruction lies behind the true surface), and the pixels whose straight ray misses the true tube (a mask
edge, or refraction moving the vessel's image), which are not scored.

**Error bars.** With a spread in px (an SDMNet checkpoint's ``spread_lr``, or ``--uncertainty FILE.pfm`` with
``--disparity``/``--label``), each pixel gets the 95 % depth interval ``[Z(d + h), Z(d - h)]``, ``h = s * spread``,
and each vessel its depth with an interval, coverage and half-width (:mod:`sdmnet.reconstruction.intervals`,
``VESSEL_INTERVAL``). ``s`` comes from ``--calibration FILE``, else is fitted on ``DATA/val`` with the method (refused
where a val pair has the measured sample's pixels), else is the Gaussian 1.96: ``interval.calibration`` says which.
"""

from __future__ import annotations

import itertools
import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from phantom.common.config import UserError
from phantom.common.files import atomic_write_json, atomic_write_text
from render.formats import Calib, load_sample
from sdmnet.evaluation.figures import colorize_error, colour_bar, grid, write_rgb
from sdmnet.reconstruction.intervals import (
    INTERVAL_HEADER,
    VESSEL_INTERVAL,
    depth_interval,
    interval_columns,
    interval_figures,
    interval_note,
    scale_for,
)

log = logging.getLogger(__name__)


class MeasureError(UserError, ValueError):
    """Bad input to ``sdmnet measure``, worded as one line."""


def sphere_samples(polyline: np.ndarray, radius: float) -> np.ndarray:
    """Points along a polyline (n, 3) mm, no further apart than ``min(radius / 8, 0.1)`` mm."""
    polyline = np.asarray(polyline, dtype=np.float64).reshape(-1, 3)
    step = min(radius / 8.0, 0.1)
    out = [polyline[:1]]
    for a, b in itertools.pairwise(polyline):
        count = max(int(np.ceil(np.linalg.norm(b - a) / step)), 1)
        out.append(a + (b - a) * (np.arange(1, count + 1)[:, None] / count))
    return np.concatenate(out)


def vessel_tubes(vessel: dict) -> list[tuple[np.ndarray, float]]:
    """``(centreline (n, 3) mm, radius mm)`` of a phantom.json vessel's main tube and each branch."""
    tubes = [(np.asarray(vessel["centerline_mm"], dtype=np.float64), 0.5 * float(vessel["diameter_mm"]))]
    for branch in vessel.get("branches", []):
        tubes.append((np.asarray(branch["centerline_mm"], dtype=np.float64), 0.5 * float(branch["diameter_mm"])))
    return tubes


def pixel_rays(rows: np.ndarray, cols: np.ndarray, calib: Calib) -> np.ndarray:
    """(n, 3) unit ray directions of the left camera through pixel centres (col, row)."""
    k = calib.cam0
    rays = np.stack([(cols - k[0, 2]) / k[0, 0], (rows - k[1, 2]) / k[1, 1], np.ones(rows.shape)], axis=1)
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def true_top_depth(rays: np.ndarray, tubes: list[tuple[np.ndarray, float]], chunk: int = 2048) -> np.ndarray:
    """Z in mm of each ray's first hit on the tubes (union of balls along the centrelines); inf on a miss.

    Args:
        rays: (n, 3) unit directions from the left camera centre.
        tubes: ``(centreline (m, 3) mm, radius mm)`` pairs.
        chunk: rays per block (memory).
    """
    t_best = np.full(rays.shape[0], np.inf)
    for centreline, radius in tubes:
        centres = sphere_samples(centreline, radius)
        c2 = (centres**2).sum(axis=1)
        for start in range(0, rays.shape[0], chunk):
            v = rays[start : start + chunk]
            b = v @ centres.T  # (n, m): distance along the ray to the foot of each centre
            rho2 = c2[None, :] - b**2
            inside = rho2 <= radius**2
            t = np.where(inside, b - np.sqrt(np.clip(radius**2 - rho2, 0.0, None)), np.inf)
            t_best[start : start + chunk] = np.minimum(t_best[start : start + chunk], t.min(axis=1))
    return t_best * rays[:, 2]


def measure_vessels(
    disp: np.ndarray,
    vessel_mask: np.ndarray,
    calib: Calib,
    phantom: dict,
    *,
    spread: np.ndarray | None = None,
    scale: float | None = None,
) -> dict:
    """Depth errors of the reconstructed vessel surface, per vessel and over all vessel pixels, and with a spread
    map the 95 % depth interval figures (:data:`sdmnet.reconstruction.intervals.VESSEL_INTERVAL`).

    Args:
        disp: (H, W) predicted left-view disparity in px.
        vessel_mask: (H, W) vessel ids (0 = background), as ``vessel0.png``.
        calib: the sample's calibration.
        phantom: the parsed ``phantom.json`` (``vessels[].id``, ``diameter_mm``, ``centerline_mm``, ``branches``).
        spread: (H, W) spread of the disparity in px, or None (no interval figures).
        scale: the 95 % scale of the spread (interval ``d +- scale * spread``); needed with ``spread``.

    Returns:
        ``{"vessels": [per-vessel figures], "all": figures over every scored pixel, "error_map": (H, W)}``;
        the error map (signed ``Z_rec - Z_true`` mm, nan elsewhere) is not JSON and is popped by the caller.
        With ``spread`` each figures dict also holds :func:`sdmnet.reconstruction.intervals.interval_figures`.
    """
    if disp.shape != vessel_mask.shape:
        raise MeasureError(f"disparity {disp.shape[::-1]} and vessel mask {vessel_mask.shape[::-1]} differ in size")
    if spread is not None and np.shape(spread) != disp.shape:
        raise MeasureError(f"uncertainty map {np.shape(spread)[::-1]} and disparity {disp.shape[::-1]} differ in size")
    depth_rec = calib.depth_from_disparity(disp)
    bounds = None if spread is None else depth_interval(disp, spread, float(scale), calib)
    pooled: list[tuple[np.ndarray, ...]] = []
    error_map = np.full(disp.shape, np.nan)
    rows_out, all_errors = [], []
    for vessel in phantom.get("vessels", []):
        vid = int(vessel["id"])
        rows, cols = np.nonzero(vessel_mask == vid)
        entry = {"id": vid, "diameter_mm": float(vessel["diameter_mm"]), "pixels": int(rows.size)}
        z_true = true_top_depth(pixel_rays(rows, cols, calib), vessel_tubes(vessel))
        z_rec = depth_rec[rows, cols]
        hit = np.isfinite(z_true)
        scored = hit & np.isfinite(z_rec)
        err = z_rec[scored] - z_true[scored]
        error_map[rows[scored], cols[scored]] = err
        entry.update(figures(err))
        entry["pixels_missing_tube"] = int((~hit).sum())
        entry["pixels_without_depth"] = int((hit & ~np.isfinite(z_rec)).sum())
        entry["true_depth_mm_range"] = [float(z_true[hit].min()), float(z_true[hit].max())] if hit.any() else None
        if bounds is not None:
            r, c = rows[scored], cols[scored]
            pooled.append((z_rec[scored], z_true[scored], bounds[0][r, c], bounds[1][r, c]))
            entry.update(interval_figures(*pooled[-1]))
        rows_out.append(entry)
        all_errors.append(err)
    overall = figures(np.concatenate(all_errors) if all_errors else np.array([]))
    if bounds is not None:
        columns = [np.concatenate(x) for x in zip(*pooled, strict=True)] if pooled else [np.zeros(0)] * 4
        overall.update(interval_figures(*columns))
    return {"vessels": rows_out, "all": overall, "error_map": error_map}


def figures(err: np.ndarray) -> dict:
    """Mean and 95th percentile of |err|, signed mean, count (None where there is no pixel)."""
    if err.size == 0:
        return {"scored_pixels": 0, "mean_abs_mm": None, "p95_abs_mm": None, "mean_signed_mm": None}
    return {
        "scored_pixels": int(err.size),
        "mean_abs_mm": float(np.abs(err).mean()),
        "p95_abs_mm": float(np.percentile(np.abs(err), 95)),
        "mean_signed_mm": float(err.mean()),
    }


def summary(doc: dict) -> str:
    """``measure.md``: one row per vessel."""

    def f(v: float | None) -> str:
        return "-" if v is None else f"{v:.3f}"

    interval = doc.get("interval")
    extra = interval_columns if interval is not None else (lambda v: "")
    head, rule = INTERVAL_HEADER if interval is not None else ("", "")
    lines = [
        f"# Vessel depth error of {doc['method']} on {doc['sample']}",
        "",
        "| vessel | diameter mm | pixels | scored | mean abs mm | p95 abs mm | signed mean mm |" + head,
        "|---|---|---|---|---|---|---|" + rule,
    ]
    for v in doc["vessels"]:
        lines.append(
            f"| {v['id']} | {v['diameter_mm']:.2f} | {v['pixels']} | {v['scored_pixels']} | {f(v['mean_abs_mm'])} | "
            f"{f(v['p95_abs_mm'])} | {f(v['mean_signed_mm'])} |" + extra(v)
        )
    a = doc["all"]
    lines.append(
        f"| all | - | - | {a['scored_pixels']} | {f(a['mean_abs_mm'])} | {f(a['p95_abs_mm'])} | "
        f"{f(a['mean_signed_mm'])} |" + extra(a)
    )
    notes = [doc["definition"]] + ([] if interval is None else ["", interval_note(interval)])
    return "\n".join([*lines, "", *notes, ""])


DEFINITION = (
    "depth error = Z_rec - Z_true in mm on each vessel pixel (vessel0 == id): Z_rec = focal_px * baseline_mm / "
    "(d_pred + doffs); Z_true = depth of the first hit of the pixel's straight ray on the phantom's vessel tube "
    "(union of balls of radius diameter_mm / 2 along centerline_mm and branches); pixels whose ray misses the tube "
    "are not scored"
)


def read_phantom(path: Path) -> dict:
    """A ``phantom.json`` whose vessels carry what the measurement needs, or one line naming what is missing."""
    try:
        phantom = json.loads(path.read_text())
    except (UnicodeDecodeError, ValueError) as exc:
        raise MeasureError(f"{path}: not JSON ({exc})") from None
    vessels = phantom.get("vessels") if isinstance(phantom, dict) else None
    if not isinstance(vessels, list):
        raise MeasureError(f"{path}: no 'vessels' list (a phantom.json written by vein-factory)")
    needed = ("id", "diameter_mm", "centerline_mm")
    for k, vessel in enumerate(vessels):
        missing = [key for key in needed if not isinstance(vessel, dict) or key not in vessel]
        if missing:
            raise MeasureError(f"{path}: vessels[{k}] lacks {', '.join(missing)}; allowed: vessels with {needed}")
    return phantom


def measure_sample(
    sample_dir: str | Path,
    disp: np.ndarray,
    out: str | Path,
    method: str,
    method_config: dict | None = None,
    *,
    spread: np.ndarray | None = None,
    interval: dict | None = None,
) -> dict:
    """Measure one sample folder (``phantom.json``, ``vessel0.png``, ``calib.txt``) and write the outputs
    (``method_config``, where given, goes into ``measure.json``: what made the disparity).

    With ``spread`` (px) and ``interval`` (its scale record, :mod:`sdmnet.reconstruction.intervals`),
    ``measure.json`` gets ``interval`` (measure, level, scale, calibration, definitions) and the interval figures
    per vessel and over all (:func:`measure_vessels`); ``measure.md`` a column for each."""
    sample_dir, out = Path(sample_dir), Path(out)
    phantom_file = sample_dir / "phantom.json"
    if not phantom_file.exists():
        raise MeasureError(f"{phantom_file}: not found (measure needs a simulated sample with its phantom)")
    sample = load_sample(sample_dir)
    if sample.vessel0 is None:
        raise MeasureError(f"{sample_dir / 'vessel0.png'}: not found (the vessel mask of the left view)")
    if (spread is None) != (interval is None):
        raise ValueError("measure_sample needs both a spread map and its interval scale, or neither")
    if disp.shape != sample.vessel0.shape:  # named here, where the disparity's source is known
        raise MeasureError(
            f"{method}: disparity {disp.shape[1]} x {disp.shape[0]} px and the sample's vessel mask "
            f"{sample_dir / 'vessel0.png'} {sample.vessel0.shape[1]} x {sample.vessel0.shape[0]} px differ in size"
        )
    scale = None if interval is None else scale_for(interval, vessels=True)
    result = measure_vessels(disp, sample.vessel0, sample.calib, read_phantom(phantom_file), spread=spread, scale=scale)
    error_map = result.pop("error_map")
    doc: dict[str, Any] = {"sample": str(sample_dir), "method": method, "definition": DEFINITION}
    if interval is not None:
        doc["interval"] = {**interval, "vessel_definition": VESSEL_INTERVAL}
    doc.update(result)
    if method_config is not None:
        doc["method_config"] = method_config
    atomic_write_json(out / "measure.json", doc)
    atomic_write_text(out / "measure.md", summary(doc))
    scale = max(float(np.nanpercentile(np.abs(error_map), 95)) if np.isfinite(error_map).any() else 1.0, 1e-3)
    image = colorize_error(np.where(np.isfinite(error_map), np.abs(error_map), np.inf), scale)
    figure = grid([[image]], ["|Z_rec - Z_true| on vessel pixels"], footer=[colour_bar(256, 0.0, scale, "error", "mm")])
    write_rgb(out / "measure_error.png", figure)
    return doc


__all__ = [
    "DEFINITION",
    "MeasureError",
    "measure_sample",
    "measure_vessels",
    "pixel_rays",
    "sphere_samples",
    "true_top_depth",
    "vessel_tubes",
]
