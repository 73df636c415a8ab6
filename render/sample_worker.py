"""One stereo sample end to end: phantom, Mitsuba pair, exact labels, camera model, Middlebury folder.

Reads top to bottom: resolve the presets, build the phantom, render both views (sharing one loaded scene and
its compiled kernels), denoise, compute the labels from the same meshes, apply the camera model, write every
file atomically. :func:`render_sample` is what ``vein-factory render`` and the dataset factory call.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from phantom.common.config import UserError, check_seed, is_count, resolve_preset, to_dict
from phantom.common.files import atomic_write_json, check_output_path
from phantom.common.versions import software_versions
from phantom.scene_config import PhantomConfig
from render.formats import Calib, write_sample
from render.provenance import renderer_record
from render.rig import RigConfig, load_rig
from render.scene.build import load_scene, scene_dict
from render.scene.camera_model import apply_camera
from render.scene.denoise import denoise_view, resolve_method
from render.scene.materials import SceneRenderConfig, load_scene_render_config
from render.scene.quality import QualityConfig, load_quality
from render.scene.variation import (
    VariationConfig,
    labels_tissue_ior,
    load_variation,
    search_range_check,
    vary_render_config,
)
from render.variant import set_variant, variant_versions

log = logging.getLogger("veinstereo.render")

# The packages whose versions shape a sample's files (with the Mitsuba variant's own versions).
SAMPLE_PACKAGES = ("veinstereo", "numpy", "trimesh", "opencv-python-headless", "pyoidn")


class RenderError(UserError, ValueError):
    """A sample that cannot be rendered as asked (e.g. a phantom outside the field of view), as one line."""


@dataclass
class RenderedPair:
    """Both views' radiance (float32 (H, W)), the render timings (s) and the denoiser that ran.

    ``denoiser`` is the method that denoised ``views``: the preset's, or ``nlmeans`` where the preset asked for
    OIDN and pyoidn cannot run (:func:`render.scene.denoise.resolve_method`); what ran, not what was asked.
    """

    views: list[np.ndarray]
    raw: list[np.ndarray]
    timings_s: dict[str, float] = field(default_factory=dict)
    denoiser: str = "none"


# Samples per pixel of one ``mi.render`` call (see :func:`render_grey`): a power of two no larger than any Dr.Jit
# LLVM packet (4 lanes with SSE4.2 or NEON, 8 with AVX2, 16 with AVX-512).
PASS_SPP = 4
SEED_RULE = "numpy.random.SeedSequence([seed, view, half, pass]).generate_state(1)[0]"


def pass_plan(spp: int) -> tuple[int, int]:
    """(samples per pass, passes) of ``spp`` samples per pixel: ``gcd(spp, PASS_SPP)`` samples per pass."""
    per_pass = math.gcd(int(spp), PASS_SPP)
    return per_pass, int(spp) // per_pass


def pass_record(spp: int) -> dict[str, Any]:
    """How ``spp`` samples per pixel of each half view are rendered, as ``meta.json`` records it (``render_passes``)."""
    per_pass, passes = pass_plan(spp)
    return {"spp_per_pass": per_pass, "passes_per_half": passes, "seed_rule": SEED_RULE}


def pass_seed(seed: int, view: int, half: int, k: int) -> int:
    """Mitsuba's sampler seed of pass ``k`` of one half render of one view (:data:`SEED_RULE`, 32 bits).

    A hash of the four numbers, so no two passes of any sample, view or half share a stream by construction
    (Mitsuba mixes the seed with each lane's index).
    """
    return int(np.random.SeedSequence([int(seed), int(view), int(half), int(k)]).generate_state(1)[0])


def render_grey(scene: Any, sensor: Any, spp: int, seeds: Callable[[int], int]) -> np.ndarray:
    """The mean of ``spp`` samples per pixel of ``sensor`` (float32 (H, W)), in :func:`pass_plan` passes.

    Dr.Jit runs a render's lanes in work blocks (16384 lanes, or a multiple of the packet size for small
    renders), one thread each, and a pixel's samples are consecutive lanes. With more samples per call than a
    packet, a pixel can straddle two blocks, and its film sum then adds the two threads' samples in whatever
    order they arrive: the same scene and seed gave other float roundings in 0.03 % of the pixels from one
    process to the next (96 spp per call). Passes of at most :data:`PASS_SPP` samples keep every pixel inside one
    block, where its samples add in lane order, so the image is the same for any thread count and from run to
    run; the passes are summed here in float64, in order. The extra calls cost some render time (docs/rendering.md).

    Args:
        scene, sensor: from :func:`render.scene.build.load_scene`.
        spp: samples per pixel.
        seeds: ``seeds(k)`` is the sampler seed of pass ``k``.
    """
    set_variant()
    import mitsuba as mi

    per_pass, passes = pass_plan(spp)
    total = None
    for k in range(passes):
        image = _as_grey(mi.render(scene, sensor=sensor, spp=per_pass, seed=seeds(k))).astype(np.float64)
        total = image if total is None else total + image
    return (total / passes).astype(np.float32)


def check_field_of_view(phantom: Any, rig: RigConfig) -> None:
    """Raise :class:`RenderError` unless some vessel of ``phantom`` projects into both views of ``rig``."""
    points = np.concatenate([np.asarray(v.mesh.vertices) for v in phantom.vessels]) if phantom.vessels else None
    if points is None:
        raise RenderError(f"phantom '{phantom.scene}' seed {phantom.seed} has no vessels to render")
    for view in (0, 1):
        in_front = points[:, 2] > 0.0
        col_row = rig.project(points[in_front], view)
        inside = (
            (col_row[:, 0] >= -0.5)
            & (col_row[:, 0] <= rig.width - 0.5)
            & (col_row[:, 1] >= -0.5)
            & (col_row[:, 1] <= rig.height - 0.5)
        )
        if not inside.any():
            lo, hi = points.min(axis=0), points.max(axis=0)
            raise RenderError(
                f"phantom '{phantom.scene}' seed {phantom.seed} is outside the field of view of rig '{rig.name}' "
                f"view {view}: its vessels span x [{lo[0]:.1f}, {hi[0]:.1f}] y [{lo[1]:.1f}, {hi[1]:.1f}] "
                f"z [{lo[2]:.1f}, {hi[2]:.1f}] mm"
            )


def materials_for(scene_cfg: SceneRenderConfig, quality: QualityConfig) -> SceneRenderConfig:
    """The scene's render config with the quality preset's overrides (slab model) applied."""
    if not quality.slab_model:
        return scene_cfg
    materials = dataclasses.replace(scene_cfg.materials, slab_model=quality.slab_model)
    return dataclasses.replace(scene_cfg, materials=materials)


def render_pair(
    phantom: Any, rig: RigConfig, scene_cfg: SceneRenderConfig, quality: QualityConfig, seed: int
) -> RenderedPair:
    """Render both views of ``phantom`` (two independent halves each) and denoise them.

    Returns:
        :class:`RenderedPair`: ``views`` denoised radiance, ``raw`` the undenoised mean, per view.
    """
    set_variant()
    cfg = materials_for(scene_cfg, quality)
    timings: dict[str, float] = {}
    start = time.perf_counter()
    scene, sensors = load_scene(
        scene_dict(phantom, rig, cfg.materials, cfg.lights, quality.integrator(), spp=quality.spp)
    )
    timings["load"] = time.perf_counter() - start
    method = resolve_method(quality.denoise)  # resolved once: denoise_view runs exactly this method
    views, raw = [], []
    for view in (0, 1):
        start = time.perf_counter()
        halves = [
            render_grey(scene, sensors[view], quality.spp // 2, functools.partial(pass_seed, seed, view, half))
            for half in (0, 1)
        ]
        timings[f"render{view}"] = time.perf_counter() - start
        start = time.perf_counter()
        views.append(
            denoise_view(
                halves[0],
                halves[1],
                method,
                oidn_quality=quality.oidn_quality,
                keep_lowpass_px=quality.keep_lowpass_px,
            )
        )
        raw.append(0.5 * (halves[0] + halves[1]))
        timings[f"denoise{view}"] = time.perf_counter() - start
    return RenderedPair(views=views, raw=raw, timings_s=timings, denoiser=method)


def _as_grey(image: Any) -> np.ndarray:
    """A Mitsuba film image as float32 (H, W): the luminance channel, or the mean of equal RGB channels.

    The mean is taken in float64, where three equal float32 values average back to exactly that value (in
    float32, ``(x + x + x) / 3`` is off by one unit in the last place for some ``x``).
    """
    data = np.asarray(image, dtype=np.float32)
    return data.astype(np.float64).mean(axis=2).astype(np.float32) if data.ndim == 3 else data


def load_scene_tables(scene: str | Path) -> tuple[PhantomConfig, SceneRenderConfig, VariationConfig | None]:
    """Every table of a scene preset that a sample reads: ``[phantom]``, the render tables, ``[variation]``.

    The dataset factory calls it before it writes anything, so that a bad key or value stops the run with one
    line while the output folder is still untouched, not in the first worker after the manifest is written.

    Returns:
        the phantom config, the scene's render config (materials, lights, camera model) and its variation table
        (None where it has none).

    Raises:
        ConfigError: an unknown key, a wrong type or a value out of range (one line naming file and key).
    """
    from phantom.generate import load_phantom_config

    path = resolve_preset(scene)
    return load_phantom_config(path), load_scene_render_config(path), load_variation(path)


def render_sample(
    scene: str | Path,
    rig: str,
    quality: str,
    seed: int,
    out_dir: Path,
    *,
    threads: int | None = None,
    keep_meshes: bool = False,
) -> dict:
    """Render one Middlebury-layout sample of ``scene`` with ``rig`` into ``out_dir``.

    Args:
        scene: scene preset (path or name in scenes/), holding [phantom], [materials], [lights], [camera_model].
        rig: rig preset name (scenes/rigs.toml) or a rig TOML file.
        quality: quality preset name (scenes/quality.toml).
        seed: the sample's seed (phantom, its pose, the drawn render settings of a ``[variation]`` table, render
            and sensor noise all derive from it).
        out_dir: the sample folder (created).
        threads: Dr.Jit worker threads (None: all cores); the images do not depend on it (measured and tested).
        keep_meshes: also write the phantom's PLY meshes, albedo texture and resolved config.

    Returns:
        the meta dict written to meta.json.

    Raises:
        UserError: a bad preset, an ``out_dir`` that cannot be a folder (a file there or on the way, a dataset's
            root or sample), or a phantom outside the field of view (one line), each before any render.
    """
    from phantom.generate import make_phantom, write_phantom_files
    from render.labels.disparity import labels_for_phantom

    t_start = time.perf_counter()
    seed = check_seed(seed)
    if threads is not None and not is_count(threads):
        raise RenderError(f"threads = {threads!r}: allowed: None (all cores) or an integer >= 1")
    if not isinstance(out_dir, str | Path):
        raise RenderError(f"out_dir = {out_dir!r}: allowed: a folder path (str or Path)")
    check_output_path(out_dir, "out_dir")
    scene_path = resolve_preset(scene)
    rig_cfg, quality_cfg = load_rig(rig), load_quality(quality)
    phantom_cfg, base_cfg, variation = load_scene_tables(scene_path)
    scene_cfg, drawn = vary_render_config(variation, base_cfg, seed)
    choice = _start_renderer(threads)
    timings: dict[str, float] = {}

    start = time.perf_counter()
    phantom = make_phantom(phantom_cfg, seed, accept=search_range_check(rig_cfg, scene_cfg, variation))
    check_field_of_view(phantom, rig_cfg)
    timings["phantom"] = time.perf_counter() - start

    pair = render_pair(phantom, rig_cfg, scene_cfg, quality_cfg, int(seed))
    timings.update(pair.timings_s)
    render_s = sum(v for k, v in pair.timings_s.items() if k.startswith(("load", "render")))

    start = time.perf_counter()
    tissue_ior = labels_tissue_ior(phantom, scene_cfg)
    labels = labels_for_phantom(phantom, rig_cfg, tissue_ior=tissue_ior)
    timings["labels"] = time.perf_counter() - start

    camera = apply_camera(pair.views, scene_cfg.camera_model, np.random.default_rng([int(seed), 850]))

    start = time.perf_counter()
    out = Path(out_dir)
    calib = _sample_calib(rig_cfg, labels)
    clean = camera.clean if scene_cfg.camera_model.keep_float else None
    write_sample(out, camera.images, vars(labels), calib, clean=clean)
    if keep_meshes:
        write_phantom_files(phantom, out)
    else:
        atomic_write_json(out / "phantom.json", phantom.to_json())
    timings["write"] = time.perf_counter() - start
    timings["total"] = time.perf_counter() - t_start

    meta = _meta(
        seed=int(seed),
        scene_path=scene_path,
        phantom=phantom,
        configs=(scene_cfg, rig_cfg, quality_cfg),
        choice=choice,
        denoiser=pair.denoiser,
        camera=camera,
        labels=labels,
        extra={"threads": threads, "labels_tissue_ior": tissue_ior, "render_s": render_s},
        timings=timings,
    )
    if drawn:
        meta["variation"] = drawn
    atomic_write_json(out / "meta.json", meta)
    log.info("sample %s seed %d written to %s in %.1f s", phantom.scene, seed, out, timings["total"])
    return meta


def _start_renderer(threads: int | None) -> Any:
    """Choose the Mitsuba variant (returned with the reason) and set Dr.Jit's thread count (None: all cores)."""
    choice = set_variant()
    if threads is not None:
        import drjit as dr

        dr.set_thread_count(int(threads))
    return choice


