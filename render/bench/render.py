"""``vein-factory bench render``: seconds per pair and PSNR/SSIM against a converged reference crop, cached on disk.

The reference is the central crop of the left view rendered with far more samples (passes of 1024 spp, max_depth
64); its two independent halves give its own noise floor. It is cached in ``~/.cache/veinstereo`` by a key of
everything it depends on (:func:`reference_key`: its settings, and the Mitsuba variant, package versions and render
code of :func:`render.provenance.reference_identity`), so a rerun prints the same figures without rendering it
again, and a changed renderer renders it anew. Each line says what ran: the variant, and each preset's denoiser
(``nlmeans`` where the preset asks for OIDN and pyoidn cannot run).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from tqdm import tqdm

from phantom.common.config import ConfigError, load_toml, resolve_preset, to_dict
from phantom.common.files import atomic_path
from phantom.generate import load_phantom_config, make_phantom
from render.labels.disparity import labels_for_phantom
from render.provenance import reference_identity
from render.rig import load_rig
from render.sample_worker import check_field_of_view, render_pair
from render.scene.build import IntegratorSettings, load_scene, scene_dict, sensor_dict
from render.scene.materials import load_scene_render_config
from render.scene.quality import QualityConfig, load_quality
from render.variant import set_variant

if TYPE_CHECKING:
    from phantom.model import Phantom
    from render.rig import RigConfig
    from render.scene.materials import SceneRenderConfig

log = logging.getLogger("veinstereo.render")

CACHE_DIR = Path.home() / ".cache" / "veinstereo"

REFERENCE_PASS_SPP = 1024

REFERENCE_DEPTH = IntegratorSettings(max_depth=64, rr_depth=32, rfilter="box")


@dataclass
class Reference:
    """A converged left-view crop and its two independent halves (float32 (h, w) each)."""

    image: np.ndarray
    half_a: np.ndarray
    half_b: np.ndarray
    spp: int

    def noise_floor_db(self, peak: float) -> tuple[float, float]:
        """(PSNR of half A against half B, the estimated PSNR of the reference against the truth), dB.

        Each half has twice the noise variance of the reference, so A - B has four times it: the reference's own
        PSNR against the noise-free image is the half-vs-half PSNR + 10 log10(4) = + 6.02 dB.
        """
        mse = float(np.mean((self.half_a.astype(np.float64) - self.half_b) ** 2))
        halves = 10.0 * np.log10(peak**2 / mse) if mse > 0.0 else float("inf")
        return halves, halves + 10.0 * np.log10(4.0)


def reference_key(
    scene_path: Path, rig: Any, seed: int, crop: tuple[int, int, int, int], ref_spp: int, variant: str
) -> dict[str, Any]:
    """Everything the reference crop depends on: scene file, rig, seed, crop, spp, pass and path settings, and
    the variant, package versions and render code that make it (:func:`render.provenance.reference_identity`)."""
    return {
        "scene": load_toml(scene_path),
        "rig": to_dict(rig),
        "seed": seed,
        "crop": crop,
        "spp": ref_spp,
        "version": 2,
        "pass_spp": REFERENCE_PASS_SPP,
        "settings": dataclasses.asdict(REFERENCE_DEPTH),
        **reference_identity(variant, reference_crop),
    }


def reference_path(key: dict[str, Any]) -> Path:
    """The cache file of the reference of ``key`` (:func:`reference_key`): a digest of the key in its name."""
    digest = hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:16]
    return CACHE_DIR / f"render_reference_{digest}.npz"


def reference_crop(phantom: Phantom, rig: RigConfig, scene_cfg: SceneRenderConfig, key: dict) -> Reference:
    """A converged left-view crop, cached on disk by ``key``: its ``crop``, ``spp`` samples in passes of 1024
    (max_depth 64) from its ``seed``, so that what is rendered is always what the cache file's name says.

    Even passes sum into half A, odd passes into half B, so the cache also holds the reference's own noise level.
    ``key`` is :func:`reference_key`'s; a key that changed (another variant, package version or render code)
    names another file, so a stale reference is never read: it is rendered again.
    """
    set_variant()
    import mitsuba as mi

    crop, spp, seed = tuple(key["crop"]), int(key["spp"]), int(key["seed"])

    path = reference_path(key)
    if path.exists():
        log.info("reference crop from cache %s", path)
        with np.load(path) as data:
            return Reference(data["image"], data["half_a"], data["half_b"], int(data["spp"]))
    spec = scene_dict(phantom, rig, scene_cfg.materials, scene_cfg.lights, REFERENCE_DEPTH)
    spec["sensor0"] = sensor_dict(rig, 0, spp=REFERENCE_PASS_SPP, rfilter="box", crop=crop)
    del spec["sensor1"]
    scene, sensors = load_scene(spec)
    passes = max(2, spp // REFERENCE_PASS_SPP + (spp // REFERENCE_PASS_SPP) % 2)
    halves = [np.zeros((crop[3], crop[2]), np.float64) for _ in range(2)]
    for k in tqdm(range(passes), desc="reference", unit="pass"):
        image = mi.render(scene, sensor=sensors[0], spp=REFERENCE_PASS_SPP, seed=(1 << 30) + seed * 4096 + k)
        halves[k % 2] += np.asarray(image, np.float64).reshape(crop[3], crop[2], -1).mean(axis=2)
    half_a, half_b = (2.0 * h / passes for h in halves)
    reference = Reference(
        (0.5 * (half_a + half_b)).astype(np.float32),
        half_a.astype(np.float32),
        half_b.astype(np.float32),
        passes * REFERENCE_PASS_SPP,
    )
    CACHE_DIR.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp, tmp.open("wb") as handle:
        np.savez(handle, image=reference.image, half_a=reference.half_a, half_b=reference.half_b, spp=reference.spp)
    return reference


def denoiser_label(ran: str, asked: str) -> str:
    """The denoiser that ran, and the one asked for where that is another (a fallback): ``nlmeans (oidn asked)``."""
    return ran if ran == asked else f"{ran} ({asked} asked)"


def dr_threads() -> int:
    """Dr.Jit's worker thread count."""
    set_variant()
    import drjit as dr

    return int(dr.thread_count())


