"""The optics benchmark's report: one case's result, its table lines, the plate and MC lines, JSON and figure.

Every preset's measures are set against the converged reference's with the bench's targets (contrast within
0.01 absolute, FWHM within 10 %); the figure draws contrast and FWHM against depth per scene and plate value.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from phantom.common.config import resolve_preset
from render.optics.contrast import VesselMeasure
from render.optics.models import mc_contrast, plate_scatter
from render.optics.phantom import OpticsCase
from render.optics.reference import REFERENCE_PARTS, REFERENCE_SETTINGS
from render.variant import set_variant

TOLERANCE_CONTRAST = 0.01  # the bench's targets: contrast within 0.01 absolute, width within 10 %
TOLERANCE_WIDTH = 0.10


@dataclass
class CaseResult:
    """The reference and every preset's measures of one case."""

    case: OpticsCase
    reference: VesselMeasure
    reference_error: VesselMeasure
    reference_spp: int
    reference_s: float
    presets: dict[str, dict[str, Any]]
    surface: dict[str, float] | None = None
    plate: tuple[float, float] | None = None  # the plate's (refractive index, thickness mm), from the scene file

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {
            "case": dataclasses.asdict(self.case),
            "reference": self.reference.as_dict(),
            "reference_standard_error": self.reference_error.as_dict(),
            "reference_spp": self.reference_spp,
            "reference_render_s": self.reference_s,
            "presets": self.presets,
            "surface_reflection": self.surface,
        }


def within_targets(reference: VesselMeasure, measured: dict[str, Any]) -> bool:
    """True if contrast is within 0.01 absolute and FWHM within 10 % of the reference's."""
    width_ok = abs(measured["fwhm_mm"] - reference.fwhm_mm) <= TOLERANCE_WIDTH * reference.fwhm_mm
    return bool(abs(measured["contrast"] - reference.contrast) <= TOLERANCE_CONTRAST and width_ok)


def format_case(result: CaseResult) -> list[str]:
    """Table lines of one case (reference first, then each preset with its differences)."""
    ref, err = result.reference, result.reference_error
    lines = [
        f"  {result.case.label:22s} reference {result.reference_spp:6d} spp "
        f"| C {ref.contrast:.4f} +- {err.contrast:.4f}"
        f" | FWHM {ref.fwhm_mm:5.2f} +- {err.fwhm_mm:.2f} mm | rise {ref.rise_px:5.2f} +- {err.rise_px:.2f} px"
        f" ({ref.rise_mm:.2f} mm) | {result.reference_s:6.1f} s"
    ]
    if result.surface is not None:
        lines[0] += (
            f" | surface reflection {100 * result.surface['share_of_background']:.1f} % of the background, "
            f"C without it {result.surface['subsurface_contrast']:.4f}"
        )
    for name, m in result.presets.items():
        flag = "ok" if within_targets(ref, m) else "MISS"
        if m.get("denoise_asked", m.get("denoise")) != m.get("denoise"):  # a fallback: say what ran
            flag += f" | denoised by {m['denoise']} ({m['denoise_asked']} asked)"
        d_width = 100.0 * (m["fwhm_mm"] - ref.fwhm_mm) / ref.fwhm_mm if ref.fwhm_mm else float("nan")
        lines.append(
            f"  {'':22s} {name:9s} {m['spp']:5d} spp | C {m['contrast']:.4f} ({m['contrast'] - ref.contrast:+.4f})"
            f" raw {m['raw']['contrast']:.4f} | FWHM {m['fwhm_mm']:5.2f} mm ({d_width:+5.1f} %) | rise "
            f"{m['rise_px']:5.2f} px | PSNR {m['psnr_db']:5.2f} dB | {m['s_per_pair']:6.1f} s/pair | {flag}"
        )
    return lines


