"""Varied phantoms at the extreme draws of every range: exact labels (tilted plate, posed skin) checked by an
independent float64 ray cast (every triangle's plane, trimesh's barycentric test) and Fermat's principle, inside
the rig's search range; poses refused and drawn again; the renderer's drawn settings; determinism."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import trimesh
from plate_fermat import fermat_path

from phantom.common.config import ConfigError, from_table, load_toml, resolve_preset
from phantom.generate import make_phantom
from phantom.model import Phantom
from phantom.scene_config import PhantomConfig
from render.labels.disparity import labels_for_phantom
from render.labels.refraction import PlatePlanes
from render.rig import RigConfig, load_rig
from render.scene.materials import load_scene_render_config
from render.scene.variation import (
    VariationConfig,
    disparity_problem,
    load_variation,
    search_range_check,
    vary_render_config,
)

# The ranges a varied preset draws per sample, by table; diameters are pinned through diameter_mm (spread 0).
RANGES = {
    "pose": ("working_distance_mm", "rot_x_deg", "rot_y_deg", "roll_deg"),
    "background": ("tilt_x_deg", "tilt_y_deg", "curvature_per_mm"),
    "background.relief": ("amplitude_mm", "wavelength_mm"),
    "tissue": ("curvature_x_per_mm", "curvature_y_per_mm"),
    "vessels": ("depth_mm",),
}


def varied_config(scene: str, table: dict | None = None) -> PhantomConfig:
    """A varied preset's phantom (or ``table``, a changed copy of it) with a coarse texture the labels never see."""
    path = resolve_preset(scene)
    table = copy.deepcopy(load_toml(path)["phantom"] if table is None else table)
    if "background" in table:  # a coarser sheet builds and casts faster; the labels stay exact for its mesh
        table["background"]["texture"]["px_per_mm"] = 0.5
        table["background"]["cell_mm"] = 5.0
    return from_table(PhantomConfig, table, source=str(path), section="phantom").with_source(str(path))


def pinned_config(scene: str, end: int) -> PhantomConfig:
    """The varied preset with every drawn range pinned at its low (end 0) or high (end 1) value."""
    table = copy.deepcopy(load_toml(resolve_preset(scene))["phantom"])
    pinned = 0
    for section, keys in RANGES.items():
        node = table
        for part in section.split("."):
            node = node.get(part, {})
        for key in keys:
            if key in node:
                node[key] = [node[key][end], node[key][end]]
                pinned += 1
    vessels = table["vessels"]
    middle, spread = vessels["diameter_mm"], vessels["diameter_spread_mm"]
    vessels["diameter_mm"], vessels["diameter_spread_mm"] = (middle - spread, middle + spread)[end], 0.0
    assert pinned >= 7
    return varied_config(scene, table)


def straight_hits(rig: RigConfig, view: int, pixels: np.ndarray, mesh: trimesh.Trimesh, plate: PlatePlanes | None):
    """Independent forward cast of pixel centres: Snell's law in tangential form, trimesh's float64 intersector."""
    d = np.column_stack(
        [(pixels[:, 0] - rig.cx_of(view)) / rig.focal_px, (pixels[:, 1] - rig.cy) / rig.focal_px, np.ones(len(pixels))]
    )
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    origins = np.broadcast_to(rig.camera_center_mm(view), d.shape).copy()
    if plate is not None:
        n = np.asarray(plate.normal)
        tangential = d - (d @ n)[:, None] * n
        inside = tangential / plate.ior + np.sqrt(1 - (tangential**2).sum(1) / plate.ior**2)[:, None] * n
        entry = origins + d * ((plate.z_near_mm - origins @ n) / (d @ n))[:, None]
        origins = entry + inside * (plate.thickness_mm / (inside @ n))[:, None]  # exit, going on along d
    # Every triangle's plane, then trimesh's barycentric test: the nearest hit inside a triangle.
    triangles = np.asarray(mesh.triangles, dtype=np.float64)
    normals = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    points = np.full((len(pixels), 3), np.nan)
    for k in range(len(pixels)):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.einsum("ij,ij->i", normals, triangles[:, 0] - origins[k]) / (normals @ d[k])
        candidates = np.flatnonzero(np.isfinite(t) & (t > 0))
        hits = origins[k] + t[candidates, None] * d[k]
        bary = trimesh.triangles.points_to_barycentric(triangles[candidates], hits)
        inside = np.all(bary >= -1e-9, axis=1)
        if inside.any():
            nearest = np.argmin(np.where(inside, t[candidates], np.inf))
            points[k] = hits[nearest]
    return points


def check_range(labels, rig: RigConfig) -> None:
    assert disparity_problem(labels, rig, 0.5) is None
    assert np.isfinite(labels.disp0).all() and np.isfinite(labels.disp1).all()  # the phantom fills both views