def _sample_calib(rig_cfg: RigConfig, labels: Any) -> Calib:
    """The rig's calibration with the labels' disparity range and vertical offsets filled in."""
    vmin, vmax = labels.disparity_range()
    dyavg, dymax = labels.dy_stats()
    return dataclasses.replace(rig_cfg.calib(vmin=vmin, vmax=vmax), dyavg=dyavg, dymax=dymax)


def _meta(
    *,
    seed: int,
    scene_path: Path,
    phantom: Any,
    configs: tuple[SceneRenderConfig, RigConfig, QualityConfig],
    choice: Any,
    denoiser: str,
    camera: Any,
    labels: Any,
    extra: dict[str, Any],
    timings: dict[str, float],
) -> dict[str, Any]:
    """The meta.json of a sample: seed, resolved configs, render choices, label facts, timings, versions.

    ``renderer`` is the record of what ran (:func:`render.provenance.renderer_record`: the variant, the denoiser
    that ran, the package versions), the one a dataset's samples must share (:mod:`render.dataset.renderer`).
    """
    scene_cfg, rig_cfg, quality_cfg = configs
    threads, tissue_ior, render_s = extra["threads"], extra["labels_tissue_ior"], extra["render_s"]
    vmin, vmax = labels.disparity_range()
    return {
        "seed": seed,
        "scene": {
            "path": str(scene_path),
            "name": phantom.scene,
            "render": to_dict(materials_for(scene_cfg, quality_cfg)),
        },
        "rig": to_dict(rig_cfg),
        "quality": to_dict(quality_cfg),
        "render": {
            "variant": choice.variant,
            "variant_reason": choice.reason,
            "denoise": denoiser,
            "render_passes": pass_record(quality_cfg.spp // 2),
            "threads": threads,
            "exposure_scale": camera.exposure_scale,
            "bit_depth": scene_cfg.camera_model.bit_depth,
            "image_dtype": str(camera.images[0].dtype),
            "labels_tissue_ior": tissue_ior,
        },
        "labels": {
            "vmin": vmin,
            "vmax": vmax,
            "dy_mean_max_px": list(labels.dy_stats()),
            "percent_of_render_time": 100.0 * timings["labels"] / max(render_s, 1e-9),
        },
        "timings_s": timings,
        "software": software_versions(SAMPLE_PACKAGES, extra=variant_versions()),
        "renderer": renderer_record(choice.variant, denoiser),
    }
