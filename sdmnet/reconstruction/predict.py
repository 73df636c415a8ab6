"""``sdmnet predict``: disparity, depth and 3D points of a stereo pair (or a folder of pairs), and the veins' points.

For each pair the output folder gets ``disp0.pfm`` (left-view disparity, px), ``disp0.png`` (colour),
``depth0.pfm`` (Z in mm, ``Z = focal_px * baseline_mm / (d + doffs)``, inf where ``d + doffs <= 0``),
``points.ply`` (X, Y, Z in mm in the left camera's OpenCV frame, with the image intensity), ``vessels.ply`` (the
same, only on vessel pixels), ``vessel_mask.png`` (the mask used) and ``predict.json`` (method, calib, how the
mask was made, the search window and the share of predictions at its edges). More than 5 % of the pixels
within 1 px of the window's edges is logged as a warning: the scene is probably outside the rig's working range.

A method with uncertainty maps (``predict_uncertain``: an SDMNet checkpoint's ``spread_lr``, ``spread`` and
``entropy``, SGBM's ``cost`` and ``checks``) also writes each map, ``unc0_MEASURE.pfm`` (larger = less sure) and
``unc0_MEASURE.png`` (colour, 0 to its 99th percentile). For its first interval measure (a spread in px: SDMNet's
``spread_lr``) and a pair with a calib, ``depth0_lo.pfm`` and ``depth0_hi.pfm`` hold the 95 % depth interval
``[Z(d + h), Z(d - h)]`` in mm, ``h = s * spread`` (inf: unbounded; :mod:`sdmnet.reconstruction.intervals`), and both
PLY files carry it as the float vertex properties ``z_lo`` and ``z_hi`` (``vessels.ply`` with the vessel pixels'
scale where the calibration has one). The scale ``s`` is the 95 % one of
``--calibration FILE`` (a ``calibration.json`` of ``sdmnet eval``/``compare``), else the Gaussian 1.96;
``predict.json``'s ``interval`` says which.

``--input DIR`` predicts every pair of a folder in any layout of :mod:`sdmnet.data.pairs` (ours, ``left/`` +
``right/``, KITTI, KITTI raw, Middlebury), and ``--left DIR --right DIR`` two folders matched by file name: one
output folder per pair, ``OUT/NAME``. A pair without a calibration (no ``calib.txt`` in its layout and no
``--calib``) gets the disparity and the vessel mask only: depth and points need the focal length and baseline.

The vessel mask is given (``--vessel-mask``, or a sample folder's ``vessel0.png``) or segmented from the left
NIR image, where veins are dark ridges: the Sato tubeness filter (``skimage.filters.sato``, ``black_ridges=True``,
sigmas 1-3 px) of the image, thresholded by Otsu's method (``skimage.filters.threshold_otsu``) on the response,
with 4-connected parts under 30 px removed (as ``skimage.morphology.remove_small_objects`` does).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

import numpy as np

from phantom.common.files import atomic_path, atomic_write_json
from render.formats import Calib, FormatError, read_calib, read_png, write_pfm, write_png
from sdmnet.data.readers import check_calib_size, read_views
from sdmnet.evaluation.figures import colorize_disparity, colorize_error, write_rgb
from sdmnet.evaluation.methods import EvalError
from sdmnet.evaluation.uncertainty import interval_measures
from sdmnet.reconstruction.intervals import depth_interval, method_scale, scale_for
from sdmnet.reconstruction.jobs import read_job_calib, readable_jobs
from sdmnet.window import warn_at_edges, window_of

log = logging.getLogger(__name__)

SEGMENT_SIGMAS_PX = (1.0, 2.0, 3.0)
SEGMENT_MIN_SIZE_PX = 30
SEGMENTATION = (
    "skimage.filters.sato(left, sigmas=(1, 2, 3), black_ridges=True) > skimage.filters.threshold_otsu(response), "
    "then connected parts (4-connected) under 30 px removed"
)


# ------------------------------------------------------------------------------------------ geometry
def depth_from_disparity(disp: np.ndarray, calib: Calib) -> np.ndarray:
    """(H, W) Z in mm, ``focal_px * baseline_mm / (d + doffs)``; inf where not finite or ``d + doffs <= 0``."""
    return calib.depth_from_disparity(disp).astype(np.float32)


def points_from_disparity(disp: np.ndarray, calib: Calib, mask: np.ndarray | None = None) -> tuple:
    """Back-project a left-view disparity map into the left camera's frame.

    ``Z = f b / (d + doffs)``, ``X = (u - cx) Z / fx``, ``Y = (v - cy) Z / fy`` with pixel (u, v) centred at
    integer coordinates and (fx, fy, cx, cy) from ``cam0``.

    Args:
        disp: (H, W) disparity in px.
        calib: the pair's calibration.
        mask: (H, W) bool pixels to keep (default all); pixels without a finite depth are always dropped.

    Returns:
        (n, 3) float64 points in mm and (n, 2) int (row, col) of the pixels they came from.
    """
    depth = calib.depth_from_disparity(disp)
    keep = np.isfinite(depth) if mask is None else (np.isfinite(depth) & np.asarray(mask, dtype=bool))
    rows, cols = np.nonzero(keep)
    z = depth[rows, cols]
    k = calib.cam0
    x = (cols - k[0, 2]) * z / k[0, 0]
    y = (rows - k[1, 2]) * z / k[1, 1]
    return np.stack([x, y, z], axis=1), np.stack([rows, cols], axis=1)


def write_ply(
    path: str | Path, points: np.ndarray, intensity: np.ndarray, extra: dict[str, np.ndarray] | None = None
) -> Path:
    """Write a binary little-endian PLY point cloud: float32 x, y, z (mm), uchar intensity (0-255), then each
    ``extra`` property as a float32 (e.g. ``z_lo``, ``z_hi``: the depth interval in mm, inf = unbounded).

    Args:
        path: output file (written atomically).
        points: (n, 3) float mm.
        intensity: (n,) float in [0, 1].
        extra: ``{name: (n,) float}`` more vertex properties, in order.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    value = np.clip(np.rint(np.asarray(intensity, dtype=np.float64).ravel() * 255.0), 0, 255).astype(np.uint8)
    extra = {name: np.asarray(v, dtype=np.float64).ravel() for name, v in (extra or {}).items()}
    for name, v in {"intensities": value, **extra}.items():
        if v.shape[0] != points.shape[0]:
            raise ValueError(f"{points.shape[0]} points but {v.shape[0]} {name}")
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "u1"), *((name, "<f4") for name in extra)]
    body = np.empty(points.shape[0], dtype=np.dtype(fields))
    body["x"], body["y"], body["z"], body["intensity"] = points[:, 0], points[:, 1], points[:, 2], value
    for name, v in extra.items():
        body[name] = v
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment veinstereo: mm, left camera OpenCV frame\n"
        f"element vertex {points.shape[0]}\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar intensity\n" + "".join(f"property float {name}\n" for name in extra) + "end_header\n"
    ).encode("ascii")
    with atomic_path(path) as tmp:
        tmp.write_bytes(header + body.tobytes())
    return Path(path)


