"""Camera convention, variant choice, camera model, denoisers and quality presets of the renderer."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys

import numpy as np
import pytest

from phantom.common.config import ConfigError
from render.libllvm import VariantChoice, find_libllvm, llvm_major_version, renders_with, report_line
from render.rig import RigConfig
from render.scene.camera_model import apply_camera, poisson_quantile, quantise, sensor_noise
from render.scene.denoise import nlmeans_denoise, noise_sigma, oidn_available, oidn_denoise
from render.scene.materials import CameraModelConfig, LightsConfig, MaterialsConfig, diffuse_reflectance
from render.scene.quality import load_quality, quality_names
from render.variant import set_variant

# An off-centre rig with a principal-point offset between the views, so that every term of the conversion matters.
RIG = RigConfig(name="check", width=40, height=24, focal_px=55.0, cx=17.25, cy=9.75, baseline_mm=30.0, doffs=6.5)


def _sensor_rays(sensor, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Origins and directions (N, 3) of ``sensor``'s rays through film positions (u, v): one vectorised call, or
    a call per position on the scalar fallback (its points hold one value)."""
    import mitsuba as mi

    if mi.variant().startswith("scalar"):
        rays = [
            sensor.sample_ray(0.0, 0.5, mi.Point2f(a, b), mi.Point2f(0.5, 0.5))[0] for a, b in zip(u, v, strict=True)
        ]
        return np.array([np.asarray(r.o) for r in rays]), np.array([np.asarray(r.d) for r in rays])
    ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(u, v), mi.Point2f(0.5, 0.5))
    return np.array(ray.o).T, np.array(ray.d).T


def test_sensor_rays_equal_rig_pixel_rays():
    """Mitsuba's ray through each pixel centre is the rig's OpenCV ray, in both views."""
    set_variant()  # exports the libLLVM choice before Dr.Jit is imported
    import mitsuba as mi

    from render.scene.build import sensor_dict

    cols, rows = np.meshgrid(np.arange(RIG.width), np.arange(RIG.height))
    for view in (0, 1):
        sensor = mi.load_dict(sensor_dict(RIG, view))
        origins, directions = _sensor_rays(sensor, (cols.ravel() + 0.5) / RIG.width, (rows.ravel() + 0.5) / RIG.height)
        directions = directions.reshape(RIG.height, RIG.width, 3)
        expected_o, expected_d = RIG.pixel_rays(view)
        np.testing.assert_allclose(directions, expected_d, atol=2e-6)
        # Mitsuba starts the ray on the near clip plane: the origin lies on the pixel's ray from the centre.
        offset = origins - expected_o.reshape(-1, 3)
        np.testing.assert_allclose(np.cross(offset, expected_d.reshape(-1, 3)), 0.0, atol=1e-5)


def test_projected_point_lands_on_its_pixel_in_a_render():
    """A small emitting square at P renders with its light centroid where rig.project puts P (both views)."""
    set_variant()  # exports the libLLVM choice before Dr.Jit is imported
    import mitsuba as mi

    from render.scene.build import sensor_dict

    point = np.array([3.1, -1.7, 120.0])
    half = 0.5 * 1.2 * point[2] / RIG.focal_px  # a square 1.2 px wide
    scene = mi.load_dict(
        {
            "type": "scene",
            "integrator": {"type": "direct"},
            "s0": sensor_dict(RIG, 0, spp=64),
            "s1": sensor_dict(RIG, 1, spp=64),
            "dot": {
                "type": "rectangle",
                "flip_normals": True,  # face the cameras (-z)
                "to_world": mi.ScalarTransform4f().translate(point.tolist()).scale([half, half, 1.0]),
                "emitter": {"type": "area", "radiance": {"type": "uniform", "value": 1.0}},
            },
        }
    )
    cols, rows = np.meshgrid(np.arange(RIG.width), np.arange(RIG.height))
    for view in (0, 1):
        image = np.asarray(mi.render(scene, sensor=view, spp=4096, seed=view), np.float64)
        image = image.mean(axis=2) if image.ndim == 3 else image
        total = image.sum()
        centroid = np.array([(image * cols).sum() / total, (image * rows).sum() / total])
        expected = RIG.project(point[None], view)[0]
        np.testing.assert_allclose(centroid, expected, atol=0.03)


