"""Check a dataset folder: files, checksums, label ranges, left-right consistency and calib fields.

:func:`validate_dataset` re-reads every sample the manifest lists and collects one message per problem (a
missing file, a checksum that differs, a corrupted PFM or PNG, a disparity outside [0, ndisp), depth that
disagrees with disparity and calib, a mask value Middlebury does not define, labels that are not left-right
consistent, calib fields that do not describe a rectified pair, a sample whose ``meta.json`` records another
renderer than the manifest: variant, denoiser that ran, package versions, :mod:`render.dataset.renderer`).
``vein-factory validate DIR`` prints them and a summary, and exits non-zero if there was any.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from phantom.common.config import DatasetError
from render.dataset.renderer import renderer_problems
from render.formats import (
    SAMPLE_CHECKSUMS,
    SAMPLE_IMAGES,
    SAMPLE_LABELS,
    Calib,
    FormatError,
    read_calib,
    read_manifest,
    read_pfm,
    read_png,
    read_sample_checksums,
    sha256_file,
)
from render.formats.manifest import check_dataset_folder, verify_files
from render.formats.sample import MASK_VALUES

REQUIRED_FILES = (*SAMPLE_IMAGES, *SAMPLE_LABELS, "calib.txt", "meta.json", "phantom.json")


@dataclass
class ValidationReport:
    """Problems found (one line each) and summary figures of the samples that could be read."""

    root: Path
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # facts that are not problems (a rebuilt manifest)
    samples: dict[str, int] = field(default_factory=dict)
    disparity_range: tuple[float, float] | None = None
    vessel_fraction: float | None = None
    nocc_fraction: float | None = None

    @property
    def ok(self) -> bool:
        """True when no problem was found."""
        return not self.problems

    def summary(self) -> str:
        """A few lines for a person: sample counts, disparity range, vessel and visible pixel fractions."""
        counts = ", ".join(f"{n} {split}" for split, n in self.samples.items())
        lines = [f"{self.root}: {sum(self.samples.values())} samples ({counts})", *self.notes]
        if self.disparity_range is not None:
            lines.append(f"disparity range: {self.disparity_range[0]:.3f} .. {self.disparity_range[1]:.3f} px")
        if self.vessel_fraction is not None:
            lines.append(f"vessel pixel fraction: {100 * self.vessel_fraction:.2f} %")
        if self.nocc_fraction is not None:
            lines.append(f"pixels visible in both views: {100 * self.nocc_fraction:.2f} %")
        lines.append("OK" if self.ok else f"{len(self.problems)} problem(s)")
        return "\n".join(lines)


def lr_errors(disp_from: np.ndarray, disp_to: np.ndarray, valid: np.ndarray, sign: float) -> np.ndarray:
    """Left-right disagreement in px at the ``valid`` pixels of one view.

    The pixel (i, j) with disparity d lands at column ``i + sign * d`` of the other view (sign -1 from the left
    view, +1 from the right one). The other view's disparity is read there by linear interpolation and from its
    two neighbouring pixels; the smallest of the three differences counts, so a depth edge between the two
    neighbours is not mistaken for an inconsistency.

    Args:
        disp_from: (H, W) disparity of this view, px.
        disp_to: (H, W) disparity of the other view, px.
        valid: (H, W) bool, the pixels to check (visible in both views).
        sign: -1 for left to right, +1 for right to left.

    Returns:
        (n,) float64 absolute differences in px, one per valid pixel (inf where the other view has no label).
    """
    rows, cols = np.nonzero(valid)
    d = disp_from[rows, cols].astype(np.float64)
    target = np.clip(cols + sign * d, 0.0, disp_to.shape[1] - 1.0)
    i0 = np.floor(target).astype(int)
    i1 = np.minimum(i0 + 1, disp_to.shape[1] - 1)
    t = target - i0
    v0 = disp_to[rows, i0].astype(np.float64)
    v1 = disp_to[rows, i1].astype(np.float64)
    with np.errstate(invalid="ignore"):
        interp = (1 - t) * v0 + t * v1
        errors = np.stack([np.abs(interp - d), np.abs(v0 - d), np.abs(v1 - d)])
    errors = np.where(np.isfinite(errors), errors, np.inf)
    return errors.min(axis=0)


def check_calib(calib: Calib, shape: tuple[int, int]) -> list[str]:
    """Calib problems: size unlike the images, cameras that do not form a rectified pair, bad doffs/baseline."""
    problems = []
    if (calib.height, calib.width) != shape:
        problems.append(f"width x height {calib.width}x{calib.height} differs from the images' {shape[1]}x{shape[0]}")
    k0, k1 = calib.cam0, calib.cam1
    if not (np.isclose(k0[0, 0], k1[0, 0]) and np.isclose(k0[1, 1], k1[1, 1]) and np.isclose(k0[1, 2], k1[1, 2])):
        problems.append("cam0 and cam1 differ in focal length or cy, so the pair is not rectified")
    if not np.isclose(k1[0, 2] - k0[0, 2], calib.doffs, atol=1e-3):
        problems.append(f"doffs {calib.doffs} is not cam1 cx - cam0 cx = {k1[0, 2] - k0[0, 2]}")
    if not calib.baseline_mm > 0:
        problems.append(f"baseline {calib.baseline_mm} must be > 0 mm")
    if not calib.ndisp >= 1:
        problems.append(f"ndisp {calib.ndisp} must be >= 1")
    if k0[0, 0] <= 0:
        problems.append(f"focal length {k0[0, 0]} must be > 0 px")
    return problems


def _check_range(disp: np.ndarray, ndisp: int, name: str) -> list[str]:
    """Disparity labels must be +inf (no label) or finite inside [0, ndisp)."""
    problems = []
    if np.isnan(disp).any() or np.isneginf(disp).any():
        problems.append(f"{name}: nan or -inf values (no label must be +inf)")
    finite = disp[np.isfinite(disp)]
    if finite.size and (finite.min() < 0 or finite.max() >= ndisp):
        problems.append(f"{name}: disparity range [{finite.min():.3f}, {finite.max():.3f}] is outside [0, {ndisp})")
    return problems


def _check_depth(depth: np.ndarray, disp: np.ndarray, finite: np.ndarray, calib: Calib, name: str, rtol: float) -> list:
    """Depth must be labelled where disparity is, positive, and near ``f b / (d + doffs)``.

    Refraction through the plate makes the true depth differ from the one the apparent disparity implies
    (0.04 % for the 0.5 mm acrylic plate at 400 mm, a few % for a plate several mm thick), so only a larger
    disagreement is a problem.
    """
    problems = []
    mismatch = np.isfinite(depth) != finite
    if mismatch.any():
        problems.append(f"{name}: {mismatch.sum()} pixels have a depth but no disparity label, or the reverse")
    both = np.isfinite(depth) & finite
    if (depth[both] <= 0).any():
        problems.append(f"{name}: {(depth[both] <= 0).sum()} pixels with depth <= 0 mm")
    expected = calib.depth_from_disparity(disp[both])
    with np.errstate(divide="ignore", invalid="ignore"):
        bad = ~(np.abs(depth[both] / expected - 1.0) <= rtol)
    if bad.any():
        problems.append(
            f"{name}: {bad.sum()} pixels disagree with f*b/(disp + doffs) by more than {100 * rtol:g} % "
            "(more than refraction explains)"
        )
    return problems


def _read(path: Path, problems: list[str], name: str) -> Any:
    try:
        if path.suffix == ".pfm":
            return read_pfm(path)
        if path.suffix == ".png":
            return read_png(path)
        if path.suffix == ".json":
            return json.loads(path.read_text())
        return read_calib(path)
    except (FormatError, ValueError, OSError) as exc:
        kind = {".pfm": "corrupted PFM", ".png": "corrupted PNG", ".json": "corrupted JSON"}.get(
            path.suffix, "bad calib"
        )
        problems.append(f"{name}: {kind} ({exc})")
        return None


def check_sample(
    folder: Path, name: str, *, lr_tol_px: float = 0.1, lr_max_fraction: float = 0.01, depth_rtol: float = 0.05
) -> tuple[list[str], dict]:
    """Problems of one sample folder's contents (labels, ranges, consistency, calib) and its figures."""
    problems: list[str] = []
    data = {f: _read(folder / f, problems, f"{name}/{f}") for f in REQUIRED_FILES if (folder / f).is_file()}
    figures: dict[str, Any] = {}
    im0, calib = data.get("im0.png"), data.get("calib.txt")
    if im0 is None or calib is None:
        return problems, figures
    shape = im0.shape[:2]
    problems += [f"{name}/calib.txt: {p}" for p in check_calib(calib, shape)]
    for f, value in data.items():
        if isinstance(value, np.ndarray) and value.shape != shape:  # another size, or more than one channel
            problems.append(f"{name}/{f}: shape {value.shape}; allowed: {shape} (one channel, im0.png's size)")
            data[f] = None
    for view in (0, 1):
        disp = data.get(f"disp{view}.pfm")
        if disp is None:
            continue
        finite = np.isfinite(disp)
        problems += _check_range(disp, calib.ndisp, f"{name}/disp{view}.pfm")
        if finite.any() and view == 0:
            figures["disparity_range"] = (float(disp[finite].min()), float(disp[finite].max()))
        depth = data.get(f"depth{view}.pfm")
        if depth is not None:
            problems += _check_depth(depth, disp, finite, calib, f"{name}/depth{view}.pfm", depth_rtol)
        mask = data.get(f"mask{view}nocc.png")
        if mask is not None:
            odd = np.setdiff1d(np.unique(mask), MASK_VALUES)
            if odd.size:
                problems.append(f"{name}/mask{view}nocc.png: values {odd.tolist()} (allowed: 0, 128, 255)")
            if ((mask > 0) & ~finite).any():
                problems.append(f"{name}/mask{view}nocc.png: marks pixels without a disparity label as labelled")
            if view == 0:
                figures["nocc_fraction"] = float((mask == 255).mean())
        vessel = data.get(f"vessel{view}.png")
        if vessel is not None and view == 0:
            figures["vessel_fraction"] = float((vessel > 0).mean())
        phantom = data.get("phantom.json")
        if vessel is not None and isinstance(phantom, dict) and isinstance(phantom.get("vessels"), list):
            ids = {v.get("id") for v in phantom["vessels"] if isinstance(v, dict)} | {0}
            unknown = sorted(set(np.unique(vessel).tolist()) - ids)
            if unknown and None not in ids:
                problems.append(f"{name}/vessel{view}.png: vessel ids {unknown} are not in phantom.json")
    if (folder / "disp0_vessel.pfm").is_file():  # the hand scene's vessel-top labels
        vessel_top = _read(folder / "disp0_vessel.pfm", problems, f"{name}/disp0_vessel.pfm")
        if vessel_top is not None:
            problems += _check_range(vessel_top, calib.ndisp, f"{name}/disp0_vessel.pfm")
    d0, d1 = data.get("disp0.pfm"), data.get("disp1.pfm")
    for view, (dfrom, dto, sign) in enumerate(((d0, d1, -1.0), (d1, d0, 1.0))):
        mask = data.get(f"mask{view}nocc.png")
        if dfrom is None or dto is None or mask is None:
            continue
        errors = lr_errors(dfrom, dto, (mask == 255) & np.isfinite(dfrom), sign)
        if errors.size:
            fraction = float((errors > lr_tol_px).mean())
            if fraction > lr_max_fraction:
                problems.append(
                    f"{name}: left-right inconsistent: {100 * fraction:.1f} % of the pixels of view {view} visible "
                    f"in both views differ by more than {lr_tol_px} px (worst {errors.max():.3f} px)"
                )
    return problems, figures