def segment_vessels(image: np.ndarray) -> np.ndarray:
    """Vessel mask of an NIR image (veins dark): Sato tubeness + Otsu threshold (see the module docstring).

    Args:
        image: (H, W) float in [0, 1].

    Returns:
        (H, W) bool mask.
    """
    from scipy.ndimage import label
    from skimage.filters import sato, threshold_otsu

    response = sato(np.asarray(image, dtype=np.float64), sigmas=SEGMENT_SIGMAS_PX, black_ridges=True)
    if not np.isfinite(response).all() or np.ptp(response) <= 0:
        return np.zeros(image.shape, dtype=bool)
    mask = response > threshold_otsu(response)
    # remove_small_objects, written out so it reads the same across scikit-image versions (4-connected parts).
    parts, _ = label(mask)
    sizes = np.bincount(parts.ravel())
    keep = sizes >= SEGMENT_MIN_SIZE_PX
    keep[0] = False
    return keep[parts]


# ---------------------------------------------------------------------------------------------- pairs
def read_pair(left: str | Path, right: str | Path, calib: str | Path) -> tuple[np.ndarray, np.ndarray, Calib]:
    """Grey images in [0, 1] and the calib of one pair; sizes are checked against each other and the calib."""
    left_im, right_im = read_views(Path(left), Path(right), f"{left} / {right}")
    cal = read_calib(calib)
    check_calib_size(cal, left_im.shape, calib)
    return left_im, right_im, cal