def test_llvm_version_from_file_names():
    assert llvm_major_version("/usr/lib/x86_64-linux-gnu/libLLVM-15.so") == 15
    assert llvm_major_version("/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1") == 19
    assert llvm_major_version("/usr/lib/x86_64-linux-gnu/libLLVM-14.0.6.so.1") == 14
    assert llvm_major_version("/usr/lib/llvm-17/lib/libLLVM.so") == 17


def test_llvm_15_is_refused_before_mitsuba_sees_it(tmp_path, monkeypatch):
    """DRJIT_LIBLLVM_PATH at an LLVM 15 library: no library is chosen, and the reason names it."""
    fake = tmp_path / "libLLVM-15.so"
    fake.write_bytes(b"\x7fELF")
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", str(fake))
    path, major, reason = find_libllvm()
    assert path is None and major is None
    assert "LLVM 15" in reason


def test_the_environments_own_libllvm_is_found_and_ranks_after_the_systems(tmp_path, monkeypatch):
    """render/libllvm.sh unpacks libLLVM into sys.prefix/llvm without root: find_libllvm takes it over an LLVM 15 of
    the system, and a system library of the same version over it (file names carry the versions, nothing loads)."""
    import render.libllvm as variant

    system = tmp_path / "system"
    prefix = tmp_path / "venv"
    local = prefix / "llvm/usr/lib/x86_64-linux-gnu"
    for folder, name in ((system, "libLLVM-15.so"), (local, "libLLVM-19.so")):
        folder.mkdir(parents=True)
        (folder / name).write_bytes(b"\x7fELF")
    monkeypatch.setattr(variant, "_PATTERNS", (str(system / "libLLVM*.so*"),))
    monkeypatch.setattr(variant.sys, "prefix", str(prefix))
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)
    assert variant.local_llvm_dir() == prefix / "llvm"
    assert find_libllvm() == (str(local / "libLLVM-19.so"), 19, f"{local / 'libLLVM-19.so'} (LLVM 19)")
    (system / "libLLVM-19.so").write_bytes(b"\x7fELF")
    assert variant.candidate_libraries() == [
        str(system / "libLLVM-19.so"),
        str(local / "libLLVM-19.so"),
        str(system / "libLLVM-15.so"),
    ]


def test_the_probe_renders_with_the_chosen_libllvm_and_not_with_a_broken_file(tmp_path):
    """render/libllvm.sh keeps its unpacked copy only if this child-process kernel runs with it."""
    broken = tmp_path / "libLLVM-19.so"
    broken.write_bytes(b"\x7fELF not a library")
    assert not renders_with(str(broken))
    chosen = find_libllvm()[0]
    if chosen is not None:  # on the fallback there is no library to try
        assert renders_with(chosen)


def test_the_startup_hook_points_every_python_of_the_environment_at_the_unpacked_copy(tmp_path, monkeypatch):
    """A script that imports mitsuba before render finds the copy in sys.prefix/llvm only through the .pth hook that
    render/libllvm.sh writes: the variable is set at interpreter start unless the user set it or the copy is gone,
    and the hook is removed when the choice is not the copy."""
    import render.libllvm as variant

    prefix, site_dir = tmp_path / "venv", tmp_path / "site"
    copy = prefix / "llvm/usr/lib/x86_64-linux-gnu/libLLVM-19.so"
    copy.parent.mkdir(parents=True)
    site_dir.mkdir()
    copy.write_bytes(b"\x7fELF")
    monkeypatch.setattr(variant.sys, "prefix", str(prefix))
    hook = variant.sync_startup_hook(str(copy), site_dir)
    assert hook == site_dir / variant.STARTUP_HOOK and sorted(site_dir.iterdir()) == [hook]

    def seen(**extra: str) -> str:  # DRJIT_LIBLLVM_PATH in a fresh interpreter that reads site_dir's .pth files
        env = {k: v for k, v in os.environ.items() if k != "DRJIT_LIBLLVM_PATH"} | extra
        code = "import os, site, sys; site.addsitedir(sys.argv[1]); print(os.environ.get('DRJIT_LIBLLVM_PATH'))"
        run = subprocess.run([sys.executable, "-S", "-c", code, str(site_dir)], env=env, capture_output=True, text=True)
        assert run.returncode == 0 and not run.stderr, run.stderr
        return run.stdout.strip()

    assert seen() == str(copy)
    assert seen(DRJIT_LIBLLVM_PATH="/opt/mine/libLLVM-18.so") == "/opt/mine/libLLVM-18.so"
    copy.unlink()
    assert seen() == "None"
    assert variant.sync_startup_hook("/usr/lib/x86_64-linux-gnu/libLLVM-19.so", site_dir) is None
    assert not hook.exists()
    assert variant.sync_startup_hook(None, site_dir) is None  # nothing to remove: no error


