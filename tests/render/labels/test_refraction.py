"""Refraction through a plane-parallel plate: Snell's law, and the inverse solve checked by forward tracing."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from render.labels.refraction import PlatePlanes, path_to_point, plate_ray_segments, refract


def test_refract_obeys_snell_angles() -> None:
    theta = np.deg2rad(np.array([0.0, 10.0, 35.0, 60.0]))
    d = np.column_stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)])
    out = refract(d, np.array([0.0, 0.0, -1.0]), 1.0 / 1.5)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.sin(theta), 1.5 * out[:, 0], atol=1e-12)  # sin(theta_i) = n sin(theta_t)
    assert np.all(out[:, 1] == 0)


def test_plate_exit_is_parallel_and_shifted_by_closed_form() -> None:
    plate = PlatePlanes(z_near_mm=50.0, z_far_mm=60.0, ior=1.5)
    theta = np.deg2rad(30.0)
    d = np.array([[np.sin(theta), 0.0, np.cos(theta)]])
    segments = plate_ray_segments(np.zeros((1, 3)), d, plate)
    exit_point, exit_dir = segments[2][0], segments[2][1]
    np.testing.assert_allclose(exit_dir, d, atol=1e-12)
    theta_t = np.arcsin(np.sin(theta) / 1.5)
    np.testing.assert_allclose(exit_point[0], [60 * np.tan(theta) - 10 * (np.tan(theta) - np.tan(theta_t)), 0, 60])


@settings(max_examples=40, deadline=None)
@given(
    x=st.floats(-150, 150),
    y=st.floats(-80, 80),
    z=st.floats(1.0, 500.0),
    cam_x=st.sampled_from([0.0, 50.0]),
    ior=st.floats(1.0, 2.0),
)
def test_inverse_path_traced_forward_reaches_the_point(x: float, y: float, z: float, cam_x: float, ior: float) -> None:
    plate = PlatePlanes(z_near_mm=100.0, z_far_mm=130.0, ior=ior)  # the point may lie before, in or after it
    center = np.array([cam_x, 0.0, 0.0])
    point = np.array([[x, y, z]])
    vertices, direction = path_to_point(center, point, plate)
    np.testing.assert_allclose(vertices[0, -1], point[0])
    # Trace the camera ray forward with vector Snell and stop at the point's z.
    position = center[None].copy()
    for seg_o, seg_d, seg_len in plate_ray_segments(center[None], direction, plate):
        reach = (z - seg_o[0, 2]) / seg_d[0, 2]
        if reach <= seg_len[0]:
            position = seg_o + reach * seg_d
            break
    np.testing.assert_allclose(position[0], point[0], atol=1e-9)


def test_path_without_plate_is_straight() -> None:
    point = np.array([[30.0, -20.0, 400.0]])
    _, direction = path_to_point(np.array([50.0, 0.0, 0.0]), point, None)
    expected = (point[0] - [50, 0, 0]) / np.linalg.norm(point[0] - [50, 0, 0])
    np.testing.assert_allclose(direction[0], expected, atol=1e-14)


def test_cameras_behind_the_plate_are_rejected() -> None:
    plate = PlatePlanes(z_near_mm=1.0, z_far_mm=2.0)
    with pytest.raises(ValueError, match="in front of the plate"):
        plate_ray_segments(np.array([[0.0, 0.0, 1.5]]), np.array([[0.0, 0.0, 1.0]]), plate)
