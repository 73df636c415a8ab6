"""Every generated phantom meets its constraints, checked on the meshes with an independent distance code.

Distances are exact point-to-triangle distances (Ericson's closest-point regions) computed here with numpy, not
by the generator's own centreline and height-field checks.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from phantom.common.config import ConfigError
from phantom.generate import load_phantom_config, make_phantom
from phantom.model import Phantom

TOL = 1e-3  # mm


def point_triangle_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Distance from points p to triangles (a, b, c), row by row; all (k, 3)."""

    def dot(u, v):
        return np.einsum("ij,ij->i", u, v)

    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = dot(ab, ap), dot(ac, ap)
    bp = p - b
    d3, d4 = dot(ab, bp), dot(ac, bp)
    cp = p - c
    d5, d6 = dot(ab, cp), dot(ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        closest = a + ab * (vb / denom)[:, None] + ac * (vc / denom)[:, None]
        regions = [
            ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), b + ((d4 - d3) / ((d4 - d3) + (d5 - d6)))[:, None] * (c - b)),
            ((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + (d2 / (d2 - d6))[:, None] * ac),
            ((d6 >= 0) & (d5 <= d6), c),
            ((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + (d1 / (d1 - d3))[:, None] * ab),
            ((d3 >= 0) & (d4 <= d3), b),
            ((d1 <= 0) & (d2 <= 0), a),
        ]
        # Later entries take precedence, in Ericson's order: vertex A, B, edge AB, C, AC, BC, then the face.
        for mask, point in regions:
            closest = np.where(mask[:, None], point, closest)
    return np.linalg.norm(p - closest, axis=1)


def mesh_distance(points: np.ndarray, mesh: trimesh.Trimesh, reach: float) -> np.ndarray:
    """Distance from each point to the mesh surface, exact where it is below ``reach`` (else inf or more).

    The closest surface point is no further than the nearest vertex (distance n), so its triangle has its
    centroid within n + (the triangle's largest centroid-to-corner distance s). Triangles are grouped by s (the
    caps' fans are much larger than the side strips); in a group, points with n - 2 s >= reach are skipped.
    """
    triangles = np.asarray(mesh.triangles)
    centroids = triangles.mean(axis=1)
    sizes = np.linalg.norm(triangles - centroids[:, None], axis=2).max(axis=1)
    nearest_vertex = cKDTree(mesh.vertices).query(points)[0]
    result = np.full(len(points), np.inf)
    split = 2.0 * float(np.median(sizes))
    for group in (np.flatnonzero(sizes <= split), np.flatnonzero(sizes > split)):
        if len(group) == 0:
            continue
        size = float(sizes[group].max())
        todo = np.flatnonzero(nearest_vertex - 2.0 * size < reach)
        if len(todo) == 0:
            continue
        near = cKDTree(centroids[group]).query_ball_point(points[todo], nearest_vertex[todo] + size + 1e-9)
        counts = np.array([len(n) for n in near])
        if counts.sum() == 0:
            continue
        rows = np.repeat(todo, counts)
        t = triangles[group[np.concatenate([np.asarray(n, dtype=np.intp) for n in near if n])]]
        np.minimum.at(result, rows, point_triangle_distance(points[rows], t[:, 0], t[:, 1], t[:, 2]))
    return result


def test_point_triangle_distance_against_a_box() -> None:
    box = trimesh.creation.box(extents=[2.0, 4.0, 6.0])
    points = np.array([[3.0, 0.0, 0.0], [2.0, 3.0, 0.0], [2.0, 3.0, 4.0], [0.5, 0.0, 0.0], [0.0, 0.0, -3.5]])
    expected = [2.0, np.hypot(1.0, 1.0), np.sqrt(3.0), 0.5, 0.5]
    assert mesh_distance(points, box, 10.0) == pytest.approx(expected)


def assert_constraints(phantom: Phantom, stride: int = 1) -> None:
    """Check the promised constraints on the meshes of a phantom (distances from every ``stride``-th vertex)."""
    cfg = phantom.config
    assert phantom.vessels, "no vessels"
    assert [v.id for v in phantom.vessels] == list(range(1, len(phantom.vessels) + 1))
    for vessel in phantom.vessels:
        mesh = vessel.mesh
        assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
        assert mesh.body_count == 1
        v = np.asarray(mesh.vertices)[::stride]
        assert v[:, 0].min() >= cfg.region_x_mm[0] - TOL and v[:, 0].max() <= cfg.region_x_mm[1] + TOL
        assert v[:, 1].min() >= cfg.region_y_mm[0] - TOL and v[:, 1].max() <= cfg.region_y_mm[1] + TOL
        if phantom.slab is not None:
            z_far = phantom.slab.mesh.bounds[1, 2]
            assert v[:, 2].min() - z_far >= cfg.clearance_mm - TOL
        if phantom.background is not None:
            d = mesh_distance(v, phantom.background.mesh, cfg.clearance_mm + 1.0)
            assert d.min() >= cfg.clearance_mm - TOL, d.min()
            bg = np.asarray(phantom.background.mesh.vertices)[::stride]
            d = mesh_distance(bg, mesh, cfg.clearance_mm + 1.0)
            assert d.min() >= cfg.clearance_mm - TOL, d.min()
        if phantom.tissue is not None:
            skin = phantom.tissue.skin_z_mm
            assert np.all(phantom.tissue.mesh.contains(v[::7]))
            # Every vertex here: a strided subset can miss a ring's top (with 21 segments and stride 3 the nearest
            # sampled vertex is 26 degrees off the top, 0.15 mm deeper for a 3 mm tube).
            every = np.asarray(mesh.vertices)
            depth = every[:, 2] - skin(every[:, 0], every[:, 1])
            low, high = cfg.vessels.depth_mm
            assert depth.min() >= low - 0.05, depth.min()
            assert depth.min() <= high + 0.05
            d = mesh_distance(v, phantom.tissue.mesh, low + 1.0)
            assert d.min() >= min(cfg.clearance_mm, low) - 0.05
    for i, a in enumerate(phantom.vessels):
        for b in phantom.vessels[i + 1 :]:
            for p, q in ((a, b), (b, a)):
                d = mesh_distance(np.asarray(p.mesh.vertices)[::stride], q.mesh, cfg.vessels.spacing_mm + 1.0)
                assert d.min() >= cfg.vessels.spacing_mm - TOL, (p.id, q.id, d.min())


@pytest.mark.parametrize("scene", ["acrylic", "hand"])
@pytest.mark.parametrize("seed", [0, 7])
def test_default_scenes_meet_every_constraint(scene: str, seed: int) -> None:
    phantom = make_phantom(load_phantom_config(scene), seed)
    assert_constraints(phantom)
    if scene == "acrylic":
        assert phantom.slab.mesh.extents[2] == pytest.approx(0.5)
        assert phantom.slab.z_far_mm - phantom.slab.z_near_mm == pytest.approx(0.5)
    else:
        assert phantom.slab is None and phantom.background is None
        diameters = [v.diameter_mm for v in phantom.vessels]
        assert min(diameters) >= 2.0 and max(diameters) <= 4.0


def test_unbranched_vessels_have_volume_pi_r2_l_and_radius_on_the_centreline() -> None:
    cfg = load_phantom_config("acrylic")
    cfg = dataclasses.replace(cfg, vessels=dataclasses.replace(cfg.vessels, branches_max=0))
    phantom = make_phantom(cfg, 3)
    for vessel in phantom.vessels:
        line = vessel.centerline_mm
        length = np.linalg.norm(np.diff(line, axis=0), axis=1).sum()
        assert vessel.mesh.volume == pytest.approx(np.pi * 1.75**2 * length, rel=0.01)
        fine = line[:-1, None] + np.linspace(0, 1, 50, endpoint=False)[None, :, None] * np.diff(line, axis=0)[:, None]
        distance = cKDTree(np.concatenate([fine.reshape(-1, 3), line[-1:]])).query(vessel.mesh.vertices)[0]
        assert np.all(np.abs(distance - 1.75) <= 0.02), (distance.min(), distance.max())
        # Bounded curvature: the discrete radius of curvature stays above the configured minimum.
        a, b, c = line[:-2], line[1:-1], line[2:]
        area2 = np.linalg.norm(np.cross(b - a, c - b), axis=1)
        with np.errstate(divide="ignore"):
            radius = (
                np.linalg.norm(b - a, axis=1)
                * np.linalg.norm(c - b, axis=1)
                * np.linalg.norm(c - a, axis=1)
                / (2 * area2)
            )
        assert radius.min() >= cfg.vessels.min_radius_of_curvature_mm > 4 * 1.75


def scene_configs(scene: str):
    """Configs drawn over the documented ranges, around the scene's preset."""
    base = load_phantom_config(scene)

    @st.composite
    def draw(draw):
        depth_low = draw(st.floats(base.clearance_mm, 2.0))
        length_low = draw(st.floats(30.0, 50.0))
        vessels = dataclasses.replace(
            base.vessels,
            count=draw(st.integers(1, 3)),
            diameter_mm=draw(st.floats(2.5, 3.5)),
            diameter_spread_mm=draw(st.floats(0.0, 0.5)),
            length_mm=(length_low, length_low + draw(st.floats(0.0, 30.0))),
            depth_mm=(depth_low, depth_low + draw(st.floats(0.0, 1.5))),
            tilt_max_deg=draw(st.floats(0.0, 5.0)),
            wiggle_mm=draw(st.floats(0.0, 5.0)),
            spacing_mm=draw(st.floats(0.3, 2.0)),
            segments_around=draw(st.integers(12, 32)),
            branches_max=draw(st.integers(0, 2)),
            branch_probability=draw(st.floats(0.0, 1.0)),
        )
        changes = {"vessels": vessels, "clearance_mm": base.clearance_mm}
        if base.background is not None:
            tilt = draw(st.floats(0.0, 2.0))
            changes["background"] = dataclasses.replace(
                base.background,
                tilt_x_deg=(-tilt, tilt),
                tilt_y_deg=(-tilt, tilt),
                curvature_per_mm=(0.0, draw(st.floats(0.0, 0.002))),
                texture=dataclasses.replace(base.background.texture, px_per_mm=1.0),
            )
        return dataclasses.replace(base, **changes), draw(st.integers(0, 2**31 - 1))

    return draw()


@pytest.mark.slow
@pytest.mark.parametrize("scene", ["acrylic", "hand"])
def test_property_every_phantom_meets_its_constraints(scene: str) -> None:
    placed: list[int] = []

    # The scene's own preset at seed 0 is always among the cases, so a run in which every drawn layout fails
    # still checks one placed phantom; the count below makes sure of it.
    @settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(scene_configs(scene))
    @example((load_phantom_config(scene), 0))
    def check(case) -> None:
        config, seed = case
        try:
            phantom = make_phantom(config, seed)
        except ConfigError as exc:
            # A layout that cannot be found must say so in one line; it may not hide a broken constraint.
            assert "cannot place" in str(exc) and "\n" not in str(exc)
            return
        assert_constraints(phantom, stride=3)
        placed.append(seed)

    check()
    assert placed, "no drawn layout could be placed: the constraints were never checked"
