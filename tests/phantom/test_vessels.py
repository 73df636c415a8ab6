"""Tube sweep, spline paths, curvature and the union of a tree, against analytic values."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from phantom.vessels import polyline_length, radius_of_curvature, smooth_path, sweep_tube, union_tree


def distance_to_polyline(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Brute-force distance from each point to the nearest segment of a polyline."""
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.einsum("nmk,mk->nm", points[:, None, :] - a[None], ab) / np.einsum("mk,mk->m", ab, ab)
    nearest = a[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]
    return np.linalg.norm(points[:, None, :] - nearest, axis=2).min(axis=1)


def wavy_line(step: float = 0.5) -> np.ndarray:
    x = np.linspace(0.0, 80.0, 6)
    control = np.column_stack([x, 4.0 * np.sin(x / 12.0), 405.0 + 0.03 * x])
    return smooth_path(control, step)


def test_straight_tube_volume_and_area_match_the_inscribed_polygon() -> None:
    line = np.column_stack([np.linspace(0, 60, 121), np.zeros(121), np.full(121, 400.0)])
    tube = sweep_tube(line, 1.75, 48)
    assert tube.is_watertight and tube.is_winding_consistent
    polygon_area = 0.5 * 48 * 1.75**2 * np.sin(2 * np.pi / 48)
    assert tube.volume == pytest.approx(polygon_area * 60.0, rel=1e-9)
    assert tube.volume == pytest.approx(np.pi * 1.75**2 * 60.0, rel=0.01)


def test_curved_tube_is_watertight_with_volume_pi_r2_l_and_radius_1_75() -> None:
    line = wavy_line()
    tube = sweep_tube(line, 1.75, 48)
    assert tube.is_watertight and tube.is_winding_consistent and tube.volume > 0
    assert tube.volume == pytest.approx(np.pi * 1.75**2 * polyline_length(line), rel=0.01)
    distance = distance_to_polyline(np.asarray(tube.vertices), line)
    assert np.all(np.abs(distance - 1.75) <= 0.02), (distance.min(), distance.max())


def test_normals_point_outwards() -> None:
    line = wavy_line()
    tube = sweep_tube(line, 1.75, 32)
    centres = np.asarray(tube.triangles_center)
    # Moving a face centre along its normal takes it further from the centreline.
    out = distance_to_polyline(centres + 0.1 * tube.face_normals, line)
    inside = distance_to_polyline(centres - 0.1 * tube.face_normals, line)
    assert np.all(out > inside)


def test_smooth_path_passes_through_control_points_with_even_steps() -> None:
    control = np.array([[0.0, 0.0], [20.0, 5.0], [40.0, -3.0], [60.0, 0.0]])
    path = smooth_path(control, 0.5)
    assert np.allclose(path[0], control[0]) and np.allclose(path[-1], control[-1])
    assert (
        distance_to_polyline(
            np.column_stack([control, np.zeros(4)]), np.column_stack([path, np.zeros(len(path))])
        ).max()
        < 0.01
    )
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert steps.max() <= 0.5 + 1e-9 and steps.min() > 0.49


def test_radius_of_curvature_of_a_sampled_circle() -> None:
    angle = np.linspace(0.0, np.pi, 200)
    circle = np.column_stack([22.0 * np.cos(angle), 22.0 * np.sin(angle), np.full(200, 3.0)])
    radii = radius_of_curvature(circle)
    assert np.isinf(radii[0]) and np.isinf(radii[-1])
    assert np.allclose(radii[1:-1], 22.0, rtol=1e-9)
    straight = np.column_stack([np.arange(5.0), np.zeros(5), np.zeros(5)])
    assert np.all(np.isinf(radius_of_curvature(straight)))


def test_union_of_a_branch_is_one_watertight_mesh_with_the_monte_carlo_volume() -> None:
    main = smooth_path(np.array([[0.0, 0.0, 405.0], [30.0, 2.0, 405.0], [60.0, 0.0, 405.0]]), 0.5)
    junction = main[60]
    branch = smooth_path(
        np.array([junction, junction + np.array([10.0, 8.0, 0.5]), junction + np.array([22.0, 14.0, 1.0])]), 0.5
    )
    tubes = [sweep_tube(main, 1.75, 48), sweep_tube(branch, 1.2, 48)]
    tree = union_tree(tubes)
    assert tree.is_watertight and tree.is_winding_consistent
    assert tree.body_count == 1
    # Independent volume: points within the radius of either centreline, by Monte Carlo (centrelines resampled
    # every 0.02 mm so that the nearest sample is the distance to within 1e-4 mm).
    rng = np.random.default_rng(3)
    lo, hi = tree.bounds
    samples = lo + rng.random((200_000, 3)) * (hi - lo)
    inside = np.zeros(len(samples), dtype=bool)
    for line, radius in ((main, 1.75), (branch, 1.2)):
        t = np.linspace(0.0, 1.0, 30, endpoint=False)[None, :, None]
        fine = (line[:-1, None, :] + t * (line[1:] - line[:-1])[:, None, :]).reshape(-1, 3)
        inside |= cKDTree(np.concatenate([fine, line[-1:]])).query(samples)[0] <= radius
    estimate = inside.mean() * np.prod(hi - lo)
    assert tree.volume == pytest.approx(estimate, rel=0.02)
    assert tree.volume < tubes[0].volume + tubes[1].volume
