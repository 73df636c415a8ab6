"""OpenCV's StereoSGBM as a baseline matcher, with parameters tuned on samples that are never scored, stored as JSON.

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
from sdmnet.evaluation.metrics import disparity_metrics, fill_invalid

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
        samples: :class:`sdmnet.data.readers.EvalSample` objects with labels (the validation split).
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
    for values in tqdm(points, desc="tune sgbm", unit="setting", leave=False, disable=None):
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
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not JSON (not UTF-8 text)") from None
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: not an SGBM parameter file (a JSON object with 'params')")
    return from_table(SGBMParams, table.get("params", table), source=str(path), section="params")


class TuningError(ConfigError):
    """A tuning request that would tune on the scored samples, worded as one line."""


def _tuning_record(data: Path, split: str, refs: Sequence) -> dict:
    """Where a tuning set lies and which samples it holds (written into sgbm_params.json and metrics.json)."""
    return {
        "data": str(data),
        "split": split,
        "samples": [ref.name for ref in refs],
        "sample_paths": [str(Path(ref.path).resolve()) for ref in refs if ref.path is not None],
        "criterion": TUNE_CRITERION,
    }


def _overlap(tuning_paths: Sequence[str], scored: set[str]) -> list[str]:
    return sorted(set(tuning_paths) & scored)


def tuning_record(path: str | Path) -> dict:
    """The ``tuned_on`` record of a stored parameter file ({} when it has none or cannot be read)."""
    try:
        record = json.loads(Path(path).read_text()).get("tuned_on") or {}
    except (OSError, ValueError, AttributeError):
        return {}
    return record if isinstance(record, dict) else {}


def _stored_matches(path: Path, record: dict) -> bool:
    """True when a stored parameter file says it was tuned on exactly the samples of ``record``."""
    stored = tuning_record(path)
    return bool(stored) and sorted(stored.get("sample_paths", [])) == sorted(record["sample_paths"])


def _tune_and_store(refs: Sequence, record: dict, target: Path) -> SGBMParams:
    samples = [ref.load() for ref in refs]  # a bad sample stops here, before anything is said or written
    log.info("tuning SGBM on %d samples of %s (%d settings)", len(refs), record["data"], _grid_size())
    params, rows = tune_sgbm(samples)
    grid = {k: list(v) for k, v in DEFAULT_GRID.items()}
    save_params(target, params, tuned_on=record, grid=grid, results=rows)
    log.info("SGBM parameters tuned and stored in %s", target)
    return params


def sgbm_for_split(
    data: str | Path,
    split: str,
    fmt: str | None = None,
    *,
    out: str | Path,
    params_file: str | Path | None = None,
    tune_data: str | Path | None = None,
    store_with_data: bool = False,
    skip_bad: bool = False,
) -> SGBMMatcher:
    """The SGBM matcher that scores ``split`` of ``data``, tuned on samples that are never scored.

    The rule, in order: ``params_file`` is used as given (refused if its record names a scored sample);
    ``tune_data`` is a folder to tune on (its ``val`` split, else the whole folder; refused if it shares a
    sample with the scored split); else ``data``'s own ``val`` split when it has one and it is not the scored
    split (tuned once, the result reused while the val samples are the same); else no tuning at all: the
    documented defaults of :class:`SGBMParams`, with a warning that says so. Tuned parameters go to
    ``out/sgbm_params.json`` (``data/sgbm_params.json`` with ``store_with_data``).

    Args:
        data: the dataset folder to score.
        split: the split to score.
        fmt: the dataset format, or None to detect it.
        out: the command's output folder.
        params_file: stored parameters (``--sgbm-params``).
        tune_data: a folder to tune on (``--tune-data``).
        store_with_data: store tuned parameters in ``data`` instead of ``out``.
        skip_bad: leave out pairs that cannot be read (see :func:`sdmnet.data.pairs.find_pairs`).

    Returns:
        the matcher; ``matcher.config["tuning"]`` records the tuning set (``samples``: names) or why none.

    Raises:
        TuningError: the named parameters or tuning folder hold a scored sample.
    """
    from sdmnet.data.pairs import find_pairs, has_split, split_dir

    data = Path(data)
    scored_refs = find_pairs(data, split, fmt, skip_bad=skip_bad).pairs
    scored = {str(Path(ref.path).resolve()) for ref in scored_refs if ref.path is not None}
    target = (data if store_with_data else Path(out)) / "sgbm_params.json"
    if params_file is not None:
        params = load_params(params_file)
        record = tuning_record(params_file)
        shared = _overlap(record.get("sample_paths", []), scored)
        if shared:
            raise TuningError(
                f"{params_file}: these SGBM parameters were tuned on {len(shared)} of the scored samples "
                f"(e.g. {shared[0]}); tune on samples that are not scored (--tune-data DIR)"
            )
        tuning = {"tuned": bool(record), "params_file": str(params_file), **(record or {})}
        return _with_tuning(SGBMMatcher(params), tuning)
    if tune_data is not None:
        tune_root = Path(tune_data)
        tune_split = "val" if has_split(tune_root, "val") else ""  # its val split, else the whole folder
        refs = find_pairs(tune_root, tune_split, skip_bad=skip_bad).pairs
        shared = _overlap([str(Path(r.path).resolve()) for r in refs if r.path is not None], scored)
        if shared:
            raise TuningError(
                f"--tune-data {tune_root}: {len(shared)} of its {len(refs)} samples are scored too (e.g. {shared[0]}); "
                "allowed: a folder whose samples are not in the scored split"
            )
        record = _tuning_record(tune_root, tune_split, refs)
        return _with_tuning(SGBMMatcher(_tune_and_store(refs, record, target)), {"tuned": True, **record})
    val_dir = split_dir(data, "val")
    if val_dir == data or val_dir == split_dir(data, split):
        reason = f"{data} has no 'val' split" if val_dir == data else f"the scored split '{split}' is the tuning split"
        log.warning(
            "%s: SGBM is not tuned and uses its documented defaults (SGBMParams); give --tune-data DIR "
            "(samples that are not scored) or --sgbm-params FILE to tune",
            reason,
        )
        return _with_tuning(SGBMMatcher(SGBMParams()), {"tuned": False, "reason": reason, "samples": []})
    refs = find_pairs(data, "val", fmt, skip_bad=skip_bad).pairs
    shared = _overlap([str(Path(r.path).resolve()) for r in refs if r.path is not None], scored)
    if shared:  # the scored "split" fell back to the whole folder, val included
        reason = f"the scored samples include the val split of {data}"
        log.warning("%s: SGBM is not tuned and uses its documented defaults (SGBMParams)", reason)
        return _with_tuning(SGBMMatcher(SGBMParams()), {"tuned": False, "reason": reason, "samples": []})
    record = _tuning_record(data, "val", refs)
    for stored in (data / "sgbm_params.json", Path(out) / "sgbm_params.json"):
        if stored.is_file() and _stored_matches(stored, record):
            log.info("SGBM parameters from %s (tuned on the same %d val samples)", stored, len(refs))
            return _with_tuning(SGBMMatcher(load_params(stored)), {"tuned": True, "params_file": str(stored), **record})
    return _with_tuning(SGBMMatcher(_tune_and_store(refs, record, target)), {"tuned": True, **record})


def _with_tuning(matcher: SGBMMatcher, tuning: dict) -> SGBMMatcher:
    matcher.config["tuning"] = tuning
    return matcher


def _grid_size() -> int:
    return int(np.prod([len(v) for v in DEFAULT_GRID.values()]))


__all__ = [
    "DEFAULT_GRID",
    "SGBMMatcher",
    "SGBMParams",
    "load_params",
    "save_params",
    "search_window",
    "sgbm_for_split",
    "tune_sgbm",
    "tuning_record",
]
