"""Rendered images against physics: vessel contrast, refraction by a thick plate, determinism.

The phantoms here are built by hand (trimesh boxes, planes, cylinders) in the phantom's data model, so each
prediction can be computed independently of phantom/.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import trimesh
from fallback import rerun_on_fallback

from render.labels.disparity import labels_for_phantom
from render.rig import RigConfig
from render.sample_worker import render_pair
from render.scene.materials import LightsConfig, MaterialsConfig, load_scene_render_config
from render.scene.quality import load_quality
from render.variant import set_variant


def plane(z_mm: float, albedo: np.ndarray, half: tuple[float, float] = (200.0, 120.0)) -> SimpleNamespace:
    """A background plane at z facing the cameras, its texture mapped as phantom.model.Background says."""
    (hx, hy), n = half, 4
    xs, ys = np.linspace(-hx, hx, n), np.linspace(-hy, hy, n)
    gx, gy = np.meshgrid(xs, ys)
    vertices = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z_mm)], axis=1)
    faces = []
    for j in range(n - 1):
        for i in range(n - 1):
            a = j * n + i
            faces += [[a, a + n, a + 1], [a + 1, a + n, a + n + 1]]
    mesh = trimesh.Trimesh(vertices, np.array(faces), process=False)
    if mesh.face_normals[0, 2] > 0:
        mesh.invert()
    uv = np.stack([(vertices[:, 0] + hx) / (2 * hx), 1.0 - (vertices[:, 1] + hy) / (2 * hy)], axis=1)
    mesh.visual = trimesh.visual.TextureVisuals(uv=uv)
    return SimpleNamespace(mesh=mesh, albedo=albedo.astype(np.float32), extent_mm=(-hx, hx, -hy, hy))


def tube(diameter_mm: float, z_axis_mm: float, x_mm: float = 0.0) -> trimesh.Trimesh:
    """A cylinder along y at (x, z) of the given diameter."""
    mesh = trimesh.creation.cylinder(radius=0.5 * diameter_mm, height=400.0, sections=64)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    mesh.apply_translation([x_mm, 0.0, z_axis_mm])
    return mesh


def slab(z_near: float, thickness: float, ior: float) -> SimpleNamespace:
    box = trimesh.creation.box(extents=[600.0, 400.0, thickness])
    box.apply_translation([25.0, 0.0, z_near + 0.5 * thickness])
    return SimpleNamespace(thickness_mm=thickness, z_near_mm=z_near, z_far_mm=z_near + thickness, mesh=box, ior=ior)


def phantom_ns(scene, vessels=(), background=None, slab_=None, tissue=None, seed=0) -> SimpleNamespace:
    vs = [SimpleNamespace(id=k + 1, mesh=m) for k, m in enumerate(vessels)]
    return SimpleNamespace(scene=scene, seed=seed, vessels=vs, background=background, slab=slab_, tissue=tissue)


# A zoomed rig: 0.14 mm per pixel at 400 mm, so a 3.5 mm tube spans ~25 px.
ZOOM = RigConfig(name="zoom", width=64, height=16, focal_px=2800.0, cx=31.5, cy=7.5, baseline_mm=50.0, doffs=330.0)
# 0.57 mm per pixel at 400 mm: 37 mm of background across, the tube ~6 px wide.
WIDE = RigConfig(name="wide", width=64, height=8, focal_px=700.0, cx=31.5, cy=3.5, baseline_mm=50.0, doffs=76.0)


def test_acrylic_vessel_contrast_matches_reflectance_ratio():
    """Through a frosted plate, a vessel's top is darker than the background by about 1 - R_vessel / albedo.

    Both surfaces face the cameras under the same distant ring light, so their radiance ratio is the ratio of
    their diffuse reflectances (the plate's transmission cancels). R_vessel is the dipole reflectance of blood.
    """
    cfg = load_scene_render_config("acrylic")
    albedo = 0.6
    ph = phantom_ns(
        "acrylic",
        vessels=[tube(3.5, 404.0)],
        background=plane(410.0, np.full((8, 8), albedo)),
        slab_=slab(400.0, 0.5, 1.484),
    )
    pair = render_pair(ph, WIDE, cfg, load_quality("test", spp=1024), seed=1)
    predicted = 1.0 - cfg.materials.vessel_reflectance() / albedo
    labels = labels_for_phantom(ph, WIDE)
    for view, image in enumerate(pair.views):
        depth = getattr(labels, f"depth{view}")
        ids = getattr(labels, f"vessel{view}")
        cols = np.flatnonzero(ids[4] > 0)
        vessel = image[:, cols[len(cols) // 2 - 1 : len(cols) // 2 + 1]].mean()
        # Background far enough (> 12 mm) from the tube that it hides little of the ring light.
        x_mm = (np.arange(WIDE.width) - WIDE.cx_of(view)) * depth[4] / WIDE.focal_px + WIDE.camera_center_mm(view)[0]
        background = image[:, np.abs(x_mm) > 12.0].mean()
        # Light the plate and the background send back onto the tube, and the little the tube still hides of
        # the ring, can only lower the contrast: allow that (8 points) below and noise (2 points) above.
        contrast = 1.0 - vessel / background
        assert predicted - 0.08 <= contrast <= predicted + 0.02


# The independent photon Monte Carlo (render/optics/photon_mc.py, MCML-style, no Mitsuba) of this tissue, blood
# and smooth Fresnel boundary under diffuse light gives 0.273 +- 0.002 at 1 mm and 0.100 +- 0.008 at 2 mm
# (docs/rendering.md). The render's skin keeps its GGX roughness (alpha 0.3) and loses 0.03-0.045 to it; 512 spp
# over 8 rows add noise of a few hundredths. Each band is [MC - 0.045 - noise, MC + noise]: 0.188-0.313 at 1 mm and
# 0.025-0.130 at 2 mm, apart from each other, so a render that lost the depth dependence fails one of them.
HAND_MC_CONTRAST = {1.0: 0.273, 2.0: 0.100}
ROUGH_SKIN_LOSS = 0.045
HAND_NOISE = {1.0: 0.04, 2.0: 0.03}


@pytest.mark.parametrize("depth_mm", [1.0, 2.0])
def test_hand_vessel_contrast_follows_the_reference_table(depth_mm):
    """A 3.5 mm vein under tissue (mu_s' 2, mu_a 0.02 /mm) at 1 / 2 mm: the photon Monte Carlo's contrast, less
    what the rough skin costs, within the render's noise (:data:`HAND_MC_CONTRAST`)."""
    mc, noise = HAND_MC_CONTRAST[depth_mm], HAND_NOISE[depth_mm]
    cfg = load_scene_render_config("hand")
    materials = MaterialsConfig(**{**cfg.materials.__dict__, "skin_bump_mm": 0.0})
    cfg = type(cfg)(materials=materials, lights=cfg.lights, camera_model=cfg.camera_model)
    block = trimesh.creation.box(extents=[600.0, 400.0, 30.0])
    block.apply_translation([25.0, 0.0, 415.0])
    tissue = SimpleNamespace(mesh=block, skin_z_mm=lambda x, y: np.full_like(x, 400.0))
    ph = phantom_ns("hand", vessels=[tube(3.5, 400.0 + depth_mm + 1.75)], tissue=tissue)
    wide = RigConfig(name="w", width=48, height=8, focal_px=700.0, cx=23.5, cy=3.5, baseline_mm=50.0, doffs=87.5)
    pair = render_pair(ph, wide, cfg, load_quality("test", spp=512, max_depth=512, rr_depth=64), seed=2)
    for image in pair.views:
        profile = image.mean(axis=0)
        centre = profile[np.argmin(np.convolve(profile, np.ones(3) / 3, "same")[2:-2]) + 2]
        background = 0.5 * (profile[:4].mean() + profile[-4:].mean())
        assert mc - ROUGH_SKIN_LOSS - noise <= 1.0 - centre / background <= mc + noise


def test_scene_order_is_the_same_on_every_load():
    """Every load of a scene lists its shapes and emitters in the dict's order (no permuted emitter sampling).

    With ``mi.load_dict`` on the raw dict, 8 of 30 loads of this scene permuted the four LED panels, and each
    permutation rendered other samples for the same seed.
    """

    from phantom.generate import load_phantom_config, make_phantom
    from render.rig import load_rig
    from render.scene.build import load_scene, scene_dict
    from render.variant import set_variant

    set_variant()
    cfg = load_scene_render_config("acrylic")
    phantom = make_phantom(load_phantom_config("acrylic"), 2)
    settings = load_quality("test").integrator()
    panels = [f"led{k}" for k in range(len(cfg.lights.panels()))]
    for _ in range(12):
        spec = scene_dict(phantom, load_rig("tiny"), cfg.materials, cfg.lights, settings)
        scene, sensors = load_scene(spec)
        assert [e.get_shape().id() for e in scene.emitters()] == panels
        assert [s.id() for s in scene.shapes()] == [
            k for k in spec if k not in ("type", "integrator", "sensor0", "sensor1")
        ]
        # the left sensor first: its camera centre is the origin, the right one's at x = baseline
        assert [float(np.ravel(s.world_transform().translation())[0]) for s in sensors] == [0.0, 50.0]


@pytest.mark.slow
def test_same_seed_same_images_and_labels(tmp_path):
    """The same scene, seed and quality give byte-identical images and labels: twice in one process, and in another.

    The second process runs with one Dr.Jit thread, so the images do not depend on the thread count either.
    """
    import subprocess
    import sys

    def job(runs, threads):
        calls = []
        for out, seed in runs:
            args = ["render", "--scene", "acrylic", "--rig", "tiny", "--quality", "test", "--seed", str(seed)]
            calls.append([*args, "--out", str(out), "--threads", str(threads)])
        return f"from render.cli import main\nfor a in {calls!r}:\n    assert main(a) == 0\n"

    outs = [tmp_path / f"s{k}" for k in range(4)]
    subprocess.run([sys.executable, "-c", job([(outs[0], 2), (outs[1], 2), (outs[2], 3)], 2)], check=True)
    subprocess.run([sys.executable, "-c", job([(outs[3], 2)], 1)], check=True)
    for name in ("im0.png", "im1.png", "disp0.pfm", "disp1.pfm", "vessel0.png", "mask0nocc.png"):
        reference = (outs[0] / name).read_bytes()
        assert (outs[1] / name).read_bytes() == reference, f"{name}: second render in the same process"
        assert (outs[3] / name).read_bytes() == reference, f"{name}: another process, one thread"
    assert (outs[0] / "im0.png").read_bytes() != (outs[2] / "im0.png").read_bytes()


def test_pass_plan_splits_into_passes_of_at_most_four_samples():
    from render.sample_worker import PASS_SPP, pass_plan

    assert PASS_SPP == 4
    assert [pass_plan(n) for n in (96, 32, 6, 7, 4, 2, 1)] == [(4, 24), (4, 8), (2, 3), (1, 7), (4, 1), (2, 1), (1, 1)]


def test_pass_seeds_are_distinct_and_fixed():
    """The seed rule is a hash of (seed, view, half, pass): distinct over a dataset's worth, the same every call."""
    from render.sample_worker import pass_seed

    seeds = [pass_seed(s, v, h, k) for s in range(40) for v in (0, 1) for h in (0, 1) for k in range(24)]
    assert len(set(seeds)) == len(seeds) and all(0 <= x < 1 << 32 for x in seeds)
    expected = int(np.random.SeedSequence([7, 1, 0, 3]).generate_state(1)[0])
    assert pass_seed(7, 1, 0, 3) == expected


def test_a_view_is_the_float64_mean_of_its_passes():
    """``render_grey`` equals its passes rendered one by one with the documented seeds, averaged by hand."""
    import functools

    from phantom.generate import load_phantom_config, make_phantom
    from render.rig import load_rig
    from render.sample_worker import pass_seed, render_grey
    from render.scene.build import load_scene, scene_dict

    set_variant()  # exports the libLLVM choice before Dr.Jit is imported
    import mitsuba as mi

    cfg = load_scene_render_config("acrylic")
    spec = scene_dict(
        make_phantom(load_phantom_config("acrylic"), 2),
        load_rig("tiny"),
        cfg.materials,
        cfg.lights,
        load_quality("test").integrator(),
    )
    scene, sensors = load_scene(spec)
    seeds = functools.partial(pass_seed, 5, 1, 0)
    got = render_grey(scene, sensors[1], 12, seeds)
    passes = [
        np.asarray(mi.render(scene, sensor=sensors[1], spp=4, seed=seeds(k)), np.float64)[..., 0] for k in range(3)
    ]
    np.testing.assert_array_equal(got, ((passes[0] + passes[1] + passes[2]) / 3).astype(np.float32))
    assert not np.array_equal(passes[0], passes[1])  # three distinct streams


@pytest.mark.slow
def test_raw_renders_do_not_depend_on_thread_count_or_run():
    """96 samples per half and pixel, the draft preset's: the raw float estimate is bit for bit the same with one
    and two Dr.Jit threads and on a second call.

    One ``mi.render`` call of 96 spp per half differed here in 0.02-0.2 % of the pixels between such calls: a
    pixel whose samples straddle two of Dr.Jit's work blocks sums them in the order the threads deliver them.
    """
    from phantom.generate import load_phantom_config, make_phantom
    from render.rig import load_rig

    set_variant()  # exports the libLLVM choice before Dr.Jit is imported
    import drjit as dr

    cfg = load_scene_render_config("acrylic")
    phantom = make_phantom(load_phantom_config("acrylic"), 2)
    quality = load_quality("test", spp=192)
    before = dr.thread_count()
    raws = []
    try:
        for threads in (2, 1, 2, 2):
            dr.set_thread_count(threads)
            raws.append(np.stack(render_pair(phantom, load_rig("tiny"), cfg, quality, 5).raw))
    finally:
        dr.set_thread_count(before)
    for other in raws[1:]:
        np.testing.assert_array_equal(other, raws[0])


@pytest.mark.slow
@pytest.mark.parametrize(
    "name", ["test_raw_renders_do_not_depend_on_thread_count_or_run", "test_a_view_is_the_float64_mean_of_its_passes"]
)
def test_the_scalar_fallback_passes_the_same_determinism_checks(name: str) -> None:
    """On ``scalar_rgb`` too a raw render is the same for one and two threads and a view is the float64 mean of
    its passes (the child process has no usable libLLVM).

    Mitsuba's scalar renderer halves its 32 px image blocks until there is one per thread and seeds each pixel
    from its block; on the tiny rig that drew other samples with two threads than with one (87.5 % of the
    pixels differed) until the scene fixed the block size (``render.scene.build.SCALAR_BLOCK_SIZE``).
    """
    rerun_on_fallback(__file__, name)


def _patch_disparities(left, right, labels_disp, half=8, step=8, iterations=4):
    """Sub-pixel disparity of square patches, measured from the images alone.

    Starting from the nearest integer disparity, the right patch is resampled (cubic spline) at the current
    estimate and phase correlation measures the residual shift, which is added; a few rounds converge so the
    known bias of phase correlation towards whole pixels vanishes with the residual.
    """
    from scipy.ndimage import map_coordinates
    from skimage.registration import phase_cross_correlation

    measured, expected = [], []
    h, w = left.shape
    yy, xx = np.mgrid[-half:half, -half:half].astype(np.float64)
    for r in range(half + 2, h - half - 2, step):
        for c in range(half + 2, w - half - 2, step):
            d_label = labels_disp[r - half : r + half, c - half : c + half]
            if not np.isfinite(d_label).all():
                continue
            d, dy = float(round(float(d_label.mean()))), 0.0
            if c - d - half - 3 < 0:
                continue
            a = left[r - half : r + half, c - half : c + half]
            for _ in range(iterations):
                b = map_coordinates(right, [r + dy + yy, c - d + xx], order=3, mode="nearest")
                shift, _, _ = phase_cross_correlation(a, b, upsample_factor=1000, normalization=None)
                d, dy = d + shift[1], dy - shift[0]
            measured.append(d)
            expected.append(float(d_label.mean()))
    return np.array(measured), np.array(expected)


@pytest.mark.slow
def test_thick_clear_plate_disparity_measured_from_images_matches_labels():
    """6 mm of clear PMMA before a sharp texture: image disparity = labels (0.05 px), not the straight rays."""
    rng = np.random.default_rng(11)
    texture = rng.random((200, 200))  # 1 mm texels on 200 x 200 mm: 2 px at 160 mm
    back = plane(160.0, 0.1 + 0.8 * texture, half=(100.0, 100.0))
    ph = phantom_ns("acrylic", background=back, slab_=slab(120.0, 6.0, 1.484))
    rig = RigConfig(name="plate", width=128, height=64, focal_px=320.0, cx=63.5, cy=31.5, baseline_mm=50.0, doffs=80.0)
    cfg = load_scene_render_config("acrylic")
    cfg = type(cfg)(
        materials=MaterialsConfig(slab_model="clear"),
        lights=LightsConfig(radiance=1e-6, ambient=1.0),
        camera_model=cfg.camera_model,
    )
    pair = render_pair(ph, rig, cfg, load_quality("test", spp=256, max_depth=8), seed=3)
    labels = labels_for_phantom(ph, rig)
    measured, expected = _patch_disparities(pair.views[0], pair.views[1], labels.disp0)
    assert len(measured) >= 20
    errors = measured - expected
    assert abs(np.median(errors)) < 0.02  # no bias between images and labels
    assert np.median(np.abs(errors)) < 0.05  # per 16 x 16 patch, render noise included
    straight = rig.focal_px * rig.baseline_mm / 160.0 - rig.doffs
    refraction_shift = float(np.median(expected - straight))
    # Paraxial estimate of the shift: the plate brings the plane t (1 - 1/n) closer, d grows by f b dZ / Z^2.
    paraxial = rig.focal_px * rig.baseline_mm * 6.0 * (1.0 - 1.0 / 1.484) / 160.0**2
    assert refraction_shift == pytest.approx(paraxial, rel=0.25)
    assert np.median(np.abs(measured - straight)) > 10 * 0.05