def pinned_phantom(scene: str, end: int, rig: RigConfig) -> Phantom:
    """The phantom of seed 11 of :func:`pinned_config`, its pose checked against ``rig``'s search range."""
    check = search_range_check(rig, load_scene_render_config(scene), VariationConfig())
    return make_phantom(pinned_config(scene, end), 11, accept=check)


@pytest.mark.parametrize("end", [0, 1])
def test_acrylic_extremes_labels_match_independent_cast_through_tilted_plate(end: int) -> None:
    rig = load_rig("cpu")
    phantom = pinned_phantom("acrylic_varied", end, rig)
    assert abs(phantom.slab.normal[2]) < np.cos(np.radians(15.0))  # pinned at +-15 degrees about x and y: tilted
    labels = labels_for_phantom(phantom, rig)
    check_range(labels, rig)
    plate = PlatePlanes(phantom.slab.z_near_mm, phantom.slab.z_far_mm, phantom.slab.ior, phantom.slab.normal)
    scene = trimesh.util.concatenate([phantom.background.mesh, *[v.mesh for v in phantom.vessels]])
    rows, cols = np.nonzero(labels.vessel0 > 0)
    pick = np.linspace(0, len(rows) - 1, 6).astype(int)
    pixels = np.array([[c, r] for r, c in zip(rows[pick], cols[pick], strict=True)] + [[0, 0], [255, 127], [40, 90]])
    points = straight_hits(rig, 0, pixels.astype(float), scene, plate)
    right = rig.camera_center_mm(1)
    for (col, row), point in zip(pixels, points, strict=True):
        assert labels.depth0[row, col] == pytest.approx(point[2], rel=1e-6)
        entry, _ = fermat_path(right, point, plate)
        ray = entry - right
        assert labels.disp0[row, col] == pytest.approx(col - (rig.focal_px * ray[0] / ray[2] + rig.cx_of(1)), abs=2e-4)


@pytest.mark.parametrize("end", [0, 1])
def test_hand_extremes_label_the_posed_skin_and_vessels(end: int) -> None:
    rig = load_rig("cpu")
    phantom = pinned_phantom("hand_varied", end, rig)
    labels = labels_for_phantom(phantom, rig, tissue_ior=1.4)
    check_range(labels, rig)
    # Skin labels: a straight float64 cast (trimesh) and the pinhole projection into the right camera.
    pixels = np.array([[0, 0], [255, 127], [128, 64], [30, 100], [200, 20]], dtype=float)
    points = straight_hits(rig, 0, pixels, phantom.tissue.mesh, None)
    x_right = rig.project(points, 1)[:, 0]
    for (col, row), point, xr in zip(pixels.astype(int), points, x_right, strict=True):
        assert labels.depth0[row, col] == pytest.approx(point[2], rel=1e-6)
        assert labels.disp0[row, col] == pytest.approx(col - xr, abs=1e-4)
    # The labelled skin is the drawn skin surface moved by the pose.
    cols, rows = np.meshgrid(np.arange(rig.width, dtype=float), np.arange(rig.height, dtype=float))
    rays = np.stack([(cols - rig.cx) / rig.focal_px, (rows - rig.cy) / rig.focal_px, np.ones_like(cols)], -1)
    world = (rays * labels.depth0[..., None].astype(np.float64)).reshape(-1, 3)
    matrix = phantom.pose.world_from_phantom()
    local = (world - matrix[:3, 3]) @ matrix[:3, :3]
    np.testing.assert_allclose(local[:, 2], phantom.tissue.skin_z_mm(local[:, 0], local[:, 1]), atol=0.03)
    # Vessels under the skin: left-right consistent where the label is smooth along the row.
    d0, d1 = labels.disp0_vessel.astype(np.float64), labels.disp1_vessel.astype(np.float64)
    rows, cols = np.nonzero(np.isfinite(d0))
    assert len(rows) > 100
    x_r = cols - d0[rows, cols]
    inside = (x_r >= 1) & (x_r <= rig.width - 2)
    rows, cols, x_r = rows[inside], cols[inside], x_r[inside]
    x0 = np.floor(x_r).astype(int)
    with np.errstate(invalid="ignore"):
        smooth = np.abs(d1[rows, x0] - d1[rows, x0 + 1]) < 0.02
    ok = np.isfinite(d1[rows, x0]) & np.isfinite(d1[rows, x0 + 1]) & smooth
    assert ok.sum() > 50
    back = d1[rows, x0] * (x0 + 1 - x_r) + d1[rows, x0 + 1] * (x_r - x0)
    assert np.median(np.abs(back[ok] - d0[rows, cols][ok])) < 0.01