def _self_verified_samples(root: Path) -> int:
    """How many sample folders under ``root`` match every checksum of their own ``checksums.json``."""
    count = 0
    for folder in sorted(p.parent for p in root.glob(f"*/*/{SAMPLE_CHECKSUMS}")):
        record = read_sample_checksums(folder)
        if record is not None and verify_files(folder, record["files"]) is None:
            count += 1
    return count


def _recovery_notes(root: Path) -> list[str]:
    """One line on a manifest that ``vein-factory dataset`` rebuilt from the sample folders (``recovery.json``)."""
    try:
        rec = json.loads((root / "recovery.json").read_text())
        return [
            f"recovered: manifest.json was rebuilt from the sample folders ({rec['reason']}): "
            f"{len(rec['kept'])} samples kept, {len(rec['rendered_again'])} rendered again"
        ]
    except FileNotFoundError:
        return []
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return [f"recovery.json: unreadable ({exc})"]


def validate_dataset(root: str | Path, **checks: float) -> ValidationReport:
    """Re-read every sample of a dataset folder and report each problem in its own line.

    Args:
        root: the dataset folder (with manifest.json).
        checks: ``lr_tol_px``, ``lr_max_fraction`` and ``depth_rtol`` of :func:`check_sample`.

    Returns:
        a :class:`ValidationReport`; ``report.ok`` is True when nothing is wrong.
    """
    root = check_dataset_folder(root)
    report = ValidationReport(root=root)
    try:
        manifest = read_manifest(root / "manifest.json")
    except DatasetError as exc:
        report.problems.append(str(exc))
        verified = _self_verified_samples(root)
        if verified:
            report.problems.append(
                f"{root}: {verified} sample folders verify against their own {SAMPLE_CHECKSUMS}; run the same "
                "`vein-factory dataset` command again to rebuild manifest.json from them (they are kept)"
            )
        return report
    report.notes += _recovery_notes(root)
    ranges, vessel, nocc = [], [], []
    for entry in manifest["samples"]:
        name = entry.get("path", f"sample {entry.get('index')}")
        if entry.get("status") != "done":
            report.problems.append(f"{name}: not finished (status {entry.get('status')!r}); run the same command again")
            continue
        folder = root / name
        report.samples[entry["split"]] = report.samples.get(entry["split"], 0) + 1
        if not folder.is_dir():
            report.problems.append(f"{name}: sample folder is missing")
            continue
        listed = entry.get("files", {})
        for f in sorted(set(REQUIRED_FILES) | set(listed)):
            if not (folder / f).is_file():
                report.problems.append(f"{name}/{f}: missing file")
            elif f in listed and sha256_file(folder / f) != listed[f]:
                report.problems.append(f"{name}/{f}: wrong checksum (differs from manifest.json)")
            elif f not in listed:
                report.problems.append(f"{name}/{f}: not listed in manifest.json")
        on_disk = {p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()}
        if SAMPLE_CHECKSUMS in on_disk:
            on_disk.discard(SAMPLE_CHECKSUMS)
            if read_sample_checksums(folder) is None:  # the files themselves are checked against the manifest
                report.problems.append(f"{name}/{SAMPLE_CHECKSUMS}: unreadable (the sample's own record)")
        for f in sorted(on_disk - set(listed) - set(REQUIRED_FILES)):
            report.problems.append(f"{name}/{f}: not listed in manifest.json")
        for f, digest in entry.get("kitti", {}).items():
            if not (root / f).is_file():
                report.problems.append(f"{f}: missing file")
            elif sha256_file(root / f) != digest:
                report.problems.append(f"{f}: wrong checksum (differs from manifest.json)")
        problems, figures = check_sample(folder, name, **checks)
        report.problems += problems
        if "disparity_range" in figures:
            ranges.append(figures["disparity_range"])
        if "vessel_fraction" in figures:
            vessel.append(figures["vessel_fraction"])
        if "nocc_fraction" in figures:
            nocc.append(figures["nocc_fraction"])
    done = [e for e in manifest["samples"] if e.get("status") == "done" and (root / e.get("path", "")).is_dir()]
    problems, notes = renderer_problems(root, manifest, done)
    report.problems += problems
    report.notes += notes
    if ranges:
        report.disparity_range = (min(r[0] for r in ranges), max(r[1] for r in ranges))
    report.vessel_fraction = float(np.mean(vessel)) if vessel else None
    report.nocc_fraction = float(np.mean(nocc)) if nocc else None
    return report


__all__ = ["REQUIRED_FILES", "ValidationReport", "check_calib", "check_sample", "lr_errors", "validate_dataset"]