def predict_pair(
    method: Callable,
    left: np.ndarray,
    right: np.ndarray,
    calib: Calib | None,
    out: str | Path,
    vessel_mask: np.ndarray | None = None,
    interval: dict | None = None,
) -> dict:
    """Predict one pair and write every output file of the module docstring into ``out``.

    Args:
        method: a callable ``(left, right, calib) -> (H, W) disparity``
            (see :func:`sdmnet.evaluation.methods.load_method`), maybe with ``predict_uncertain``.
        left, right: (H, W) float images in [0, 1].
        calib: the pair's calibration, or None (then no depth and no points are written).
        out: output folder.
        vessel_mask: (H, W) mask of vessel pixels (nonzero), or None to segment it from ``left``.
        interval: the scale record of the depth interval (:func:`sdmnet.reconstruction.intervals.method_scale`);
            None: the Gaussian one for a method with an interval measure.

    Returns:
        The content of ``predict.json``.
    """
    out = Path(out)
    disp, maps = predicted_maps(method, left, right, calib)
    if interval is None:
        interval = method_scale(method)
    if interval is not None and interval["measure"] not in maps:
        raise EvalError(f"{getattr(method, 'name', 'method')} gave no {interval['measure']!r} map")
    window = window_of(getattr(method, "config", None))
    edge = warn_at_edges(disp, window, str(out))
    if vessel_mask is None:
        mask, source = segment_vessels(left), SEGMENTATION
    else:
        mask, source = np.asarray(vessel_mask) > 0, "given"
        if mask.shape != left.shape:
            raise FormatError(f"vessel mask {mask.shape[::-1]} and image {left.shape[::-1]} differ in size")
    # Colour scale: the calib's label range where it has one (Middlebury vmin/vmax), else the prediction's.
    finite = disp[np.isfinite(disp)]
    if calib is not None and calib.vmax > calib.vmin:
        lo, hi = calib.vmin, calib.vmax
    else:
        lo, hi = np.percentile(finite, [1, 99]) if finite.size else (0.0, 1.0)
    write_pfm(out / "disp0.pfm", disp)
    write_rgb(out / "disp0.png", colorize_disparity(disp, float(lo), float(max(hi, lo + 1.0))))
    write_png(out / "vessel_mask.png", (mask * 255).astype(np.uint8))
    files = ["disp0.pfm", "disp0.png", "vessel_mask.png", *write_maps(out, maps)]
    doc = {
        "method": getattr(method, "name", "method"),
        "method_config": getattr(method, "config", {}),
        "calib": None,
        "vessel_mask": source,
        "window": None if window is None else {"lo_px": window[0], "hi_px": window[1], "at_edge_pct": 100.0 * edge},
        "files": files,
    }
    if maps:
        definitions = dict(getattr(method, "uncertainty_measures", {}) or {})
        doc["uncertainty"] = {
            "measures": {name: definitions.get(name, "") for name in maps},
            "interval_measures": [m for m in interval_measures(method) if m in maps],
            "files": [f"unc0_{name}.{ext}" for name in maps for ext in ("pfm", "png")],
        }
    if calib is None:
        atomic_write_json(out / "predict.json", doc)
        return doc
    write_pfm(out / "depth0.pfm", depth_from_disparity(disp, calib))
    bounds = {}  # vessels or not -> (z_lo, z_hi)
    if interval is not None:
        for vessels in (False, True):
            bounds[vessels] = depth_interval(disp, maps[interval["measure"]], scale_for(interval, vessels), calib)
        write_pfm(out / "depth0_lo.pfm", bounds[False][0].astype(np.float32))
        write_pfm(out / "depth0_hi.pfm", bounds[False][1].astype(np.float32))
        doc["interval"] = {**interval, "files": ["depth0_lo.pfm", "depth0_hi.pfm"], "ply_properties": ["z_lo", "z_hi"]}

    def cloud(name: str, vessel: np.ndarray | None) -> np.ndarray:
        points, pixels = points_from_disparity(disp, calib, vessel)
        r, c = pixels[:, 0], pixels[:, 1]
        z = bounds.get(vessel is not None)
        write_ply(out / name, points, left[r, c], None if z is None else {"z_lo": z[0][r, c], "z_hi": z[1][r, c]})
        return points

    points, vessel_points = cloud("points.ply", None), cloud("vessels.ply", mask)
    doc.update(
        calib={
            "focal_px": calib.focal_px,
            "cx_px": float(calib.cam0[0, 2]),
            "cy_px": float(calib.cam0[1, 2]),
            "baseline_mm": calib.baseline_mm,
            "doffs": calib.doffs,
            "ndisp": calib.ndisp,
        },
        points=int(points.shape[0]),
        vessel_points=int(vessel_points.shape[0]),
        depth_mm_range=[float(points[:, 2].min()), float(points[:, 2].max())] if points.size else None,
        files=[*files, "depth0.pfm", *doc.get("interval", {}).get("files", []), "points.ply", "vessels.ply"],
    )
    atomic_write_json(out / "predict.json", doc)
    return doc


