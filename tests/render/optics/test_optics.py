"""Vessel contrast physics: the profile measures, the denoiser's low-pass restore, the photon Monte Carlo, the bench.

Analytic checks first (a Gaussian dip, Chandrasekhar's H-function), then the Monte Carlo against the exact
reflectance of a half-space, then small renders of the benchmark's single-vessel phantoms.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from render.optics.contrast import measure_profile
from render.optics.photon_mc import Medium, chandrasekhar_reflectance, h_function, simulate
from render.scene.denoise import restore_lowpass


def test_profile_measures_of_an_analytic_dip():
    """A Gaussian dip of depth 0.3 and FWHM 4 mm: C = 0.3, FWHM = 4 mm; a blurred step: rise = 2.56 sigma (0.98x)."""
    x = np.linspace(-20.0, 20.0, 801)
    sigma = 4.0 / (2.0 * np.sqrt(2.0 * np.log(2.0)))
    profile = 2.0 * (1.0 - 0.3 * np.exp(-0.5 * (x / sigma) ** 2))
    m = measure_profile(profile, x, 0.0, 0.2)  # a thin vessel: its central half samples the dip's bottom
    assert m.contrast == pytest.approx(0.3, abs=1e-3)
    assert m.fwhm_mm == pytest.approx(4.0, abs=0.01)
    # a 6 mm wide flat vessel whose edges are blurred by a Gaussian of 0.5 mm
    from scipy.special import erf

    blur = 0.5
    box = 0.5 * (erf((x + 3.0) / (np.sqrt(2) * blur)) - erf((x - 3.0) / (np.sqrt(2) * blur)))
    m = measure_profile(1.0 - 0.5 * box, x, 0.0, 6.0)
    assert m.contrast == pytest.approx(0.5, abs=1e-3)
    assert m.fwhm_mm == pytest.approx(6.0, abs=0.01)
    assert m.rise_mm == pytest.approx(np.sqrt(2.0 * np.pi) * blur, rel=0.01)  # step / steepest slope
    assert m.rise_mm == pytest.approx(2.563 * blur, rel=0.03)  # the 10-90 % distance of the blurred step


def test_restore_lowpass_puts_back_a_broad_dip_a_denoiser_flattened():
    """A 'denoiser' that returns a flat image loses the dip; the restore brings back its contrast, less noise."""
    rng = np.random.default_rng(4)
    x = np.arange(256, dtype=np.float64)
    truth = np.tile(1.0 - 0.03 * np.exp(-0.5 * ((x - 128.0) / 4.0) ** 2), (128, 1))
    noisy = truth * (1.0 + 0.36 * rng.standard_normal(truth.shape))
    flat = np.full_like(noisy, noisy.mean())
    out = restore_lowpass(noisy, flat, 1.0)

    def contrast(image):
        profile = image.mean(axis=0)
        return 1.0 - profile[126:131].mean() / np.r_[profile[:64], profile[-64:]].mean()

    # noise of the row-averaged contrast of the raw image (5 columns of 128 rows against 128 columns)
    tolerance = 4.0 * 0.36 / np.sqrt(128 * 5)
    assert contrast(flat) == pytest.approx(0.0, abs=1e-9)
    assert contrast(out) == pytest.approx(0.03 * 0.97, abs=tolerance)  # G_1 keeps 97 % of a sigma-4 dip
    assert np.std(out - truth) < 0.36 / (2.0 * np.sqrt(np.pi)) * 1.2  # the noise falls as 1 / (2 sqrt(pi) s)


def test_h_function_matches_chandrasekhar_table_and_its_moment():
    """H(1) = 2.9078 for conservative scattering (Chandrasekhar's table); int H dmu = (2 / a)(1 - sqrt(1 - a))."""
    assert h_function(1.0, np.array([1.0]))[0] == pytest.approx(2.9078, abs=2e-4)
    t, w = np.polynomial.legendre.leggauss(100)
    mu, w = 0.5 * (t + 1.0), 0.5 * w
    for albedo in (0.5, 0.9, 0.99):
        moment = float(np.sum(w * h_function(albedo, mu)))
        assert moment == pytest.approx(2.0 / albedo * (1.0 - np.sqrt(1.0 - albedo)), rel=1e-6)


@pytest.mark.parametrize("illumination", ["collimated", "diffuse"])
def test_monte_carlo_reproduces_the_exact_half_space_reflectance(illumination):
    """Index-matched, isotropic, albedo 2.0 / 2.02 (the hand's tissue): R_d within 4 standard errors of the exact."""
    tissue = Medium(mu_a=0.02, mu_s=2.0)
    tally = simulate(30_000, tissue, illumination=illumination, seed=7)
    exact = chandrasekhar_reflectance(tissue.albedo, illumination)
    n = tally.launched
    mean = tally.diffuse_reflectance
    error = np.sqrt(max(tally.sq_counts.sum() / n - mean**2, 0.0) / n)
    assert 0.0005 < error < 0.01
    assert mean == pytest.approx(exact, abs=4.0 * error)
    assert tally.specular == 0.0  # n = 1: no Fresnel reflection at entry


def test_monte_carlo_normal_radiance_matches_the_plane_albedo():
    """The collision estimate of the radiance leaving along the normal under uniform diffuse light equals, by
    reciprocity, the plane albedo at normal incidence 1 - H(1) sqrt(1 - a) (index-matched half-space)."""
    tissue = Medium(mu_a=0.02, mu_s=2.0)
    tally = simulate(24_000, tissue, illumination="diffuse", seed=5, groups=8, period_mm=10.0, x_bin_mm=1.0)
    # per packet, per mm of |x| (folded: each bin covers 2 mm) and per sr; incident radiance = (1 / P) / pi
    per_batch = tally.normal_batches.mean(axis=1) * (10.0 / 2.0) * np.pi
    error = per_batch.std(ddof=1) / np.sqrt(len(per_batch))
    exact = chandrasekhar_reflectance(tissue.albedo, "collimated")
    assert error < 0.01
    assert per_batch.mean() == pytest.approx(exact, abs=4.0 * error)


def test_monte_carlo_fresnel_boundary_traps_light():
    """With n = 1.4 the boundary reflects light back in: more of it is absorbed, so R_d falls (diffuse light)."""
    tissue = Medium(mu_a=0.02, mu_s=2.0)
    matched = simulate(20_000, tissue, illumination="diffuse", seed=3).diffuse_reflectance
    fresnel = simulate(20_000, tissue, n_tissue=1.4, illumination="diffuse", seed=3)
    assert fresnel.diffuse_reflectance < matched - 0.05
    # the specular part of diffuse light on n = 1.4: the hemispherical Fresnel reflectance, about 0.068
    assert fresnel.specular == pytest.approx(0.068, abs=0.01)


@pytest.mark.slow
def test_bench_tiny_contrast_falls_with_depth(tmp_path, capsys):
    """The reduced bench: a hand vessel at 0.5 mm shows much more contrast than at 2 mm; table, JSON, figure."""
    import cv2

    from render.cli import main

    args = ["bench", "optics", "--scene", "hand", "--size", "tiny", "--quality", "test", "--depths", "0.5", "2"]
    assert main([*args, "--ref-spp", "512", "--no-cache", "--out", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    assert "hand 0.5 mm" in printed and "hand 2 mm" in printed
    cases = json.loads((tmp_path / "optics_bench.json").read_text())["cases"]
    shallow, deep = (c["reference"] for c in cases)
    errors = [c["reference_standard_error"]["contrast"] for c in cases]
    assert shallow["contrast"] - deep["contrast"] > 4.0 * np.hypot(*errors)
    assert deep["contrast"] > 0.0
    assert shallow["fwhm_mm"] < deep["fwhm_mm"]  # a deeper vessel's shadow spreads
    for case in cases:  # the preset's own contrast also falls
        assert case["presets"]["test"]["raw"]["contrast"] == case["presets"]["test"]["contrast"]
    assert cases[0]["presets"]["test"]["contrast"] > cases[1]["presets"]["test"]["contrast"]
    figure = cv2.imread(str(tmp_path / "optics_bench.png"))
    assert figure is not None and figure.shape[0] > 100 and figure.std() > 1.0


@pytest.mark.slow
def test_preset_contrast_agrees_with_a_higher_spp_render():
    """`draft` (128 spp, OIDN + low-pass restore) on a 64 x 32 strip: the contrast of a 1 mm hand vessel, mean of
    two seeds x two views, within 3 standard errors of a 2048-spp raw render; both errors measured from the
    renders' own spread (the reference's passes, the preset's four views)."""
    from phantom.common.config import resolve_preset
    from render.optics.phantom import OpticsCase, bench_phantom, measure_view, strip_rig
    from render.optics.reference import measure_reference, reference_crop, render_reference
    from render.rig import load_rig
    from render.sample_worker import render_pair
    from render.scene.materials import load_scene_render_config
    from render.scene.quality import load_quality

    rig = strip_rig(load_rig("cpu"), 64, 32)
    case = OpticsCase("hand", 1.0, 3.5)
    phantom = bench_phantom(resolve_preset("hand"), case)
    cfg = load_scene_render_config("hand")
    band = render_reference(phantom, rig, cfg, reference_crop(rig, phantom, 32), 2048, 5, None)
    reference, reference_error = measure_reference(band, rig, phantom)
    values = []
    for seed in (9, 10):
        pair = render_pair(phantom, rig, cfg, load_quality("draft"), seed=seed)
        values += [measure_view(pair.views[v], rig, v, phantom, (0, rig.height)).contrast for v in (0, 1)]
    preset_error = float(np.std(values, ddof=1) / np.sqrt(len(values)))
    tolerance = 3.0 * np.hypot(reference_error.contrast, preset_error)
    assert reference.contrast > 0.1
    assert 0.0 < tolerance < 0.06
    assert float(np.mean(values)) == pytest.approx(reference.contrast, abs=tolerance)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--size", "8x2"], "--size '8x2': width must be 16-4096"),
        (["--depths", "20"], "depth 20.0 mm is out of range; allowed: (0, 10] mm"),
        (["--plate-roughness", "1.5"], "--plate-roughness 1.5 is out of range"),
        # the tiny rig's columns are Z / f = 2.8 mm apart at the vessel: none near its axis, found before a render
        (["--rig", "tiny", "--scene", "acrylic"], "rig 'tiny-strip': view 0 spans x"),
        (["--rig", "cpu", "--scene", "acrylic", "--size", "16x4"], "so it misses a column within 0.875 mm"),
    ],
)
def test_bench_optics_bad_input_is_one_line(extra, message, tmp_path, capsys):
    """Bad arguments stop the bench before any render: exit code 2 and one line naming the value and the range."""
    from render.cli import main

    assert main(["bench", "optics", "--size", "tiny", "--quality", "test", *extra, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    assert not (tmp_path / "optics_bench.json").exists()


def test_slab_roughness_range_must_be_ordered():
    from phantom.common.config import ConfigError
    from render.scene.materials import MaterialsConfig

    assert MaterialsConfig(slab_roughness_range=(0.1, 0.2)).slab_roughness_range == (0.1, 0.2)
    with pytest.raises(ConfigError, match=r"'slab_roughness_range' = \[0.3, 0.1\] must be \[low, high\]"):
        MaterialsConfig(slab_roughness_range=(0.3, 0.1))


def test_presets_are_read_on_the_reference_rows(monkeypatch, tmp_path):
    """A vessel's contrast changes along it, so the bench reads each preset on exactly the reference's rows; with
    several render seeds it reads the mean of their views."""
    from phantom.common.config import resolve_preset
    from render.optics import bench as optics_bench
    from render.optics.phantom import OpticsCase, band_rows, strip_rig
    from render.rig import load_rig
    from render.scene.quality import load_quality

    rig = strip_rig(load_rig("cpu"), 64, 12)
    assert band_rows(rig, 0) == (0, 12) and band_rows(rig, 4) == (4, 4) and band_rows(rig, 99) == (0, 12)
    seen = []
    real = optics_bench.measure_view

    def spy(image, rig_, view, phantom, rows):
        seen.append(rows)
        return real(image, rig_, view, phantom, rows)

    monkeypatch.setattr(optics_bench, "measure_view", spy)
    case = OpticsCase("hand", 1.0, 3.5)
    quality = load_quality("test", spp=8)
    path = resolve_preset("hand")
    kept = tmp_path / "views"
    result = optics_bench.run_case(
        path, case, rig, [quality], ref_spp=16, ref_rows=4, seed=3, cache_dir=None, views_dir=kept, render_seeds=2
    )
    assert seen == [(4, 4)] * 4  # two views, denoised and raw
    assert result.presets["test"]["spp"] == 8 and result.presets["test"]["render_seeds"] == 2
    from render.optics.phantom import bench_phantom, scene_for_case
    from render.sample_worker import render_pair
    from render.scene.materials import load_scene_render_config

    phantom, scene_cfg = bench_phantom(path, case), scene_for_case(load_scene_render_config(path), case)
    pairs = [render_pair(phantom, rig, scene_cfg, quality, s) for s in (3, 4)]
    saved = np.load(kept / "hand_1mm_None_test.npz")
    np.testing.assert_allclose(saved["views"], np.mean([np.stack(p.views) for p in pairs], axis=0), rtol=1e-6)


def test_plate_lines_take_the_plates_index_and_thickness_from_the_scene(monkeypatch):
    """The plate line and the scatter model use the plate the bench rendered (its scene's ``[phantom.slab]``),
    not a number of their own: a plate of index 1.52 and 0.8 mm shows as such and reaches ``plate_scatter``."""
    from render.optics import report
    from render.optics.contrast import VesselMeasure
    from render.optics.models import PlateScatter
    from render.optics.phantom import OpticsCase

    asked = []

    def fake_scatter(alpha, ior, thickness_mm, gaps_mm):
        asked.append((alpha, ior, thickness_mm, gaps_mm))
        return PlateScatter(alpha, 0.9, 0.5, {g: 0.1 for g in gaps_mm})

    monkeypatch.setattr(report, "plate_scatter", fake_scatter)
    measure = VesselMeasure(0.6, 4.0, 2.6, 1.8, 0.5)
    results = [
        report.CaseResult(OpticsCase("acrylic", 1.0, 3.5, a), measure, measure, 64, 1.0, {}, None, (1.52, 0.8))
        for a in (0.0, 0.1)
    ]
    lines = list(report.plate_lines(results, [1.0]))
    assert "n 1.52, 0.8 mm" in lines[0]
    assert "1.484" not in lines[0]
    assert asked == [(0.0, 1.52, 0.8, (1.0,)), (0.1, 1.52, 0.8, (1.0,))]
    assert "haze  50.0 %" in lines[2]


def test_the_scene_plate_is_what_the_bench_phantom_carries():
    """The bench phantom of an acrylic case has the scene file's plate: its index and thickness."""
    from phantom.common.config import resolve_preset
    from phantom.generate import load_phantom_config
    from render.optics.phantom import OpticsCase, bench_phantom

    path = resolve_preset("acrylic")
    slab = load_phantom_config(path).slab
    phantom = bench_phantom(path, OpticsCase("acrylic", 1.0, 3.5, 0.1))
    assert (phantom.slab.ior, phantom.slab.thickness_mm) == (slab.ior, slab.thickness_mm) == (1.484, 0.5)
