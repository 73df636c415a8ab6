"""How varied a dataset is: disparity range, relief beyond a plane, vessel contrast, render time per pair.

For each sample (``vein-factory stats DATASET``, :mod:`render.cli.dataset`):

- disparity range: min and max of the finite left labels (``disp0``), px;
- relief: the spread of the labels around their least-squares plane ``d = a col + b row + c`` (fitted to the
  labels visible in both views), as the RMS and the 1st-99th percentile span of the residual, px; this is what a
  constant or planar disparity map cannot get right;
- vessel contrast: per vessel (id in ``vessel0``, at least ``MIN_VESSEL_PX`` pixels), the Weber contrast
  ``1 - mean(vessel pixels) / mean(ring)`` of the left image, the ring being the pixels within ``RING_PX`` of the
  vessel that belong to no vessel; a vessel counts as visible at a contrast of ``VISIBLE_CONTRAST`` or more
  (our threshold, for a summary figure; the contrasts themselves are printed too);
- time: the sample's ``meta.json`` total, s per pair.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.ndimage import binary_dilation

from phantom.common.config import DatasetError
from render.formats import load_sample
from render.formats.manifest import check_dataset_folder, read_manifest, sample_folder

MIN_VESSEL_PX = 30
RING_PX = 4
VISIBLE_CONTRAST = 0.05


@dataclass
class SampleStats:
    """The figures of one sample (px, s; contrasts are fractions)."""

    name: str
    disparity_min_px: float
    disparity_max_px: float
    relief_rms_px: float
    relief_span_px: float
    contrasts: list[float]
    seconds: float

    @property
    def visible(self) -> int:
        """Vessels at or above :data:`VISIBLE_CONTRAST`."""
        return sum(c >= VISIBLE_CONTRAST for c in self.contrasts)


def plane_residual(disp: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Residual of the least-squares plane ``a col + b row + c`` through ``disp[valid]``, (n,) px."""
    rows, cols = np.nonzero(valid)
    design = np.column_stack([cols, rows, np.ones(len(rows))]).astype(np.float64)
    values = disp[rows, cols].astype(np.float64)
    coef, *_ = np.linalg.lstsq(design, values, rcond=None)
    return values - design @ coef


def vessel_contrasts(image: np.ndarray, ids: np.ndarray) -> list[float]:
    """Weber contrast of each vessel against the vessel-free ring around it (see the module docstring)."""
    out = []
    any_vessel = ids > 0
    for vessel in np.unique(ids[any_vessel]):
        mask = ids == vessel
        if mask.sum() < MIN_VESSEL_PX:
            continue
        ring = binary_dilation(mask, iterations=RING_PX) & ~any_vessel
        if ring.sum() == 0:
            continue
        out.append(float(1.0 - image[mask].mean() / max(float(image[ring].mean()), 1e-12)))
    return out


def sample_stats(folder: str | Path) -> SampleStats:
    """The figures of one sample folder."""
    sample = load_sample(folder)
    disp = sample.disp0
    finite = np.isfinite(disp)
    valid = finite & (sample.mask0nocc == 255) if sample.mask0nocc is not None else finite
    residual = plane_residual(disp, valid)
    low, high = np.percentile(residual, [1.0, 99.0])
    return SampleStats(
        name=Path(folder).name,
        disparity_min_px=float(disp[finite].min()),
        disparity_max_px=float(disp[finite].max()),
        relief_rms_px=float(np.sqrt(np.mean(residual**2))),
        relief_span_px=float(high - low),
        contrasts=vessel_contrasts(sample.im0, sample.vessel0),
        seconds=float(sample.meta.get("timings_s", {}).get("total", float("nan"))),
    )


def dataset_stats(root: str | Path) -> list[SampleStats]:
    """The figures of every finished sample of a dataset (manifest order).

    Raises:
        DatasetError: a folder that is not a dataset, or whose manifest cannot be read (one line, as ``validate``);
            a dataset without a finished sample (as ``preview``), or one whose finished sample folder is gone.
    """
    root = check_dataset_folder(root)
    manifest = read_manifest(root / "manifest.json")
    done = [e for e in manifest["samples"] if e.get("status") == "done"]
    if not done:
        raise DatasetError(
            f"{root}: no finished sample to report on, of {len(manifest['samples'])} planned (run the same "
            "vein-factory dataset command again to finish the dataset)"
        )
    return [sample_stats(sample_folder(root, e)) for e in done]


def report(stats: list[SampleStats]) -> str:
    """A table, one line per sample, and the summary line (``stats`` not empty: :func:`dataset_stats` refuses a
    dataset without a finished sample)."""
    lines = ["sample  disparity px     relief rms / p1-p99 px  vessels visible  contrasts                 s/pair"]
    for s in stats:
        contrasts = " ".join(f"{c:.3f}" for c in s.contrasts)
        lines.append(
            f"{s.name:6s}  {s.disparity_min_px:6.2f} .. {s.disparity_max_px:6.2f}  {s.relief_rms_px:6.2f} / "
            f"{s.relief_span_px:6.2f}         {s.visible:2d} / {len(s.contrasts):2d}        {contrasts:24s}  "
            f"{s.seconds:6.1f}"
        )
    total = sum(len(s.contrasts) for s in stats)
    visible = sum(s.visible for s in stats)
    lo = min(s.disparity_min_px for s in stats)
    hi = max(s.disparity_max_px for s in stats)
    rms, span = np.mean([s.relief_rms_px for s in stats]), np.mean([s.relief_span_px for s in stats])
    lines.append(
        f"all {len(stats)} samples: disparity {lo:.2f} .. {hi:.2f} px, relief rms {rms:.2f} px (p1-p99 span "
        f"{span:.2f} px) on average, {visible} / {total} vessels visible (Weber contrast >= {VISIBLE_CONTRAST}), "
        f"{np.mean([s.seconds for s in stats]):.1f} s per pair"
    )
    return "\n".join(lines)