def predicted_maps(
    method: Callable, left: np.ndarray, right: np.ndarray, calib: Calib | None
) -> tuple[np.ndarray, dict]:
    """The disparity (H, W) float32 and the uncertainty maps ``{measure: (H, W) float32}`` of a method (none for
    a method without ``predict_uncertain``); one line for a map of another size."""
    if not hasattr(method, "predict_uncertain"):
        return np.asarray(method(left, right, calib), dtype=np.float32), {}
    disp, maps = method.predict_uncertain(left, right, calib)
    maps = {str(name): np.asarray(m, dtype=np.float32) for name, m in maps.items()}
    for name, m in maps.items():
        if m.shape != left.shape:
            where = getattr(method, "name", "method")
            raise EvalError(f"{where} returned an uncertainty map {name!r} of shape {m.shape} for {left.shape}")
    return np.asarray(disp, dtype=np.float32), maps


def write_maps(out: Path, maps: dict[str, np.ndarray]) -> list[str]:
    """``unc0_MEASURE.pfm`` and a colour ``unc0_MEASURE.png`` (0 to the 99th percentile) of each map."""
    files = []
    for name, m in maps.items():
        finite = m[np.isfinite(m)]
        top = float(np.percentile(finite, 99)) if finite.size else 1.0
        write_pfm(out / f"unc0_{name}.pfm", m)
        write_rgb(out / f"unc0_{name}.png", colorize_error(m, top if top > 0 else 1.0))
        files += [f"unc0_{name}.pfm", f"unc0_{name}.png"]
    return files


def predict_all(
    method: Callable,
    jobs: list,
    vessel_mask: str | Path | None = None,
    calibration: str | Path | None = None,
    *,
    skip_bad: bool = False,
) -> list[Path]:
    """Run :func:`predict_pair` on each job of :func:`sdmnet.reconstruction.jobs.prediction_jobs`; returns the output
    folders.

    Args:
        method: a callable ``(left, right, calib) -> (H, W) disparity``.
        jobs: the pairs.
        vessel_mask: one vessel mask PNG for every pair (None: each pair's vessel label, else segmented).
        calibration: a ``calibration.json`` whose 95 % scale makes the depth intervals (None: Gaussian); read
            before any pair is predicted.
        skip_bad: leave out (and log) the pairs whose calib or vessel label does not read (:func:`readable_jobs`)
            instead of stopping at the first.

    Every pair's calib is read and checked (:func:`sdmnet.data.readers.read_any_calib`: values in range, size
    of the images) before the first pair is predicted, so a bad one stops the run with nothing written.
    """
    if vessel_mask and not Path(vessel_mask).is_file():  # it would silently be segmented instead
        raise EvalError(f"--vessel-mask {vessel_mask}: file not found; allowed: a PNG, nonzero = vessel")
    interval = method_scale(method, calibration)
    if skip_bad:
        jobs = readable_jobs(jobs, vessel_mask)
    calibs = [read_job_calib(ref, calib_path) for ref, calib_path, _ in jobs]
    written = []
    for (ref, calib_path, target), calib in zip(jobs, calibs, strict=True):
        left, right = ref.load_images()
        check_calib_size(calib, left.shape, calib_path)
        label = ref.folder / "vessel0.png" if ref.folder is not None else None
        mask_file = Path(vessel_mask) if vessel_mask else label
        mask = read_png(mask_file) if mask_file is not None and mask_file.exists() else None
        doc = predict_pair(method, left, right, calib, target, mask, interval)
        log.info(
            "%s: %d points, %d on vessels -> %s", ref.name, doc.get("points", 0), doc.get("vessel_points", 0), target
        )
        written.append(target)
    return written


__all__ = [
    "SEGMENTATION",
    "check_calib_size",
    "depth_from_disparity",
    "points_from_disparity",
    "predict_all",
    "predict_pair",
    "read_pair",
    "segment_vessels",
    "write_ply",
]