def test_dipole_reflectance_known_values():
    """Jensen et al. 2001: a non-absorbing medium reflects all (R_d -> 1 as mu_a -> 0 at eta = 1 ... ~1)."""
    assert diffuse_reflectance(1e-9, 1.0, 1.0) == pytest.approx(1.0, abs=1e-3)
    # Hand calculation for venous blood (mu_a 0.51, mu_s' 1.1, n 1.38): a' = 0.6832, F_dr = 0.5141, A = 3.116,
    # R_d = a'/2 (1 + exp(-4/3 A sqrt(3 (1 - a')))) exp(-sqrt(3 (1 - a'))) = 0.1311.
    assert MaterialsConfig().vessel_reflectance() == pytest.approx(0.1311, abs=5e-4)


def test_ring_light_panels_tile_the_ring():
    """The four panels cover exactly the ring's area, outer minus inner rectangle."""
    lights = LightsConfig(inner_half_mm=(100.0, 50.0), outer_half_mm=(300.0, 200.0))
    area = sum(w * h for _, (w, h) in lights.panels())
    assert area == pytest.approx(4 * 300 * 200 - 4 * 100 * 50)
    with pytest.raises(ConfigError, match="outer_half_mm"):
        LightsConfig(inner_half_mm=(100.0, 50.0), outer_half_mm=(90.0, 200.0))


def test_camera_model_exposure_quantisation_and_noise_level():
    rng = np.random.default_rng(0)
    left = np.full((200, 200), 2.0, np.float32)
    left[0, 0] = 4.0
    cfg = CameraModelConfig(exposure="fixed", exposure_scale=0.25, bit_depth=8)
    out = apply_camera([left, left], cfg, rng)
    assert out.images[0].dtype == np.uint8 and out.images[0][5, 5] == round(0.5 * 255) and out.images[0][0, 0] == 255
    assert quantise(np.array([0.5]), 16)[0] == 32768
    noisy = CameraModelConfig(
        exposure="fixed", exposure_scale=0.25, noise=True, full_well_electrons=1000.0, read_noise_electrons=10.0
    )
    grey = apply_camera([left, left], noisy, np.random.default_rng(1)).images[1].astype(np.float64) / 65535.0
    # Poisson variance 0.5 * 1000 e- plus read variance 100 e-^2, in grey levels.
    expected_std = np.sqrt(0.5 * 1000.0 + 10.0**2) / 1000.0
    assert grey.std() == pytest.approx(expected_std, rel=0.05)
    again = apply_camera([left, left], noisy, np.random.default_rng(1)).images[1]
    np.testing.assert_array_equal(again, (grey * 65535.0).round().astype(np.uint16))


def test_poisson_quantile_is_scipys_and_draws_poisson_counts():
    from scipy import stats

    rng = np.random.default_rng(7)
    lam = np.concatenate([np.zeros(50), rng.random(400) * 3, rng.random(400) * 300, 9000 + rng.random(150) * 2000])
    u = np.maximum(rng.random(lam.size), np.finfo(np.float64).tiny)
    np.testing.assert_array_equal(poisson_quantile(u, lam), stats.poisson.ppf(u, lam))
    # counts of one rate: mean and variance lam (hand calculation), within 4 standard errors
    counts = poisson_quantile(rng.random(200_000), np.full(200_000, 4.5))
    assert abs(counts.mean() - 4.5) < 4 * np.sqrt(4.5 / 200_000)
    assert abs(counts.var() - 4.5) < 4 * 4.5 * np.sqrt(2 / 200_000 + 1 / (4.5 * 200_000))


def test_sensor_noise_of_one_pixel_does_not_depend_on_the_others():
    """A last-bit change of the radiance (run-to-run float rounding) moves a count by at most one electron."""
    cfg = CameraModelConfig(noise=True, full_well_electrons=10000.0, read_noise_electrons=5.0)
    grey = np.random.default_rng(8).random((128, 256)) * 0.9
    a = sensor_noise(grey, cfg, np.random.default_rng(9))
    b = sensor_noise(grey * (1 + 1e-7), cfg, np.random.default_rng(9))
    changed = a != b
    assert changed.mean() < 0.005
    assert np.abs(a - b).max() <= 1.0 / 10000.0 + 1e-7  # one electron, in grey levels


