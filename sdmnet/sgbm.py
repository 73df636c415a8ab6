"""OpenCV's StereoSGBM as a baseline matcher, with parameters tuned once on a validation split and stored as JSON.

The search window is ``[d_min, d_min + ndisp)`` px: ``d_min`` is ``SGBMParams.min_disparity`` (OpenCV's
``minDisparity``; 0 for our rigs, whose doffs already moves every label into ``[0, ndisp)``), ``ndisp`` is the
calib's, rounded up to OpenCV's multiple of 16. Both images are padded on the left by the window so that the
first columns get a match too; pixels SGBM leaves invalid are filled by KITTI's background interpolation
(``fill = true``) or marked inf (``fill = false``).
"""

from __future__ import annotations

import itertools
import json
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
from tqdm import tqdm

from phantom.common.config import ConfigError, from_table, param, to_dict, validate
from phantom.common.files import atomic_write_json
from render.formats import Calib
from sdmnet.metrics import disparity_metrics, fill_invalid

log = logging.getLogger(__name__)

MODES = {"sgbm": 0, "hh": 1, "sgbm_3way": 2, "hh4": 3}
DEFAULT_GRID: dict[str, tuple] = {
    "block_size": (3, 5, 7, 9, 11, 15),
    "p2_factor": (32, 96, 192),
    "uniqueness": (0, 10),
    "prefilter_sigma_px": (0.0, 1.0, 2.0, 3.0),
}
TUNE_CRITERION = "mean over the validation samples of MAE (px) on all labelled pixels"


@dataclass(frozen=True)
class SGBMParams:
    """StereoSGBM settings (P1 = p1_factor * block_size^2, P2 = p2_factor * block_size^2, grey input)."""

    block_size: int = param(5, ge=1, le=31, help="matched block size in px (odd)")
    p1_factor: int = param(8, ge=0, help="P1 = p1_factor * block_size^2: penalty of a 1 px disparity change")
    p2_factor: int = param(32, ge=0, help="P2 = p2_factor * block_size^2: penalty of a larger change (> P1)")
    uniqueness: int = param(5, ge=0, le=100, help="uniquenessRatio in %")
    speckle_window: int = param(100, ge=0, help="speckleWindowSize in px (0 = no speckle filter)")
    speckle_range: int = param(2, ge=0, help="speckleRange in px")
    disp12_max_diff: int = param(1, ge=-1, help="left-right check tolerance in px (-1 = off)")
    pre_filter_cap: int = param(63, ge=1, le=63, help="preFilterCap")
    mode: str = param("sgbm_3way", choices=tuple(MODES), help="OpenCV mode")
    min_disparity: int = param(0, help="d_min: start of the search window in px")
    ndisp_default: int = param(128, ge=16, help="search width in px where the calib gives none (KITTI)")
    fill: bool = param(True, help="fill invalid pixels (KITTI background interpolation) instead of inf")
    prefilter_sigma_px: float = param(0.0, ge=0.0, help="Gaussian pre-filter of both images (paper 5.4); 0 = off")

    def __post_init__(self) -> None:
        validate(self)
        if self.block_size % 2 == 0:
            raise ConfigError(f"sgbm: key 'block_size' = {self.block_size} must be odd")
        if self.p2_factor <= self.p1_factor:
            raise ConfigError(f"sgbm: key 'p2_factor' = {self.p2_factor} must exceed p1_factor = {self.p1_factor}")


def search_window(params: SGBMParams, calib: Calib | None) -> tuple[int, int]:
    """``(d_min, num)``: the window ``[d_min, d_min + num)`` in px, ``num`` a multiple of 16."""
    ndisp = calib.ndisp if calib is not None and calib.ndisp > 0 else params.ndisp_default
    return params.min_disparity, int(16 * np.ceil(ndisp / 16))


def to_uint8(image: np.ndarray) -> np.ndarray:
    """An (H, W) float image in [0, 1] as uint8 (SGBM matches 8-bit images)."""
    return np.clip(np.rint(np.asarray(image, dtype=np.float64) * 255.0), 0, 255).astype(np.uint8)


