"""The whole phantom's pose and the background's random relief: rigid motion, the plate's tilted faces, the
relief's bounds and slope, determinism of the varied presets, and the paper's scenes left as they were."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from phantom.common.config import ConfigError, from_table, load_toml, resolve_preset
from phantom.generate import load_phantom_config, make_phantom
from phantom.heightfield import HeightField
from phantom.pose import Pose, PoseConfig, apply_pose, rotation_matrix
from phantom.relief import ReliefConfig, relief_surface
from phantom.scene_config import PhantomConfig


def varied_table(scene: str, pose: bool = True) -> dict:
    """A varied preset's [phantom] table with a coarse background (faster; its geometry is drawn the same way)."""
    table = dict(load_toml(resolve_preset(scene))["phantom"])
    if "background" in table:
        background = dict(table["background"])
        background["cell_mm"] = 5.0
        background["texture"] = {**background["texture"], "px_per_mm": 0.5}
        table["background"] = background
    if not pose:
        table.pop("pose")
    return table


def small_varied(scene: str, pose: bool = True) -> PhantomConfig:
    path = str(resolve_preset(scene))
    return from_table(PhantomConfig, varied_table(scene, pose), source=path, section="phantom").with_source(path)


def test_rotation_matches_scipy_intrinsic_order() -> None:
    # R = Ry(b) Rx(a) Rz(c): scipy's extrinsic "zxy" (z first, then x, then y, all about the fixed camera axes).
    expected = Rotation.from_euler("zxy", [33.0, -12.0, 7.5], degrees=True).as_matrix()
    np.testing.assert_allclose(rotation_matrix(-12.0, 7.5, 33.0), expected, atol=1e-14)


def test_pose_moves_pivot_to_working_distance_rigidly() -> None:
    pose = Pose(working_distance_mm=437.0, rot_x_deg=14.0, rot_y_deg=-9.0, roll_deg=120.0, pivot_mm=(25.0, 0.0, 400.0))
    np.testing.assert_allclose(pose.apply(np.array([[25.0, 0.0, 400.0]])), [[25.0, 0.0, 437.0]], atol=1e-12)
    rng = np.random.default_rng(0)
    points = rng.uniform(-100, 100, (20, 3)) + np.array([25.0, 0.0, 400.0])
    moved = pose.apply(points)
    before = np.linalg.norm(points[:, None] - points[None], axis=2)
    np.testing.assert_allclose(np.linalg.norm(moved[:, None] - moved[None], axis=2), before, atol=1e-10)
    # The phantom's normal (+z) tilts by the combined angle: cos = cos(rot_x) cos(rot_y).
    assert pose.normal()[2] == pytest.approx(np.cos(np.radians(14.0)) * np.cos(np.radians(9.0)), abs=1e-12)


