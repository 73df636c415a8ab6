"""``vein-factory bench optics``: does a quality preset keep the 850 nm physics of a vessel?

For each case (a single straight vessel, :mod:`render.optics.phantom`) and each quality preset a full stereo pair
is rendered and timed; the vessel's profile (the median over the reference's rows, both views) gives contrast,
FWHM and edge rise (:mod:`render.optics.contrast`). The converged reference is the left view's band at many samples per
pixel without denoiser, cached on disk, rendered in passes whose spread states its own noise
(:mod:`render.optics.reference`). Preset and reference are read on the same rows: a vessel's contrast is not the
same along it (the ring light's direction changes along the rows, and the hand's skin curves; on the `cpu` rig
the 16 central rows read up to 0.02 higher than all 128), so a band of other rows would compare different
things. The band defaults to every row of the view, at 4096 spp. The lines and the figure are
:mod:`render.optics.report`'s; the command's arguments, :mod:`render.cli.optics`'s.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from phantom.common.config import ConfigError, resolve_preset
from phantom.generate import load_phantom_config
from render.optics.phantom import (
    OpticsCase,
    bench_phantom,
    check_coverage,
    combine,
    measure_view,
    scene_for_case,
    strip_rig,
)
from render.optics.reference import (
    REFERENCE_SETTINGS,
    cache_key,
    measure_reference,
    reference_crop,
    render_reference,
    surface_reflection,
)
from render.optics.report import CaseResult, format_case
from render.rig import RigConfig

BENCH_VERSION = 1  # in the reference cache key, beside the digest of the render code (reference_cache_key)
TINY_SIZE = (64, 8)


def time_call(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> tuple[Any, float]:
    """(fn(*args, **kwargs), seconds)."""
    start = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - start


def psnr_db(reference: np.ndarray, image: np.ndarray) -> float:
    """PSNR of ``image`` against ``reference`` with the reference's maximum as peak, dB."""
    mse = float(np.mean((np.asarray(image, np.float64) - reference) ** 2))
    return 10.0 * float(np.log10(float(reference.max()) ** 2 / mse)) if mse > 0 else float("inf")


def run_case(
    scene_path: Path,
    case: OpticsCase,
    rig: RigConfig,
    qualities: list,
    *,
    ref_spp: int,
    ref_rows: int,
    seed: int,
    cache_dir: Path | None,
    views_dir: Path | None = None,
    render_seeds: int = 1,
) -> CaseResult:
    """Render the reference and every preset's pair of one case and measure them (views kept in ``views_dir``).

    With ``render_seeds`` > 1 each preset renders that many pairs (seeds ``seed .. seed + n - 1``) and is measured
    on their mean views: the preset's expected image with less noise, for a bias that one render's noise hides
    (a 3 mm hand vessel's dip is 0.035 deep, one `draft` render's column noise 0.007). ``s_per_pair`` is the mean.
    """
    from phantom.common.files import atomic_path
    from render.sample_worker import render_pair
    from render.scene.materials import load_scene_render_config

    phantom = bench_phantom(scene_path, case)
    check_coverage(rig, phantom)
    scene_cfg = scene_for_case(load_scene_render_config(scene_path), case)
    crop = reference_crop(rig, phantom, ref_rows)
    key = reference_cache_key(case, phantom, scene_cfg, rig, crop=crop, spp=ref_spp, seed=seed)
    cache_file = None if cache_dir is None else cache_dir / f"optics_reference_{key}.npz"
    band = render_reference(phantom, rig, scene_cfg, crop, ref_spp, seed, cache_file)
    reference, error = measure_reference(band, rig, phantom)
    surface = None
    if phantom.tissue is not None:
        surface = surface_reflection(phantom, rig, scene_cfg, band, seed, cache_dir, key)
    col0, row0, width, height = band.crop
    presets: dict[str, dict[str, Any]] = {}
    for quality in qualities:
        # a 2-spp pair first: compiles (or loads) the kernels, so the timed pair pays rendering only
        render_pair(phantom, rig, scene_cfg, dataclasses.replace(quality, spp=2), seed)
        timed = [time_call(render_pair, phantom, rig, scene_cfg, quality, seed + k) for k in range(render_seeds)]
        pair = timed[0][0]
        seconds = float(np.mean([t for _, t in timed]))
        mean_views = np.mean([np.stack(p.views) for p, _ in timed], axis=0)
        mean_raw = np.mean([np.stack(p.raw) for p, _ in timed], axis=0)
        rows = (row0, height)  # the reference's rows (module docstring)
        views = [measure_view(mean_views[v], rig, v, phantom, rows) for v in (0, 1)]
        raw = [measure_view(mean_raw[v], rig, v, phantom, rows) for v in (0, 1)]
        measured = combine(views)
        if views_dir is not None:
            views_dir.mkdir(parents=True, exist_ok=True)
            name = f"{case.scene}_{case.depth_mm:g}mm_{case.slab_roughness}_{quality.name}.npz"
            with atomic_path(views_dir / name) as tmp, tmp.open("wb") as handle:
                np.savez_compressed(handle, views=mean_views, raw=mean_raw)
        presets[quality.name] = {
            **measured.as_dict(),
            "raw": combine(raw).as_dict(),
            "view_spread_contrast": 0.5 * abs(views[0].contrast - views[1].contrast),
            "psnr_db": psnr_db(band.image, pair.views[0][row0 : row0 + height, col0 : col0 + width]),
            "s_per_pair": seconds,
            "spp": quality.spp,
            "render_seeds": render_seeds,
            "denoise": pair.denoiser,  # what ran: nlmeans where OIDN was asked and pyoidn cannot run
            "denoise_asked": quality.denoise,
            "keep_lowpass_px": quality.keep_lowpass_px,
        }
    plate = None if phantom.slab is None else (phantom.slab.ior, phantom.slab.thickness_mm)
    return CaseResult(case, reference, error, band.spp, band.seconds, presets, surface, plate)