def draw_curves(results: list[CaseResult], path: Path) -> None:
    """A PNG of contrast and FWHM against depth, one panel pair per scene, reference and every preset.

    OpenCV draws it (the project has no plotting library); the reference is white with +- 2 standard errors.
    """
    import cv2

    from render.formats import write_png

    colours = [(255, 160, 60), (60, 200, 255), (120, 255, 120), (255, 90, 200), (200, 200, 80)]
    groups: dict[str, list[CaseResult]] = {}
    for r in results:
        plate = "" if r.case.slab_roughness is None else f" alpha {r.case.slab_roughness:g}"
        groups.setdefault(r.case.scene + plate, []).append(r)
    panel_w, panel_h, margin = 360, 240, 46
    sheet = np.zeros((len(groups) * (panel_h + margin) + margin, 2 * (panel_w + margin) + margin, 3), np.uint8)
    names = list(dict.fromkeys(n for r in results for n in r.presets))

    def text(s: str, x: int, y: int, colour=(255, 255, 255)) -> None:
        cv2.putText(sheet, s, (x, y), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1, cv2.LINE_AA)

    for row, (title, cases) in enumerate(groups.items()):
        cases = sorted(cases, key=lambda r: r.case.depth_mm)
        depths = np.array([r.case.depth_mm for r in cases])
        for col, (key, unit) in enumerate((("contrast", "contrast"), ("fwhm_mm", "FWHM, mm"))):
            top, left = margin + row * (panel_h + margin), margin + col * (panel_w + margin)
            ref = np.array([getattr(r.reference, key) for r in cases])
            err = np.array([getattr(r.reference_error, key) for r in cases])
            series = {n: np.array([r.presets.get(n, {}).get(key, np.nan) for r in cases]) for n in names}
            values = np.concatenate([ref - 2 * err, ref + 2 * err, *series.values()])
            lo, hi = 0.0, float(np.nanmax(values)) * 1.1 if np.isfinite(values).any() else 1.0
            d_lo, d_hi = 0.0, float(depths.max()) * 1.1 + 1e-9

            def xy(d: float, v: float, top=top, left=left, lo=lo, hi=hi, d_lo=d_lo, d_hi=d_hi) -> tuple[int, int]:
                return (
                    int(left + (d - d_lo) / (d_hi - d_lo) * panel_w),
                    int(top + panel_h - (v - lo) / max(hi - lo, 1e-12) * panel_h),
                )

            cv2.rectangle(sheet, (left, top), (left + panel_w, top + panel_h), (90, 90, 90), 1)
            text(f"{title}: {unit} vs depth (mm)", left, top - 8)
            text(f"{hi:.3g}", left - 40, top + 10)
            text("0", left - 14, top + panel_h)
            for d in depths:
                text(f"{d:g}", xy(d, lo)[0] - 6, top + panel_h + 14)
            points = [xy(d, v) for d, v in zip(depths, ref, strict=True)]
            for (d, v, e), p in zip(zip(depths, ref, err, strict=True), points, strict=True):
                cv2.line(sheet, xy(d, v - 2 * e), xy(d, v + 2 * e), (255, 255, 255), 1)
                cv2.circle(sheet, p, 3, (255, 255, 255), -1)
            cv2.polylines(sheet, [np.array(points, np.int32)], False, (255, 255, 255), 1, cv2.LINE_AA)
            for k, (name, vals) in enumerate(series.items()):
                colour = colours[k % len(colours)]
                pts = [xy(d, v) for d, v in zip(depths, vals, strict=True) if np.isfinite(v)]
                if len(pts) > 1:
                    cv2.polylines(sheet, [np.array(pts, np.int32)], False, colour, 1, cv2.LINE_AA)
                for p in pts:
                    cv2.drawMarker(sheet, p, colour, cv2.MARKER_CROSS, 8, 1)
                text(name, left + panel_w - 80, top + 16 + 14 * (k + 1), colour)
            text("reference", left + panel_w - 80, top + 16)
    write_png(path, sheet)


def header_lines(
    rig_name: str, size: tuple[int, int] | None, variant: str, ref_spp: int, ref_rows: int, render_seeds: int = 1
) -> list[str]:
    """The two lines the benchmark opens with: the machine and the rig, then how reference and presets are read."""
    import os

    set_variant()
    import drjit as dr

    seeds = "" if render_seeds == 1 else f", mean views of {render_seeds} render seeds"
    return [
        f"bench optics: rig {rig_name}{'' if size is None else f' strip {size[0]}x{size[1]}'}, variant "
        f"{variant}, {dr.thread_count()} threads, "
        f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores",
        f"  reference: {ref_spp} spp in {REFERENCE_PARTS} passes, max_depth {REFERENCE_SETTINGS['max_depth']}, no "
        f"denoiser, {ref_rows or 'all'} central rows of the left view (+- standard error from the passes); presets: "
        f"both views, the same rows{seeds}; targets |dC| <= {TOLERANCE_CONTRAST}, "
        f"|dFWHM| <= {100 * TOLERANCE_WIDTH:.0f} %",
    ]


