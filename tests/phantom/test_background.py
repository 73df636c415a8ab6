"""Background texture, UV convention and lookup; height fields, sheets, the tissue block."""

from __future__ import annotations

import numpy as np
import pytest

from phantom.background import make_albedo, make_background, texture_uv, value_noise
from phantom.hand import make_tissue
from phantom.heightfield import HeightField, block_mesh, sheet_mesh
from phantom.scene_config import BackgroundConfig, TextureConfig, TissueConfig

SMALL = TextureConfig(px_per_mm=4.0)


@pytest.fixture(scope="module")
def background():
    cfg = BackgroundConfig(x_mm=(-40.0, 60.0), y_mm=(-30.0, 20.0), texture=SMALL)
    return make_background(cfg, np.random.default_rng(5))


def test_uv_convention_at_the_corners(background) -> None:
    bg, _ = background
    uv = np.asarray(bg.mesh.visual.uv)
    vertices = np.asarray(bg.mesh.vertices)
    corner = np.argmin(vertices[:, 0] + vertices[:, 1])  # (x_min, y_min): top-left of the camera image
    assert vertices[corner, :2] == pytest.approx([-40.0, -30.0])
    assert uv[corner] == pytest.approx([0.0, 1.0])
    far = np.argmax(vertices[:, 0] + vertices[:, 1])
    assert uv[far] == pytest.approx([1.0, 0.0])
    assert texture_uv(np.array([[10.0, -5.0, 0.0]]), bg.extent_mm) == pytest.approx(np.array([[0.5, 0.5]]))


def test_albedo_at_texel_centres_and_between(background) -> None:
    bg, _ = background
    height, width = bg.albedo.shape
    assert (height, width) == (200, 400)  # 50 mm x 100 mm at 4 texels per mm
    # Texel (row 7, column 11) has its centre at x = x_min + 11.5 / 4, y = y_min + 7.5 / 4.
    centre = np.array([[-40.0 + 11.5 / 4, -30.0 + 7.5 / 4, 0.0]])
    assert bg.albedo_at(centre)[0] == pytest.approx(float(bg.albedo[7, 11]), abs=1e-6)
    between = centre + np.array([[0.125, 0.125, 0.0]])
    expected = bg.albedo[7:9, 11:13].astype(np.float64).mean()
    assert bg.albedo_at(between)[0] == pytest.approx(expected, abs=1e-6)


def test_background_faces_the_cameras_and_follows_its_pose(background) -> None:
    bg, surface = background
    assert np.all(bg.mesh.face_normals[:, 2] < 0)
    v = np.asarray(bg.mesh.vertices)
    tilt_x, tilt_y = np.radians(bg.pose["tilt_x_deg"]), np.radians(bg.pose["tilt_y_deg"])
    k = bg.pose["curvature_x_per_mm"]
    dx, dy = v[:, 0] - 25.0, v[:, 1] - 0.0
    expected = 410.0 + np.tan(tilt_x) * dx + np.tan(tilt_y) * dy + 0.5 * k * (dx**2 + dy**2)
    assert np.allclose(v[:, 2], expected, atol=1e-9)
    assert np.allclose(surface.z(v[:, 0], v[:, 1]), expected, atol=1e-9)


def test_albedo_range_seed_and_structure() -> None:
    extent = (0.0, 60.0, 0.0, 40.0)
    a = make_albedo(SMALL, extent, 11)
    assert a.dtype == np.float32 and a.shape == (160, 240)
    assert a.min() == pytest.approx(0.2) and a.max() == pytest.approx(0.8)
    assert np.array_equal(a, make_albedo(SMALL, extent, 11))
    assert not np.array_equal(a, make_albedo(SMALL, extent, 12))
    # Something to match: a patch decorrelates when shifted by 1 mm (4 texels), and is not flat.
    patch = a[40:120, 40:200].astype(np.float64)
    shifted = a[40:120, 44:204].astype(np.float64)
    assert np.corrcoef(patch.ravel(), shifted.ravel())[0, 1] < 0.8
    assert patch.std() > 0.05


def test_value_noise_is_smooth_and_in_range() -> None:
    noise = value_noise(np.random.default_rng(0), (64, 96), 8.0)
    assert noise.min() >= 0.0 and noise.max() <= 1.0
    # Quintic interpolation: neighbours differ far less than the lattice values do.
    assert np.abs(np.diff(noise, axis=1)).max() < 0.3
    assert noise.std() > 0.05


def test_block_is_watertight_with_sheared_volume_and_skin_on_top() -> None:
    cfg = TissueConfig(x_mm=(-20.0, 40.0), y_mm=(-15.0, 15.0), cell_mm=2.0)
    tissue, skin = make_tissue(cfg, np.random.default_rng(2))
    mesh = tissue.mesh
    assert mesh.is_watertight and mesh.is_winding_consistent
    # The back is the skin moved 15 mm along z: the volume is area x thickness (Cavalieri).
    assert mesh.volume == pytest.approx(60.0 * 30.0 * 15.0, rel=1e-9)
    top = mesh.vertices[mesh.vertices[:, 2] < skin.z(mesh.vertices[:, 0], mesh.vertices[:, 1]) + 1.0]
    assert np.allclose(top[:, 2], tissue.skin_z_mm(top[:, 0], top[:, 1]))
    kx, ky = tissue.pose["curvature_x_per_mm"], tissue.pose["curvature_y_per_mm"]
    assert 0.0005 <= kx <= 0.001 and 0.002 <= ky <= 0.004
    assert tissue.skin_z_mm(np.array([25.0 + 10.0]), np.array([0.0]))[0] == pytest.approx(400.0 + 0.5 * kx * 100.0)


def test_heightfield_gap_is_the_tangent_plane_distance() -> None:
    field = HeightField(410.0, (0.0, 0.0), slope_x=np.tan(np.radians(10.0)))
    # A point 5 mm in front of a plane tilted by 10 degrees is 5 cos(10 deg) from it.
    gap = field.gap_mm(np.array([[3.0, 1.0, 410.0 + 3.0 * np.tan(np.radians(10.0)) - 5.0]]))
    assert gap[0] == pytest.approx(5.0 * np.cos(np.radians(10.0)))
    sheet, xs, ys = sheet_mesh(field, (0.0, 10.0), (0.0, 4.0), 3.0)
    assert len(xs) == 5 and len(ys) == 3  # cells no larger than 3 mm: 2.5 x 2 mm
    assert len(sheet.faces) == 2 * 4 * 2
    box = block_mesh(HeightField(400.0, (0.0, 0.0)), 0.5, (0.0, 10.0), (0.0, 4.0), 3.0)
    assert box.is_watertight and box.volume == pytest.approx(20.0)
