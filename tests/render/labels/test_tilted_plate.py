"""Refraction and labels through a TILTED plate, checked against Fermat's principle solved with scipy.

The independent computation: the light path from a camera centre C to a point P through the plate's faces is the
one whose optical length |A - C| + n |B - A| + |P - B| is stationary over the entry point A (on the near face) and
the exit point B (on the far face). scipy's root finder solves the four in-plane stationarity equations; no
Snell's law in vector form and no plane-of-incidence reduction (what the code under test uses) is involved.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from plate_fermat import fermat_path, plane_basis, tilted_normal

from render.labels.disparity import compute_labels
from render.labels.refraction import PlatePlanes, path_to_point, plate_ray_segments
from render.rig import RigConfig

PLATE = PlatePlanes(z_near_mm=200.0, z_far_mm=215.0, ior=1.5, normal=tuple(tilted_normal(14.0, -11.0)))


@pytest.mark.parametrize("point", [[30.0, -20.0, 300.0], [-60.0, 45.0, 260.0], [5.0, 5.0, 240.0], [120.0, 80.0, 500.0]])
@pytest.mark.parametrize("cam_x", [0.0, 50.0])
def test_inverse_path_through_tilted_plate_matches_fermat(point: list[float], cam_x: float) -> None:
    center = np.array([cam_x, 0.0, 0.0])
    target = np.array([point])
    vertices, direction = path_to_point(center, target, PLATE)
    assert target[0] @ np.asarray(PLATE.normal) > PLATE.z_far_mm  # behind the plate
    entry, exit_point = fermat_path(center, target[0], PLATE)
    np.testing.assert_allclose(vertices[0, 1], entry, atol=1e-8)
    np.testing.assert_allclose(vertices[0, 2], exit_point, atol=1e-8)
    np.testing.assert_allclose(direction[0], (entry - center) / np.linalg.norm(entry - center), atol=1e-12)


def test_forward_segments_through_tilted_plate_match_the_inverse_and_fermat() -> None:
    center = np.zeros((1, 3))
    point = np.array([40.0, -25.0, 320.0])
    _, direction = path_to_point(center[0], point[None], PLATE)
    segments = plate_ray_segments(center, direction, PLATE)
    entry, exit_point = segments[1][0][0], segments[2][0][0]
    fermat_entry, fermat_exit = fermat_path(center[0], point, PLATE)
    np.testing.assert_allclose(entry, fermat_entry, atol=1e-8)
    np.testing.assert_allclose(exit_point, fermat_exit, atol=1e-8)
    # The exit ray is parallel to the camera ray (parallel faces) and passes through the point.
    np.testing.assert_allclose(segments[2][1][0], direction[0], atol=1e-12)
    off_line = np.cross(point - exit_point, segments[2][1][0])
    np.testing.assert_allclose(off_line, 0.0, atol=1e-8)


def test_bad_plate_normal_is_refused() -> None:
    with pytest.raises(ValueError, match="unit vector"):
        PlatePlanes(z_near_mm=1.0, z_far_mm=2.0, normal=(0.0, 0.0, 2.0))
    with pytest.raises(ValueError, match="positive z"):
        PlatePlanes(z_near_mm=1.0, z_far_mm=2.0, normal=(0.0, 0.0, -1.0))


def tilted_plane_mesh(normal: np.ndarray, height: float, half: float = 2000.0) -> trimesh.Trimesh:
    e1, e2 = plane_basis(normal)
    corners = [height * normal + sx * half * e1 + sy * half * e2 for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    mesh = trimesh.Trimesh(np.array(corners), [[0, 1, 2], [0, 2, 3]], process=False)
    if mesh.face_normals[0] @ normal > 0:
        mesh.invert()
    return mesh


def test_labels_of_a_plane_behind_a_tilted_plate_match_fermat() -> None:
    rig = RigConfig(name="t", width=40, height=20, focal_px=400.0, cx=19.5, cy=9.5, baseline_mm=50.0, doffs=20.0)
    normal = np.asarray(PLATE.normal)
    back_normal = tilted_normal(-8.0, 20.0)
    back = tilted_plane_mesh(back_normal, 330.0)
    labels = compute_labels(rig, [(back, 0)], plate=PLATE)
    assert np.isfinite(labels.disp0).all()
    for col, row in [(0, 0), (19, 9), (39, 19), (7, 15), (33, 2)]:
        # Forward by the tangential-component form of Snell's law, independent of the code's refract().
        d = np.array([(col - rig.cx) / rig.focal_px, (row - rig.cy) / rig.focal_px, 1.0])
        d /= np.linalg.norm(d)
        tangential = d - (d @ normal) * normal
        inside = tangential / PLATE.ior + np.sqrt(1 - (tangential @ tangential) / PLATE.ior**2) * normal
        entry = d * PLATE.z_near_mm / (d @ normal)
        exit_point = entry + inside * PLATE.thickness_mm / (inside @ normal)
        t = (330.0 - exit_point @ back_normal) / (d @ back_normal)  # the exit ray is parallel to d
        point = exit_point + t * d
        assert labels.depth0[row, col] == pytest.approx(point[2], rel=1e-6)
        # The right camera sees the point along the first leg of its Fermat path.
        right = rig.camera_center_mm(1)
        a, _ = fermat_path(right, point, PLATE)
        ray = a - right
        x_right = rig.focal_px * ray[0] / ray[2] + rig.cx_of(1)
        y_right = rig.focal_px * ray[1] / ray[2] + rig.cy
        assert labels.disp0[row, col] == pytest.approx(col - x_right, abs=1e-4)
        assert labels.dy0[row, col] == pytest.approx(y_right - row, abs=1e-4)
    # The tilt matters: the same plate fronto-parallel gives other labels by far more than the tolerance.
    flat = compute_labels(rig, [(back, 0)], plate=PlatePlanes(z_near_mm=200.0, z_far_mm=215.0, ior=1.5))
    assert np.abs(flat.disp0 - labels.disp0).max() > 0.1