def mc_lines(results: list[CaseResult], photons: int) -> Iterator[str]:
    """The photon Monte Carlo beside each hand case's reference, a line as each depth is simulated."""
    from render.scene.materials import load_scene_render_config

    yield (
        f"  independent photon Monte Carlo ({photons} packets per depth; radiance along the normal, smooth "
        "Fresnel skin, same media): renderer reference vs MC under uniform diffuse light and under the ring light"
    )
    for r in (r for r in results if r.case.scene == "hand"):
        cfg = load_scene_render_config(resolve_preset("hand"))
        cells = [f"renderer C {r.reference.contrast:.4f} +- {r.reference_error.contrast:.4f}"]
        for illumination in ("diffuse", "panels"):
            c, e = mc_contrast(cfg, r.case.depth_mm, r.case.diameter_mm, photons, illumination)
            cells.append(f"MC {illumination} {c:.4f} +- {e:.4f}")
        yield f"    {r.case.label:12s} " + " | ".join(cells)


def plate_lines(results: list[CaseResult], plate_depths: list[float]) -> Iterator[str]:
    """The plate's haze and blur per roughness, beside the references' edge rise (nothing without plate cases)."""
    plates = sorted({r.case.slab_roughness for r in results if r.case.slab_roughness is not None})
    if not plates:
        return
    ior, thickness_mm = next(r.plate for r in results if r.case.slab_roughness is not None and r.plate is not None)
    yield (
        f"  plate scattering (both faces GGX, n {ior:g}, {thickness_mm:g} mm; haze = share of transmitted light "
        "> 2.5 deg):"
    )
    clear = {r.case.depth_mm: r.reference.rise_mm for r in results if r.case.slab_roughness == 0.0}
    for alpha in plates:
        scatter = plate_scatter(alpha, ior, thickness_mm, tuple(plate_depths))
        cells = []
        for r in (r for r in results if r.case.slab_roughness == alpha):
            added = ""
            if r.case.depth_mm in clear:
                extra = r.reference.rise_mm**2 - clear[r.case.depth_mm] ** 2
                added = f", {np.sqrt(max(extra, 0.0)):.2f} mm added in quadrature to the clear plate's"
            cells.append(
                f"gap {r.case.depth_mm:g} mm: edge rise {r.reference.rise_mm:.2f} mm ({r.reference.rise_px:.2f} px)"
                f"{added}, model RMS spread {scatter.spread_mm.get(r.case.depth_mm, float('nan')):.2f} mm"
            )
        yield f"    alpha {alpha:4.2f}: haze {100 * scatter.haze:5.1f} % | " + " | ".join(cells)


def write_report(
    results: list[CaseResult], out: Path, rig_name: str, size: str, variant: str | None = None
) -> tuple[Path, Path]:
    """``optics_bench.json`` (every case) and ``optics_bench.png`` (:func:`draw_curves`) in ``out``; their paths.

    The JSON says what ran: ``variant`` (the Mitsuba variant that rendered, default this process's), ``software``
    (the renderer's package versions) and, per preset, ``denoise`` (the denoiser that ran; ``denoise_asked`` is the
    preset's own).
    """
    from phantom.common.files import atomic_write_json
    from render.provenance import RENDERER_PACKAGES, installed_version

    doc = {
        "rig": rig_name,
        "size": size,
        "variant": variant or set_variant().variant,
        "software": {p: installed_version(p) for p in RENDERER_PACKAGES},
        "cases": [r.as_dict() for r in results],
    }
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "optics_bench.json", doc)
    draw_curves(results, out / "optics_bench.png")
    return out / "optics_bench.json", out / "optics_bench.png"