def test_noise_sigma_of_two_halves():
    """The mean of two halves with N(0, s) noise each has noise s / sqrt(2)."""
    rng = np.random.default_rng(3)
    clean = rng.random((128, 128))
    a, b = clean + rng.normal(0, 0.1, clean.shape), clean + rng.normal(0, 0.1, clean.shape)
    assert noise_sigma(a, b) == pytest.approx(0.1 / np.sqrt(2.0), rel=0.05)


def _noisy_pair(seed: int = 4):
    from scipy.ndimage import gaussian_filter

    rng = np.random.default_rng(seed)
    clean = gaussian_filter(rng.random((96, 96)), 3.0)
    clean = 0.2 + (clean - clean.min()) / (clean.max() - clean.min()) * 0.6
    return clean, clean + rng.normal(0, 0.05, clean.shape), clean + rng.normal(0, 0.05, clean.shape)


def test_nlmeans_lowers_the_error():
    clean, a, b = _noisy_pair()
    mean = 0.5 * (a + b)
    out = nlmeans_denoise(mean, noise_sigma(a, b))
    assert np.sqrt(np.mean((out - clean) ** 2)) < 0.5 * np.sqrt(np.mean((mean - clean) ** 2))


@pytest.mark.skipif(not oidn_available(), reason="optional pyoidn not installed")
def test_oidn_lowers_the_error():
    clean, a, b = _noisy_pair()
    mean = (0.5 * (a + b)).astype(np.float32)
    out = oidn_denoise(mean)
    assert out.shape == mean.shape
    assert np.sqrt(np.mean((out - clean) ** 2)) < 0.5 * np.sqrt(np.mean((mean - clean) ** 2))


def test_quality_presets_and_bad_spp():
    assert {"test", "draft", "final"} <= set(quality_names())
    assert load_quality("test").spp >= 2
    with pytest.raises(ConfigError, match="spp"):
        load_quality("test", spp=0)
    with pytest.raises(ConfigError, match="unknown quality 'best'"):
        load_quality("best")


def test_a_quality_file_of_ones_own_is_read_like_the_preset_it_copies(tmp_path) -> None:
    import tomllib

    from phantom.common.config import repo_root

    presets = tomllib.loads((repo_root() / "scenes" / "quality.toml").read_text())
    own = tmp_path / "mine.toml"
    own.write_text("[quality]\n" + "".join(f"{k} = {v!r}\n" for k, v in presets["quick"].items()).replace("'", '"'))
    assert load_quality(own) == dataclasses.replace(load_quality("quick"), name="mine")
    assert load_quality(own, spp=8).spp == 8
    (tmp_path / "one.toml").write_text("[fast]\nspp = 16\n")
    assert (load_quality(tmp_path / "one.toml").name, load_quality(tmp_path / "one.toml").spp) == ("fast", 16)
    (tmp_path / "two.toml").write_text("[a]\nspp = 16\n[b]\nspp = 8\n")
    with pytest.raises(
        ConfigError, match=r"two.toml: needs a \[quality\] table or exactly one table, found \['a', 'b'\]"
    ):
        load_quality(tmp_path / "two.toml")
    (tmp_path / "odd.toml").write_text("[quality]\nspp = 7\n")
    with pytest.raises(ConfigError, match="odd.toml: key 'quality.spp' = 7 must be even"):
        load_quality(tmp_path / "odd.toml")
    with pytest.raises(ConfigError, match="gone.toml: file not found"):
        load_quality(tmp_path / "gone.toml")


def test_the_report_line_names_the_fallback_and_the_fix() -> None:
    fast = VariantChoice("llvm_ad_mono", "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1", 19, "libLLVM.so.19.1 (LLVM 19)")
    line = report_line(fast)
    assert "llvm_ad_mono" in line and "libLLVM.so.19.1 (LLVM 19)" in line and "fallback" not in line
    slow = VariantChoice("scalar_rgb", None, None, "only unusable libLLVM found: libLLVM-15.so.1 is LLVM 15")
    line = report_line(slow)
    assert "scalar_rgb" in line and "fallback" in line and "libLLVM-15.so.1 is LLVM 15" in line
    assert "not llvm_ad_mono's" in line and "apt-get install libllvm19" in line and "DRJIT_LIBLLVM_PATH" in line