def test_posed_slab_faces_are_the_planes_of_its_mesh() -> None:
    phantom = make_phantom(small_varied("acrylic_varied"), 4)
    slab, pose = phantom.slab, phantom.pose
    normal = np.asarray(slab.normal)
    heights = np.asarray(slab.mesh.vertices) @ normal
    # A box has 4 corners on each face: half the vertices at z_near, half at z_far (along the tilted normal).
    np.testing.assert_allclose(np.sort(heights)[:4], slab.z_near_mm, atol=1e-9)
    np.testing.assert_allclose(np.sort(heights)[-4:], slab.z_far_mm, atol=1e-9)
    assert slab.z_far_mm - slab.z_near_mm == pytest.approx(slab.thickness_mm, abs=1e-12)
    # The plate's centre of the near face sits at the drawn working distance.
    assert pose.apply(np.array([pose.pivot_mm]))[0, 2] == pytest.approx(pose.working_distance_mm)
    assert 360.0 <= pose.working_distance_mm <= 450.0
    # Centrelines moved with their meshes: every ring vertex still one radius from its centre point.
    vessel = phantom.vessels[0]
    centre = vessel.centerline_mm[len(vessel.centerline_mm) // 2]
    distances = np.linalg.norm(np.asarray(vessel.mesh.vertices) - centre, axis=1)
    assert distances.min() == pytest.approx(vessel.diameter_mm / 2, rel=1e-6)


def test_pose_keeps_the_unposed_phantom_and_records_itself() -> None:
    unposed = make_phantom(small_varied("acrylic_varied", pose=False), 4)
    posed = make_phantom(small_varied("acrylic_varied"), 4)
    # The pose is drawn from its own stream: the posed phantom is the unposed one, moved.
    np.testing.assert_allclose(
        posed.pose.apply(unposed.vessels[0].centerline_mm), posed.vessels[0].centerline_mm, atol=1e-9
    )
    again = apply_pose(unposed, posed.pose)
    np.testing.assert_array_equal(np.asarray(again.background.mesh.vertices), posed.background.mesh.vertices)
    payload = posed.to_json()
    assert payload["pose"]["draw"] == 0 and payload["slab"]["normal"] == list(posed.slab.normal)
    assert payload["config"]["pose"]["working_distance_mm"] == [360.0, 400.0]
    assert "pose" not in unposed.to_json() and "normal" not in unposed.to_json()["slab"]


@pytest.mark.parametrize("scene", ["acrylic_varied", "hand_varied"])
def test_varied_preset_is_deterministic_and_varies_with_the_seed(scene: str) -> None:
    config = small_varied(scene)
    first, again, other = make_phantom(config, 9), make_phantom(config, 9), make_phantom(config, 10)
    assert json.dumps(first.to_json()) == json.dumps(again.to_json())
    front = first.slab if first.slab is not None else first.tissue
    front_again = again.slab if again.slab is not None else again.tissue
    np.testing.assert_array_equal(np.asarray(front.mesh.vertices), np.asarray(front_again.mesh.vertices))
    assert first.pose != other.pose
    diameters = [v.diameter_mm for v in first.vessels + other.vessels]
    assert min(diameters) >= 1.5 and max(diameters) <= 4.0


def test_paper_scenes_have_no_pose_and_no_relief() -> None:
    for scene in ("acrylic", "hand"):
        config = load_phantom_config(scene)
        assert config.pose is None
        assert config.background is None or config.background.relief is None


def test_relief_is_bounded_pushes_back_only_and_has_the_right_slope() -> None:
    base = HeightField(414.0, (25.0, 0.0), 0.01, -0.02, 0.002, 0.002)
    cfg = ReliefConfig(amplitude_mm=(2.5, 2.5), wavelength_mm=(20.0, 60.0), waves=6)
    field = relief_surface(base, cfg, np.random.default_rng(3))
    x, y = np.meshgrid(np.linspace(-150, 200, 351), np.linspace(-180, 180, 361))
    relief = field.z(x, y) - base.z(x, y)
    assert relief.min() >= 0.0 and relief.max() <= 2.5
    assert relief.max() - relief.min() > 1.0  # a relief of a few mm, not a plane
    h = 1e-5
    gx, gy = field.gradient(x[::40, ::40], y[::40, ::40])
    fx = (field.z(x[::40, ::40] + h, y[::40, ::40]) - field.z(x[::40, ::40] - h, y[::40, ::40])) / (2 * h)
    fy = (field.z(x[::40, ::40], y[::40, ::40] + h) - field.z(x[::40, ::40], y[::40, ::40] - h)) / (2 * h)
    np.testing.assert_allclose(gx, fx, atol=1e-7)
    np.testing.assert_allclose(gy, fy, atol=1e-7)
    # Points in front of the relieved surface: the plain surface's gap is a safe (never too large) bound.
    points = np.column_stack([x.ravel()[::97], y.ravel()[::97], base.z(x.ravel()[::97], y.ravel()[::97]) - 3.0])
    assert np.all(field.gap_mm(points) <= field.z(points[:, 0], points[:, 1]) - points[:, 2])
    pose = field.pose()
    assert pose["relief"]["amplitude_mm"] == 2.5 and len(pose["relief"]["phases_rad"]) == 6


def test_bad_pose_and_relief_ranges_are_one_line() -> None:
    with pytest.raises(ConfigError, match="key 'phantom.pose.working_distance_mm' = \\(450.0, 360.0\\) is not a range"):
        from_table(
            PhantomConfig, {"pose": {"working_distance_mm": [450.0, 360.0]}}, source="bad.toml", section="phantom"
        )
    with pytest.raises(ConfigError, match="bad.toml: key 'phantom.pose.rot_x_deg' = .* allowed: >= -60.0"):
        from_table(PhantomConfig, {"pose": {"rot_x_deg": [-80.0, 0.0]}}, source="bad.toml", section="phantom")
    with pytest.raises(ConfigError, match="unknown key 'phantom.background.relief.height_mm'"):
        from_table(
            PhantomConfig, {"background": {"relief": {"height_mm": [0, 1]}}}, source="bad.toml", section="phantom"
        )
    assert PoseConfig().attempts == 20