def parse_crop(text: str, width: int, height: int) -> tuple[int, int, int, int]:
    """``WxH`` -> a central (col0, row0, w, h) crop of a width x height image."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--crop {text!r} must look like 128x64") from None
    if not (0 < w <= width and 0 < h <= height):
        raise ConfigError(f"--crop {text!r} must fit the {width}x{height} image")
    return (width - w) // 2, (height - h) // 2, w, h


def bench_render(
    scene: str | Path,
    rig_name: str,
    qualities: Sequence[str],
    *,
    seed: int = 0,
    spp: int | None = None,
    max_depth: int | None = None,
    ref_spp: int = 65536,
    crop_text: str = "64x32",
    repeat: bool = False,
    threads: int | None = None,
) -> int:
    """Print the render figures of each quality preset against the cached reference crop; returns 0.

    Args:
        scene: scene preset.
        rig_name: rig preset.
        qualities: quality presets to measure.
        seed: phantom (and render) seed.
        spp, max_depth: overrides of the presets' samples per pixel and path depth (None: the presets').
        ref_spp: samples per pixel of the reference crop: a multiple of 2048, for an even number of 1024-spp passes
            whose two halves give the reference's own noise.
        crop_text: size of the central reference crop, ``WxH``.
        repeat: time a second pair (kernels already compiled) instead of the first.
        threads: Dr.Jit threads (None: all cores).
    """
    step = 2 * REFERENCE_PASS_SPP
    if ref_spp < step or ref_spp % step:
        raise ConfigError(
            f"--ref-spp {ref_spp}: allowed: a multiple of {step} (an even number of {REFERENCE_PASS_SPP}-spp "
            f"passes), e.g. {step * max(1, round(ref_spp / step))}"
        )
    presets = bench_qualities(qualities, spp, max_depth)  # before the reference, which may render for minutes
    choice = set_variant()
    if threads is not None:
        import drjit as dr

        dr.set_thread_count(threads)
    scene_path = resolve_preset(scene)
    rig = load_rig(rig_name)
    scene_cfg = load_scene_render_config(scene_path)
    phantom = make_phantom(load_phantom_config(scene_path), seed)
    check_field_of_view(phantom, rig)
    crop = parse_crop(crop_text, rig.width, rig.height)
    key = reference_key(scene_path, rig, seed, crop, ref_spp, choice.variant)
    ref = reference_crop(phantom, rig, scene_cfg, key)
    cw, ch = crop[2:]
    halves_db, floor_db = ref.noise_floor_db(float(ref.image.max()))
    print(
        f"bench render: scene {phantom.scene} rig {rig.name} {rig.width}x{rig.height} variant {choice.variant}, "
        f"{dr_threads()} threads, load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )
    print(
        f"  reference: {ref.spp} spp, max_depth {REFERENCE_DEPTH.max_depth}, central {cw}x{ch} crop of the left view; "
        f"half vs half {halves_db:.2f} dB, so its own PSNR against the truth is about {floor_db:.1f} dB"
    )
    for name, quality in presets:
        _print_quality(name, quality, phantom, rig, scene_cfg, ref, crop, seed=seed, repeat=repeat)
    return 0


def bench_qualities(
    qualities: Sequence[str], spp: int | None, max_depth: int | None
) -> list[tuple[str, QualityConfig]]:
    """Every quality preset of the bench with the ``--spp`` and ``--max-depth`` overrides, each name and its config.

    Called before the reference crop is rendered (minutes at the default ``--ref-spp``), so an unknown preset or
    an override no preset can take is one line at once. An override's fault is the option's, not the preset file's:
    an odd ``--spp`` (each view renders two independent halves), a ``--max-depth`` below a preset's ``rr_depth``.

    Raises:
        ConfigError: one line naming the option or preset, its value and what is allowed.
    """
    if spp is not None and spp % 2:
        raise ConfigError(
            f"--spp {spp}: must be even (each view renders two independent halves); allowed: an even number, e.g. "
            f"{spp + 1}"
        )
    presets = []
    for name in qualities:
        own = load_quality(name)  # the preset's own faults name its file
        if max_depth is not None and own.rr_depth > max_depth:
            raise ConfigError(
                f"--max-depth {max_depth}: below the rr_depth {own.rr_depth} of quality '{name}', where Russian "
                f"roulette starts; allowed: >= {own.rr_depth}"
            )
        presets.append((name, load_quality(name, spp=spp, max_depth=max_depth)))
    return presets


def _print_quality(
    name: str,
    quality: Any,
    phantom: Any,
    rig: Any,
    scene_cfg: Any,
    ref: Reference,
    crop: tuple,
    *,
    seed: int,
    repeat: bool,
) -> None:
    """Render a pair with one quality preset and print its time, PSNR and SSIM (denoised and raw) and label cost."""
    from skimage.metrics import peak_signal_noise_ratio, structural_similarity

    reference, peak = ref.image, float(ref.image.max())
    c0, r0, cw, ch = crop
    pair = render_pair(phantom, rig, scene_cfg, quality, seed)  # warm: kernels compiled once per process
    start = time.perf_counter()
    pair = render_pair(phantom, rig, scene_cfg, quality, seed + 1) if repeat else pair
    pair_s = (time.perf_counter() - start) if repeat else sum(pair.timings_s.values())
    start = time.perf_counter()
    labels_for_phantom(phantom, rig)
    labels_s = time.perf_counter() - start
    for label, image in (("denoised", pair.views[0]), ("raw", pair.raw[0])):
        if label == "raw" and pair.denoiser == "none":
            continue
        view = image[r0 : r0 + ch, c0 : c0 + cw]
        psnr = peak_signal_noise_ratio(reference, view, data_range=peak)
        ssim = structural_similarity(reference, view, data_range=peak)
        denoiser = denoiser_label(pair.denoiser, quality.denoise) if label == "denoised" else "none"
        slab = quality.slab_model or scene_cfg.materials.slab_model
        print(
            f"  quality {name:6s} spp {quality.spp:5d} depth {quality.max_depth:3d} filter {quality.rfilter} "
            f"denoise {denoiser:8s} "
            f"slab {slab:6s} | {pair_s:6.1f} s/pair | PSNR {psnr:5.2f} dB | SSIM {ssim:.3f} | "
            f"labels {labels_s:.2f} s = {100.0 * labels_s / pair_s:.1f} % of render"
        )