class SGBMMatcher:
    """Callable ``matcher(left, right, calib) -> (H, W) float32`` left-view disparity in px."""

    name = "sgbm"

    def __init__(self, params: SGBMParams | None = None) -> None:
        self.params = params or SGBMParams()
        self.config = {"method": "sgbm", **to_dict(self.params)}

    def __call__(self, left: np.ndarray, right: np.ndarray, calib: Calib | None = None) -> np.ndarray:
        """Match one rectified pair.

        Args:
            left, right: (H, W) float images in [0, 1] of the same size.
            calib: the pair's calibration (its ``ndisp`` sets the search width) or None.

        Returns:
            (H, W) float32 disparity of the left view in px (filled, or inf where invalid if ``fill`` is off).
        """
        import cv2

        if left.shape != right.shape or left.ndim != 2:
            raise ValueError(f"SGBM needs two (H, W) images of one size, got {left.shape} and {right.shape}")
        p = self.params
        d_min, num = search_window(p, calib)
        pad = max(num + max(d_min, 0), 0)
        if p.prefilter_sigma_px > 0:
            left, right = (
                cv2.GaussianBlur(np.asarray(im, np.float32), (0, 0), p.prefilter_sigma_px) for im in (left, right)
            )
        a = cv2.copyMakeBorder(to_uint8(left), 0, 0, pad, 0, cv2.BORDER_REPLICATE)
        b = cv2.copyMakeBorder(to_uint8(right), 0, 0, pad, 0, cv2.BORDER_REPLICATE)
        matcher = cv2.StereoSGBM_create(
            minDisparity=d_min,
            numDisparities=num,
            blockSize=p.block_size,
            P1=p.p1_factor * p.block_size**2,
            P2=p.p2_factor * p.block_size**2,
            disp12MaxDiff=p.disp12_max_diff,
            preFilterCap=p.pre_filter_cap,
            uniquenessRatio=p.uniqueness,
            speckleWindowSize=p.speckle_window,
            speckleRange=p.speckle_range,
            mode=MODES[p.mode],
        )
        raw = matcher.compute(a, b)[:, pad:]
        disp = raw.astype(np.float32) / 16.0
        disp[raw < d_min * 16] = np.nan
        return fill_invalid(disp).astype(np.float32) if p.fill else np.where(np.isnan(disp), np.inf, disp)


# -------------------------------------------------------------------------------------------- tuning
def tune_sgbm(samples: Sequence, grid: Mapping[str, Sequence] | None = None) -> tuple[SGBMParams, list[dict]]:
    """Pick the grid point with the lowest mean MAE on the samples' ``all`` masks.

    Args:
        samples: :class:`sdmnet.readers.EvalSample` objects with labels (the validation split).
        grid: ``{SGBMParams field: values}``; default :data:`DEFAULT_GRID`.

    Returns:
        The best parameters and one row per grid point (the parameters and their mean MAE in px).
    """
    grid = dict(grid or DEFAULT_GRID)
    names = {f.name for f in fields(SGBMParams)}
    for key in grid:
        if key not in names:
            raise ConfigError(f"sgbm grid: unknown key '{key}'; allowed: {', '.join(sorted(names))}")
    labelled = [s for s in samples if s.disp is not None and s.masks.get("all") is not None and s.masks["all"].any()]
    if not labelled:
        raise ConfigError("sgbm tuning needs samples with disparity labels; the validation split has none")
    rows = []
    points = list(itertools.product(*grid.values()))
    for values in tqdm(points, desc="tune sgbm", unit="setting", leave=False):
        try:
            params = SGBMParams(**dict(zip(grid, values, strict=True)))
        except ConfigError:
            continue
        matcher = SGBMMatcher(params)
        maes = [
            disparity_metrics(matcher(s.left, s.right, s.calib), s.disp, s.masks["all"])["mae_px"] for s in labelled
        ]
        rows.append({**dict(zip(grid, values, strict=True)), "mae_px": float(np.mean(maes))})
    if not rows:
        raise ConfigError("sgbm grid: no valid setting in the grid")
    best = min(rows, key=lambda r: r["mae_px"])
    return SGBMParams(**{k: v for k, v in best.items() if k != "mae_px"}), rows


def save_params(path: str | Path, params: SGBMParams, **provenance: object) -> Path:
    """Write the parameters (and how they were chosen) as JSON."""
    return atomic_write_json(path, {"params": to_dict(params), **provenance})


def load_params(path: str | Path) -> SGBMParams:
    """Read parameters written by :func:`save_params` (unknown keys are refused by name)."""
    path = Path(path)
    try:
        table = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: SGBM parameter file not found") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: not JSON ({exc.msg} at line {exc.lineno})") from None
    return from_table(SGBMParams, table.get("params", table), source=str(path), section="params")


def tuned_params(data: str | Path, fmt: str | None, path: str | Path | None, out_dir: str | Path) -> SGBMParams:
    """The stored parameters at ``path`` (default ``DATA/sgbm_params.json``), tuning on ``val`` if none exist.

    The tuned file goes to ``path``; if that folder is not writable, into ``out_dir``.
    """
    from sdmnet.readers import list_samples

    data = Path(data)
    target = Path(path) if path is not None else data / "sgbm_params.json"
    if target.exists():
        log.info("SGBM parameters from %s", target)
        return load_params(target)
    samples = [ref.load() for ref in list_samples(data, "val", fmt)]
    log.info("tuning SGBM on %d validation samples of %s (%d settings)", len(samples), data, _grid_size())
    params, rows = tune_sgbm(samples)
    provenance = {
        "tuned_on": {"data": str(data), "split": "val", "samples": len(samples), "criterion": TUNE_CRITERION},
        "grid": {k: list(v) for k, v in DEFAULT_GRID.items()},
        "results": rows,
    }
    try:
        save_params(target, params, **provenance)
    except OSError:
        target = Path(out_dir) / "sgbm_params.json"
        save_params(target, params, **provenance)
    log.info("SGBM parameters tuned and stored in %s", target)
    return params


def _grid_size() -> int:
    return int(np.prod([len(v) for v in DEFAULT_GRID.values()]))


__all__ = [
    "DEFAULT_GRID",
    "SGBMMatcher",
    "SGBMParams",
    "load_params",
    "save_params",
    "search_window",
    "tune_sgbm",
    "tuned_params",
]