def test_a_pose_outside_the_search_range_is_drawn_again_or_refused() -> None:
    # The tiny rig with a narrow search range: d = 7110.35 / Z - 10 < 8.5 px only for Z > 384 mm.
    tiny = load_rig("tiny")
    rig = RigConfig(**{**tiny.__dict__, "name": "narrow", "ndisp": 9})
    scene_cfg = load_scene_render_config("acrylic_varied")
    config = varied_config("acrylic_varied")
    draws = []
    for seed in range(3):
        phantom = make_phantom(config, seed, accept=search_range_check(rig, scene_cfg, VariationConfig()))
        assert disparity_problem(labels_for_phantom(phantom, rig), rig, 0.5) is None
        draws.append(phantom.pose.draw)
    assert max(draws) > 0  # some first draws were refused, a later draw of the same sequence was taken
    seed = int(np.argmax(draws))
    check = search_range_check(rig, scene_cfg, None)
    assert make_phantom(config, seed, accept=check).pose == make_phantom(config, seed, accept=check).pose
    table = load_toml(resolve_preset("acrylic_varied"))["phantom"]
    near = varied_config("acrylic_varied", {**table, "pose": {"working_distance_mm": [300.0, 300.0], "attempts": 3}})
    with pytest.raises(ConfigError, match=r"_varied.toml: seed 0: all 3 poses .* leave rig 'narrow' search"):
        make_phantom(near, 0, accept=search_range_check(rig, scene_cfg, VariationConfig()))


def test_render_variation_draws_within_ranges_and_is_seeded() -> None:
    variation = load_variation("acrylic_varied")
    base = load_scene_render_config("acrylic_varied")
    first, drawn = vary_render_config(variation, base, 5)
    again, drawn_again = vary_render_config(variation, base, 5)
    other, _ = vary_render_config(variation, base, 6)
    assert first == again and drawn == drawn_again and first != other
    assert variation.slab_roughness[0] <= first.materials.slab_roughness <= variation.slab_roughness[1]
    assert variation.exposure_level[0] <= first.camera_model.auto_level <= variation.exposure_level[1]
    assert all(variation.light_gain[0] <= g <= variation.light_gain[1] for g in first.lights.panel_gains)
    shift = np.subtract(first.lights.ring_center_mm, base.lights.ring_center_mm)
    assert abs(shift[0]) <= 60.0 and abs(shift[1]) <= 60.0 and abs(shift[2]) <= 20.0
    assert first.camera_model.noise  # the varied presets switch the sensor noise on
    assert drawn["slab_roughness"] == first.materials.slab_roughness
    # The paper's scenes have no [variation] table and render as they are.
    assert load_variation("acrylic") is None and load_variation("hand") is None
    plain = load_scene_render_config("acrylic")
    assert vary_render_config(None, plain, 5) == (plain, {})


def test_bad_variation_range_is_one_line(tmp_path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("[variation]\nslab_roughness = [0.3, 0.1]\n")
    with pytest.raises(ConfigError, match="bad.toml: key 'variation.slab_roughness' = \\(0.3, 0.1\\) is not a range"):
        load_variation(path)
    path.write_text("[variation]\nlight_gain = [0.0, 1.0]\n")
    with pytest.raises(ConfigError, match="bad.toml: key 'variation.light_gain'.*> 0.0"):
        load_variation(path)


def test_labels_must_stay_in_the_window_sdmnet_derives_from_the_rig() -> None:
    from types import SimpleNamespace

    cpu, paper = load_rig("cpu"), load_rig("paper")
    # cpu: d = 568.83 * 50 / Z - 45 gives 18.20 .. 34.00 px at 450 .. 360 mm; 8 px margin in whole levels
    assert cpu.search_window() == (8.0, 44.0)
    assert paper.search_window() == (116.0, 160.0)  # [116, 168] cut to the rig's own [0, ndisp)
    assert RigConfig(**{**cpu.__dict__, "range_mm": ()}).search_window() is None

    def labels(low: float, high: float) -> SimpleNamespace:
        disp = np.array([[low, high]], np.float32)
        return SimpleNamespace(disp0=disp, disp1=disp, disp0_vessel=None, disp1_vessel=None)

    assert disparity_problem(labels(8.0, 44.0), cpu, 0.5) is None
    reason = disparity_problem(labels(7.68, 30.0), cpu, 0.5)  # inside [0.5, 47.5], below the window
    assert reason is not None and "7.68 .. 30.00 px leave rig 'cpu' search window" in reason and "[8, 44]" in reason
    assert disparity_problem(labels(7.68, 30.0), cpu, 0.5, window_margin_px=None) is None
    assert disparity_problem(labels(7.68, 30.0), cpu, 0.5, window_margin_px=12) is None  # window [4, 48] cut to 47.5
