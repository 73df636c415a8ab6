"""Exact labels, each checked against an independent computation (hand formulas, scipy root finding, a brute
float64 ray cast with trimesh's own triangle intersector)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.optimize import brentq

from phantom.common.config import ConfigError
from render.labels.disparity import compute_labels, labels_for_phantom
from render.labels.raycast import BruteIntersector, SurfaceSet
from render.labels.refraction import PlatePlanes
from render.rig import RigConfig, load_rig


def plane_mesh(z_mm: float, half: float = 2000.0, normal: np.ndarray | None = None) -> trimesh.Trimesh:
    """Two triangles spanning a large square around the z axis; tilted to ``normal . X = normal . (0, 0, z)``."""
    corners = np.array([[-half, -half], [half, -half], [half, half], [-half, half]], dtype=float)
    if normal is None:
        z = np.full(4, z_mm)
    else:  # solve normal . (x, y, z) = normal_z * z_mm for z
        z = z_mm - (normal[0] * corners[:, 0] + normal[1] * corners[:, 1]) / normal[2]
    vertices = np.column_stack([corners, z])
    return trimesh.Trimesh(vertices, [[0, 2, 1], [0, 3, 2]], process=False)


def box_mesh(center: tuple[float, float, float], extents: tuple[float, float, float]) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=extents, transform=trimesh.transformations.translation_matrix(center))


def pixel_grid(rig: RigConfig) -> tuple[np.ndarray, np.ndarray]:
    return np.meshgrid(np.arange(rig.width, dtype=float), np.arange(rig.height, dtype=float))


def test_fronto_parallel_plane_matches_fb_over_z() -> None:
    rig = load_rig("tiny")
    z = 407.0
    labels = compute_labels(rig, [(plane_mesh(z), 0)])
    expected = rig.focal_px * rig.baseline_mm / z - rig.doffs  # by hand: 142.207 * 50 / 407 - 10
    for disp, depth in ((labels.disp0, labels.depth0), (labels.disp1, labels.depth1)):
        np.testing.assert_allclose(disp, expected, atol=1e-3)
        np.testing.assert_allclose(depth, z, rtol=1e-6)
    np.testing.assert_allclose(labels.dy0, 0.0, atol=1e-9)
    assert labels.vessel0.dtype == np.uint8 and not labels.vessel0.any()
    # Visible everywhere; out of the other frame where x -/+ d leaves [-0.5, W - 0.5].
    cols, _ = pixel_grid(rig)
    np.testing.assert_array_equal(labels.mask0nocc, np.where(cols - expected >= -0.5, 255, 0))
    np.testing.assert_array_equal(labels.mask1nocc, np.where(cols + expected <= rig.width - 0.5, 255, 0))
    assert labels.disparity_range() == pytest.approx((expected, expected), abs=1e-3)


def test_no_hit_is_inf() -> None:
    rig = load_rig("tiny")
    labels = compute_labels(rig, [(box_mesh((0, 0, 400), (20, 20, 5)), 2)])
    hit = np.isfinite(labels.disp0)
    assert 0 < hit.sum() < hit.size
    assert np.all(np.isinf(labels.depth0[~hit])) and np.all(labels.mask0nocc[~hit] == 0)
    assert np.all(labels.vessel0[hit] == 2) and np.all(labels.vessel0[~hit] == 0)


def test_tilted_plane_matches_hand_ray_plane_intersection() -> None:
    rig = RigConfig(name="t", width=48, height=24, focal_px=150.0, cx=23.5, cy=11.5, baseline_mm=40.0, doffs=6.0)
    normal = np.array([0.3, -0.2, -1.0])
    normal /= np.linalg.norm(normal)
    z0 = 380.0
    labels = compute_labels(rig, [(plane_mesh(z0, normal=normal), 0)])
    cols, rows = pixel_grid(rig)
    rays = np.stack([(cols - rig.cx) / rig.focal_px, (rows - rig.cy) / rig.focal_px, np.ones_like(cols)], -1)
    t = (normal[2] * z0) / (rays @ normal)  # plane: normal . X = normal . (0, 0, z0)
    points = rays * t[..., None]
    x_right = rig.focal_px * (points[..., 0] - rig.baseline_mm) / points[..., 2] + rig.cx + rig.doffs
    np.testing.assert_allclose(labels.disp0, cols - x_right, atol=1e-3)
    np.testing.assert_allclose(labels.depth0, points[..., 2], rtol=1e-6)
    # Right view: rays from (b, 0, 0) through pixel centres with cx + doffs.
    rays_r = np.stack(
        [(cols - rig.cx - rig.doffs) / rig.focal_px, (rows - rig.cy) / rig.focal_px, np.ones_like(cols)], -1
    )
    center = np.array([rig.baseline_mm, 0, 0])
    t_r = (normal[2] * z0 - center @ normal) / (rays_r @ normal)
    points_r = center + rays_r * t_r[..., None]
    x_left = rig.focal_px * points_r[..., 0] / points_r[..., 2] + rig.cx
    np.testing.assert_allclose(labels.disp1, x_left - cols, atol=1e-3)


def plate_disparity_by_hand(rig: RigConfig, col: float, row: float, z_mm: float, plate: PlatePlanes) -> float:
    """Disparity of a left pixel seeing a plane at z_mm through a plate, by the closed form and brentq.

    Forward (closed form): a ray with air angle theta crosses the plate at theta_t = asin(sin(theta) / n), so it
    reaches radius (z - t) tan(theta) + t tan(theta_t) from the axis at the plane. Inverse: brentq in theta for
    the right camera (a different parametrisation from the code's Newton in tan(theta)).
    """
    n, thick = plate.ior, plate.thickness_mm
    lateral = np.array([(col - rig.cx) / rig.focal_px, (row - rig.cy) / rig.focal_px])
    tan_theta = np.linalg.norm(lateral)
    theta = np.arctan(tan_theta)
    radius = (z_mm - thick) * tan_theta + thick * np.tan(np.arcsin(np.sin(theta) / n))
    point = lateral / tan_theta * radius if tan_theta > 0 else np.zeros(2)
    rel = point - [rig.baseline_mm, 0.0]
    rho = np.linalg.norm(rel)

    def reach(angle: float) -> float:
        return (z_mm - thick) * np.tan(angle) + thick * np.tan(np.arcsin(np.sin(angle) / n)) - rho

    angle = brentq(reach, 0.0, np.pi / 2 - 1e-6, xtol=1e-15, rtol=1e-15)
    x_right = rig.cx + rig.doffs + rig.focal_px * np.tan(angle) * rel[0] / rho
    return col - x_right


def test_thick_plate_matches_closed_form_and_shifts_several_px() -> None:
    rig = RigConfig(name="t", width=40, height=20, focal_px=1000.0, cx=19.5, cy=9.5, baseline_mm=50.0, doffs=0.0)
    plate = PlatePlanes(z_near_mm=100.0, z_far_mm=120.0, ior=1.5)
    z = 200.0
    labels = compute_labels(rig, [(plane_mesh(z), 0)], plate=plate)
    straight = rig.focal_px * rig.baseline_mm / z - rig.doffs
    for col, row in [(0, 0), (19, 9), (39, 19), (7, 15)]:
        by_hand = plate_disparity_by_hand(rig, col, row, z, plate)
        assert labels.disp0[row, col] == pytest.approx(by_hand, abs=1e-4)
        assert labels.disp0[row, col] - straight > 3.0  # the plate makes the plane look closer
    np.testing.assert_allclose(labels.depth0, z, rtol=1e-6)
    # Near the axis the shift is the apparent-depth one: Z' = Z - t (1 - 1 / n).
    apparent = rig.focal_px * rig.baseline_mm / (z - plate.thickness_mm * (1 - 1 / plate.ior))
    assert labels.disp0[9, 19] - straight == pytest.approx(apparent - straight, rel=0.05)


def test_paper_plate_shift_is_about_005_px() -> None:
    paper = load_rig("paper")
    rig = RigConfig(name="crop", width=32, height=16, focal_px=paper.focal_px, cx=15.5, cy=7.5, doffs=0.0)
    plate = PlatePlanes(z_near_mm=400.0, z_far_mm=400.5, ior=1.484)
    z = 410.0
    labels = compute_labels(rig, [(plane_mesh(z), 0)], plate=plate)
    straight = rig.focal_px * rig.baseline_mm / z
    shift = labels.disp0 - straight
    assert np.all((shift > 0.04) & (shift < 0.07))
    for col, row in [(0, 0), (31, 15), (16, 4)]:
        assert labels.disp0[row, col] == pytest.approx(plate_disparity_by_hand(rig, col, row, z, plate), abs=1e-5)


def bilinear(image: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    x1, y1 = np.minimum(x0 + 1, image.shape[1] - 1), np.minimum(y0 + 1, image.shape[0] - 1)
    return (
        image[y0, x0] * (1 - fx) * (1 - fy)
        + image[y0, x1] * fx * (1 - fy)
        + image[y1, x0] * (1 - fx) * fy
        + image[y1, x1] * fx * fy
    )


@pytest.mark.parametrize("plate", [None, PlatePlanes(z_near_mm=300.0, z_far_mm=306.0, ior=1.5)])
def test_left_right_consistency_with_occluding_box(plate: PlatePlanes | None) -> None:
    rig = RigConfig(name="t", width=96, height=48, focal_px=200.0, cx=47.5, cy=23.5, baseline_mm=50.0, doffs=10.0)
    scene = [(plane_mesh(420.0), 0), (box_mesh((10.0, 0.0, 380.0), (40.0, 30.0, 20.0)), 1)]
    labels = compute_labels(rig, scene, plate=plate)
    assert (labels.mask0nocc == 128).sum() > 20 and (labels.mask1nocc == 128).sum() > 20
    rows, cols = np.nonzero(labels.mask0nocc == 255)
    x_r = cols - labels.disp0[rows, cols]
    y_r = rows + labels.dy0[rows, cols]
    x0, y0 = np.clip(np.floor(x_r).astype(int), 0, rig.width - 2), np.clip(np.floor(y_r).astype(int), 0, rig.height - 2)
    # Only where the 2x2 neighbourhood in the right view shows the same surface (interpolation is exact there).
    ids = labels.vessel0[rows, cols]
    same = np.ones(len(rows), dtype=bool)
    for dy in (0, 1):
        for dx in (0, 1):
            same &= labels.vessel1[y0 + dy, x0 + dx] == ids
            same &= np.isfinite(labels.disp1[y0 + dy, x0 + dx])
    assert same.sum() > 0.8 * len(rows)
    back = bilinear(labels.disp1.astype(np.float64), np.clip(x_r, 0, rig.width - 1), np.clip(y_r, 0, rig.height - 1))
    np.testing.assert_allclose(back[same], labels.disp0[rows, cols][same], atol=0.01)
    if plate is not None:
        assert np.abs(labels.dy0[rows, cols]).max() > 1e-3  # the plate does bend rows a little


def segment_blocked(start: np.ndarray, end: np.ndarray, mesh: trimesh.Trimesh, tol: float = 1e-3) -> np.ndarray:
    """Brute visibility: does any triangle cut the open segment start -> end (short of end by tol)?

    Independent of the code under test: a float64 line-triangle test via signed tetrahedron volumes.
    """
    tri = np.asarray(mesh.triangles)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    length = np.linalg.norm(end - start, axis=1, keepdims=True)
    end = end - (end - start) / length * tol
    blocked = np.zeros(len(start), dtype=bool)
    for k in range(len(start)):
        p, q = start[k], end[k]

        def vol(x, y, z, w):
            return np.einsum("ij,ij->i", np.cross(y - x, z - x), w - x)

        s1, s2 = vol(a, b, c, np.broadcast_to(p, a.shape)), vol(a, b, c, np.broadcast_to(q, a.shape))
        e1 = vol(np.broadcast_to(p, a.shape), np.broadcast_to(q, a.shape), a, b)
        e2 = vol(np.broadcast_to(p, a.shape), np.broadcast_to(q, a.shape), b, c)
        e3 = vol(np.broadcast_to(p, a.shape), np.broadcast_to(q, a.shape), c, a)
        crosses = (np.sign(s1) != np.sign(s2)) & (np.sign(e1) == np.sign(e2)) & (np.sign(e2) == np.sign(e3))
        blocked[k] = bool(crosses.any())
    return blocked


def test_occlusion_mask_matches_brute_float64_visibility_cast() -> None:
    rig = RigConfig(name="t", width=48, height=24, focal_px=90.0, cx=23.5, cy=11.5, baseline_mm=50.0, doffs=5.0)
    plane = plane_mesh(420.0)
    box = box_mesh((5.0, 0.0, 370.0), (50.0, 40.0, 30.0))
    labels = compute_labels(rig, [(plane, 0), (box, 4)])
    both = trimesh.util.concatenate([plane, box])
    cols, rows = pixel_grid(rig)
    views = ((0, labels.disp0, labels.depth0, labels.mask0nocc), (1, labels.disp1, labels.depth1, labels.mask1nocc))
    for view, disp, depth, mask in views:
        # Rebuild each labelled point from its straight camera ray and depth, then test the segment to the
        # other camera against every triangle.
        rays = np.stack(
            [(cols - rig.cx_of(view)) / rig.focal_px, (rows - rig.cy) / rig.focal_px, np.ones_like(cols)], -1
        )
        points = (rig.camera_center_mm(view) + rays * depth[..., None]).reshape(-1, 3)
        finite = np.flatnonzero(np.isfinite(points[:, 2]))
        other = np.broadcast_to(rig.camera_center_mm(1 - view), (len(finite), 3))
        blocked = segment_blocked(other, points[finite], both)
        x_other = cols.ravel()[finite] + (-1 if view == 0 else 1) * disp.ravel()[finite]
        inside = (x_other >= -0.5) & (x_other <= rig.width - 0.5)
        expected = np.zeros(points.shape[0], dtype=np.uint8)
        expected[finite[inside]] = np.where(blocked[inside], 128, 255)
        np.testing.assert_array_equal(mask.ravel(), expected)
        assert (expected == 128).sum() >= 15 and (expected == 255).sum() > 500


def test_brute_fallback_caster_agrees_with_embree() -> None:
    mesh = trimesh.util.concatenate([plane_mesh(420.0), box_mesh((5.0, 0.0, 370.0), (50.0, 40.0, 30.0))])
    rig = load_rig("tiny")
    origins, dirs = (a.reshape(-1, 3) for a in rig.pixel_rays(1))
    surfaces = SurfaceSet([(mesh, 0)])
    brute = BruteIntersector(surfaces.mesh)
    embree_t, _ = surfaces.first_hit(origins, dirs, np.full(len(origins), np.inf))
    surfaces.intersector = brute
    brute_t, _ = surfaces.first_hit(origins, dirs, np.full(len(origins), np.inf))
    np.testing.assert_allclose(brute_t, embree_t, rtol=1e-9)
    assert np.isfinite(brute_t).all()


def test_box_ids_and_depth_on_its_front_face() -> None:
    rig = load_rig("tiny")
    box = box_mesh((0.0, 0.0, 380.0), (60.0, 40.0, 10.0))  # front face at z = 375
    labels = compute_labels(rig, [(plane_mesh(420.0), 0), (box, 7)])
    cols, rows = pixel_grid(rig)
    x = (cols - rig.cx) / rig.focal_px * 375.0
    y = (rows - rig.cy) / rig.focal_px * 375.0
    front = (np.abs(x) < 29.9) & (np.abs(y) < 19.9)
    assert front.sum() > 50
    assert np.all(labels.vessel0[front] == 7)
    np.testing.assert_allclose(labels.depth0[front], 375.0, rtol=1e-6)
    # Outside the front face on one side: the ray only moves further out towards the back face at z = 385.
    clear = (np.abs(x) > 30.1) | (np.abs(y) > 20.1)
    np.testing.assert_allclose(labels.depth0[clear], 420.0, rtol=1e-6)
    assert np.all(labels.vessel0[clear] == 0)


def test_hidden_surface_disparity_behind_an_opaque_front() -> None:
    rig = load_rig("tiny")
    skin = plane_mesh(400.0)
    vessel = box_mesh((0.0, 0.0, 404.0), (30.0, 10.0, 4.0))  # top at z = 402
    labels = compute_labels(rig, [(skin, 0)], hidden=[(vessel, 3)])
    np.testing.assert_allclose(labels.depth0, 400.0)
    top = rig.focal_px * rig.baseline_mm / 402.0 - rig.doffs
    cols, rows = pixel_grid(rig)
    x = (cols - rig.cx) / rig.focal_px * 402.0
    y = (rows - rig.cy) / rig.focal_px * 402.0
    over = (np.abs(x) < 14.9) & (np.abs(y) < 4.9)
    assert over.sum() > 10
    np.testing.assert_allclose(labels.disp0_vessel[over], top, atol=1e-3)
    assert np.all(labels.hidden0[over] == 3)
    far = (np.abs(x) > 16) | (np.abs(y) > 6)
    assert np.all(np.isinf(labels.disp0_vessel[far])) and np.all(labels.hidden0[far] == 0)


def test_bad_plate_is_one_line() -> None:
    with pytest.raises(ConfigError, match="z_near_mm.*> 0"):
        PlatePlanes(z_near_mm=-1.0, z_far_mm=2.0)
    with pytest.raises(ValueError, match="greater than"):
        PlatePlanes(z_near_mm=5.0, z_far_mm=4.0)


def test_vessel_under_flat_skin_refracts_like_the_closed_form() -> None:
    rig = RigConfig(name="t", width=48, height=24, focal_px=300.0, cx=23.5, cy=11.5, baseline_mm=50.0, doffs=20.0)
    skin = plane_mesh(400.0)
    vessel = box_mesh((0.0, 0.0, 404.0), (40.0, 20.0, 4.0))  # top 2 mm under the skin
    labels = compute_labels(rig, [(skin, 0)], hidden=[(vessel, 2)], hidden_ior=1.4)
    # A flat interface with the point 2 mm inside is the plate case with the point on the plate's far face.
    equivalent = PlatePlanes(z_near_mm=400.0, z_far_mm=402.0, ior=1.4)
    checked = 0
    for col, row in [(23, 11), (12, 6), (35, 17), (30, 9)]:
        if np.isfinite(labels.disp0_vessel[row, col]):
            by_hand = plate_disparity_by_hand(rig, col, row, 402.0, equivalent)
            assert labels.disp0_vessel[row, col] == pytest.approx(by_hand, abs=1e-4)
            checked += 1
    assert checked == 4
    # Near the axis the vessel looks shallower by 2 mm (1 - 1 / n), as through a plate.
    fb = rig.focal_px * rig.baseline_mm
    assert labels.disp0_vessel[11, 23] + rig.doffs - fb / 402.0 == pytest.approx(
        fb / (402.0 - 2.0 * (1 - 1 / 1.4)) - fb / 402.0, rel=0.1
    )


def test_vessel_under_curved_skin_is_left_right_consistent() -> None:
    rig = RigConfig(name="t", width=64, height=32, focal_px=250.0, cx=31.5, cy=15.5, baseline_mm=50.0, doffs=20.0)
    xs, ys = np.linspace(-120, 170, 59), np.linspace(-70, 70, 29)
    grid_x, grid_y = np.meshgrid(xs, ys)
    grid_z = 400.0 + 0.5 * (0.002 * (grid_x - 25.0) ** 2 + 0.004 * grid_y**2)
    skin = trimesh.Trimesh(
        np.column_stack([grid_x.ravel(), grid_y.ravel(), grid_z.ravel()]),
        [
            face
            for j in range(len(ys) - 1)
            for i in range(len(xs) - 1)
            for face in (
                [j * len(xs) + i, (j + 1) * len(xs) + i + 1, j * len(xs) + i + 1],
                [j * len(xs) + i, (j + 1) * len(xs) + i, (j + 1) * len(xs) + i + 1],
            )
        ],
        process=False,
    )
    vessel = box_mesh((25.0, 5.0, 404.0), (80.0, 30.0, 4.0))  # flat top ~2 mm under the skin
    labels = compute_labels(rig, [(skin, 0)], hidden=[(vessel, 1)], hidden_ior=1.4)
    d0, d1 = labels.disp0_vessel.astype(np.float64), labels.disp1_vessel.astype(np.float64)
    rows, cols = np.nonzero(np.isfinite(d0))
    x_r = cols - d0[rows, cols]
    inside = (x_r >= 1) & (x_r <= rig.width - 2)
    rows, cols, x_r = rows[inside], cols[inside], x_r[inside]
    x0 = np.floor(x_r).astype(int)
    ok = np.isfinite(d1[rows, x0]) & np.isfinite(d1[rows, x0 + 1])
    # The curved skin bends rows a little (dy != 0): compare only where disparity hardly changes along y.
    up, down = d0[np.maximum(rows - 1, 0), cols], d0[np.minimum(rows + 1, rig.height - 1), cols]
    ok &= (np.abs(up - d0[rows, cols]) < 0.01) & (np.abs(down - d0[rows, cols]) < 0.01)
    assert ok.sum() > 100
    back = d1[rows, x0] * (x0 + 1 - x_r) + d1[rows, x0 + 1] * (x_r - x0)
    np.testing.assert_allclose(back[ok], d0[rows, cols][ok], atol=0.01)


def _first_phantom(scene: str):
    """The real phantom generator's first seed (of 0..19) that places every vessel of the scene preset."""
    generate = pytest.importorskip("phantom.generate")
    config = generate.load_phantom_config(scene)
    for seed in range(20):
        try:
            return generate.make_phantom(config, seed)
        except ConfigError:
            continue
    pytest.skip(f"no seed in 0..19 builds the {scene} phantom")


def test_real_acrylic_phantom_labels_on_the_tiny_rig() -> None:
    phantom = _first_phantom("acrylic")
    rig = load_rig("tiny")
    labels = labels_for_phantom(phantom, rig)
    finite = np.isfinite(labels.disp0)
    assert finite.all()  # the background fills the view
    assert np.all((labels.disp0 > 0) & (labels.disp0 < rig.ndisp))
    assert set(np.unique(labels.vessel0)) <= {0} | {v.id for v in phantom.vessels}
    assert (labels.vessel0 > 0).sum() > 20
    # The 0.5 mm slab makes every point look closer by t (1 - 1/n): a small positive excess over f b / Z - doffs.
    slab = phantom.slab
    excess = labels.disp0 - rig.calib().disparity_from_depth(labels.depth0)
    predicted = rig.focal_px * rig.baseline_mm * slab.thickness_mm * (1 - 1 / slab.ior) / labels.depth0**2
    np.testing.assert_allclose(excess, predicted, rtol=0.1, atol=5e-4)


def test_real_hand_phantom_labels_the_skin_and_the_vessels_under_it() -> None:
    phantom = _first_phantom("hand")
    rig = load_rig("tiny")
    labels = labels_for_phantom(phantom, rig, tissue_ior=1.4)
    cols, rows = pixel_grid(rig)
    rays = np.stack([(cols - rig.cx) / rig.focal_px, (rows - rig.cy) / rig.focal_px, np.ones_like(cols)], -1)
    points = rays * labels.depth0[..., None].astype(np.float64)
    skin_z = phantom.tissue.skin_z_mm(points[..., 0], points[..., 1])
    np.testing.assert_allclose(labels.depth0, skin_z, atol=0.02)  # the mesh is a fine tessellation of skin_z
    under = np.isfinite(labels.disp0_vessel)
    assert under.sum() > 10
    assert np.all(labels.disp0_vessel[under] < labels.disp0[under])  # vessels lie deeper than the skin
    assert np.all(labels.vessel0[under] > 0) and np.all(labels.vessel0[~under] == 0)