def reference_cache_key(
    case: OpticsCase,
    phantom: Any,
    scene_cfg: Any,
    rig: RigConfig,
    *,
    crop: tuple[int, int, int, int],
    spp: int,
    seed: int,
    variant: str | None = None,
) -> str:
    """The digest that names a case's cached reference (and its surface-reflection render).

    Its settings, and the Mitsuba variant (default: the one this process renders with), package versions and
    render code of :func:`render.provenance.reference_identity`: a changed renderer names another file, so the
    stale reference is rendered again rather than read.
    """
    from render.provenance import reference_identity
    from render.variant import set_variant

    code = ("render.optics.reference", "render.optics.phantom")  # the reference's rendering and its phantom
    identity = reference_identity(variant or set_variant().variant, *code)
    extra = {"crop": crop, "spp": spp, "seed": seed, "settings": REFERENCE_SETTINGS, "version": BENCH_VERSION}
    return cache_key(case, phantom, scene_cfg, rig, {**extra, **identity})


def parse_size(text: str) -> tuple[int, int] | None:
    """``full`` -> None (the rig as is), ``tiny`` -> 64 x 8, ``WxH`` -> a strip of that size."""
    if text == "full":
        return None
    if text == "tiny":
        return TINY_SIZE
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--size {text!r} must be full, tiny or WxH (e.g. 96x16)") from None
    if not (16 <= w <= 4096 and 1 <= h <= 4096):
        raise ConfigError(f"--size {text!r}: width must be 16-4096 px and height 1-4096 px")
    return w, h


def bench_cases(
    scenes: list[str], depths: list[float], plate_depths: list[float], roughness: list[float]
) -> list[tuple[Path, OpticsCase]]:
    """The cases of the benchmark: (scene path, case) per hand depth and per plate depth x plate roughness."""
    out = []
    for name in scenes:
        path = resolve_preset(name)
        config = load_phantom_config(path)
        if config.scene == "hand":
            out += [(path, OpticsCase("hand", d, 3.5)) for d in depths]
        else:
            diameter = config.vessels.diameter_mm
            out += [(path, OpticsCase("acrylic", d, diameter, float(a))) for a in roughness for d in plate_depths]
    return out


def run_optics_bench(
    scenes: list[str],
    rig_name: str,
    quality_names: list[str],
    *,
    depths: list[float],
    plate_depths: list[float],
    roughness: list[float],
    size: tuple[int, int] | None,
    ref_spp: int,
    ref_rows: int,
    seed: int,
    cache_dir: Path | None,
    all_plates: bool = False,
    views_dir: Path | None = None,
    render_seeds: int = 1,
    echo: Callable[[str], object] = print,
) -> list[CaseResult]:
    """Every case of the benchmark, printed as it finishes (see the module docstring).

    The presets run on every hand case and on the plate cases at the scene's own ``slab_roughness`` (all plate
    values with ``all_plates``); the other plate values get only the reference, for the blur they cause.
    """
    from render.rig import load_rig
    from render.scene.materials import load_scene_render_config
    from render.scene.quality import load_quality

    for value in [*depths, *plate_depths]:
        if not 0.0 < value <= 10.0:
            raise ConfigError(f"bench optics: depth {value} mm is out of range; allowed: (0, 10] mm")
    for value in roughness:
        if not 0.0 <= value <= 1.0:
            raise ConfigError(f"bench optics: --plate-roughness {value} is out of range; allowed: [0, 1]")
    rig = load_rig(rig_name)
    if size is not None:
        rig = strip_rig(rig, *size)
    qualities = [load_quality(name) for name in quality_names]
    results = []
    for scene_path, case in bench_cases(scenes, depths, plate_depths, roughness):
        # the presets run on the scene's own plate; other plate values only get the reference (for the blur)
        own_plate = load_scene_render_config(scene_path).materials.slab_roughness
        measured = qualities if case.slab_roughness in (None, own_plate) or all_plates else []
        result = run_case(
            scene_path,
            case,
            rig,
            measured,
            ref_spp=ref_spp,
            ref_rows=ref_rows,
            seed=seed,
            cache_dir=cache_dir,
            views_dir=views_dir,
            render_seeds=render_seeds,
        )
        for line in format_case(result):
            echo(line)
        results.append(result)
    return results


def default_plate_roughness(scenes: list[str]) -> list[float]:
    """The plate sweep when none is asked for: 0 and each plate scene's ``slab_roughness`` and range ends."""
    from render.scene.materials import load_scene_render_config

    plate_scenes = [n for n in scenes if load_phantom_config(resolve_preset(n)).scene == "acrylic"]
    values = {0.0}
    for name in plate_scenes:
        materials = load_scene_render_config(resolve_preset(name)).materials
        values |= {*materials.slab_roughness_range, materials.slab_roughness}
    return sorted(values)
