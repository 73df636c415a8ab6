"""Vessel geometry: smooth spline centrelines, their curvature, the tube sweep and the union of a tree.

A vessel is a tube of constant radius swept along a polyline sampled every ``step_mm`` of arc length. Each ring
lies in the plane normal to the local tangent, with its frame carried along by parallel transport (no twist),
so every ring vertex is exactly one radius from its centreline point. The ends are closed by flat caps that use
the ring vertices only. As long as the centreline's radius of curvature stays above the tube radius, consecutive
rings never cross and the tube is a closed, non-self-intersecting surface.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.interpolate import CubicSpline


def polyline_length(points_mm: np.ndarray) -> float:
    """Total length of a polyline.

    Args:
        points_mm: (n, d) vertices.

    Returns:
        The sum of its segment lengths, mm.
    """
    return float(np.linalg.norm(np.diff(points_mm, axis=0), axis=1).sum())


def smooth_path(control_mm: np.ndarray, step_mm: float) -> np.ndarray:
    """A natural cubic spline through control points, resampled at (nearly) equal arc-length steps.

    Args:
        control_mm: (k, d) control points, k >= 2, parameterised by chord length.
        step_mm: the wanted spacing of the samples along the curve.

    Returns:
        (n, d) samples from the first control point to the last, n >= 2.
    """
    chords = np.linalg.norm(np.diff(control_mm, axis=0), axis=1)
    knots = np.concatenate([[0.0], np.cumsum(chords)])
    if len(control_mm) == 2:
        spline = lambda t: control_mm[0] + (control_mm[1] - control_mm[0]) * (t / knots[-1])[:, None]  # noqa: E731
    else:
        spline = CubicSpline(knots, control_mm, axis=0, bc_type="natural")
    # Dense samples give the arc length; equal steps along it are then interpolated back to the parameter.
    dense_t = np.linspace(0.0, knots[-1], max(64, int(np.ceil(8.0 * knots[-1] / step_mm)) + 1))
    dense = spline(dense_t)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    count = max(2, int(np.ceil(arc[-1] / step_mm)) + 1)
    t = np.interp(np.linspace(0.0, arc[-1], count), arc, dense_t)
    return np.asarray(spline(t), dtype=np.float64)


def radius_of_curvature(points_mm: np.ndarray) -> np.ndarray:
    """Radius of the circle through each point and its two neighbours (the discrete radius of curvature).

    Args:
        points_mm: (n, 3) polyline.

    Returns:
        (n,) radii in mm; inf at the two ends and where three points are collinear.
    """
    radii = np.full(len(points_mm), np.inf)
    if len(points_mm) < 3:
        return radii
    a = points_mm[1:-1] - points_mm[:-2]
    b = points_mm[2:] - points_mm[1:-1]
    c = points_mm[2:] - points_mm[:-2]
    # Circumradius R = |a| |b| |c| / (2 |a x b|).
    cross = np.linalg.norm(np.cross(a, b), axis=1)
    product = np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1) * np.linalg.norm(c, axis=1)
    with np.errstate(divide="ignore"):
        radii[1:-1] = np.where(cross > 0.0, product / (2.0 * np.maximum(cross, 1e-300)), np.inf)
    return radii


def tangents(points_mm: np.ndarray) -> np.ndarray:
    """Unit tangents of a polyline: central differences inside, one-sided at the ends. (n, 3) -> (n, 3)."""
    diff = np.empty_like(points_mm)
    diff[1:-1] = points_mm[2:] - points_mm[:-2]
    diff[0] = points_mm[1] - points_mm[0]
    diff[-1] = points_mm[-1] - points_mm[-2]
    return diff / np.linalg.norm(diff, axis=1, keepdims=True)


def transport_frames(tangent: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Twist-free normal and binormal along unit tangents by parallel transport.

    Args:
        tangent: (n, 3) unit tangents.

    Returns:
        (normal, binormal), each (n, 3), with normal x binormal = tangent.
    """
    t0 = tangent[0]
    # Start from the world axis least aligned with the tangent, so the first normal is well defined.
    axis = np.eye(3)[int(np.argmin(np.abs(t0)))]
    normal = np.empty_like(tangent)
    n = axis - axis.dot(t0) * t0
    normal[0] = n / np.linalg.norm(n)
    for i in range(1, len(tangent)):
        n = normal[i - 1] - normal[i - 1].dot(tangent[i]) * tangent[i]
        normal[i] = n / np.linalg.norm(n)
    return normal, np.cross(tangent, normal)


def sweep_tube(centerline_mm: np.ndarray, radius_mm: float, segments: int) -> trimesh.Trimesh:
    """A closed tube of constant radius around a polyline, with flat end caps.

    Args:
        centerline_mm: (n, 3) polyline, n >= 2, radius of curvature above ``radius_mm``.
        radius_mm: tube radius.
        segments: vertices per ring.

    Returns:
        A watertight trimesh with outward normals; vertex ``i * segments + j`` is vertex j of ring i, and every
        vertex lies ``radius_mm`` from its centreline point.
    """
    tangent = tangents(centerline_mm)
    normal, binormal = transport_frames(tangent)
    phi = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    offsets = np.cos(phi)[None, :, None] * normal[:, None, :] + np.sin(phi)[None, :, None] * binormal[:, None, :]
    vertices = (centerline_mm[:, None, :] + radius_mm * offsets).reshape(-1, 3)

    rings = len(centerline_mm)
    i, j = np.meshgrid(np.arange(rings - 1), np.arange(segments), indexing="ij")
    a = (i * segments + j).ravel()
    b = (i * segments + (j + 1) % segments).ravel()
    c, d = a + segments, b + segments
    # (a -> c) runs along the tangent, (a -> b) around it: (a, b, c) has the outward normal.
    side = np.concatenate([np.stack([a, b, c], 1), np.stack([b, d, c], 1)])
    k = np.arange(1, segments - 1)
    start = np.stack([np.zeros_like(k), k + 1, k], 1)
    end = np.stack([np.zeros_like(k), k, k + 1], 1) + (rings - 1) * segments
    return trimesh.Trimesh(vertices, np.concatenate([side, start, end]), process=False)


def union_tree(tubes: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """Join the tubes of one vessel tree into a single watertight mesh (manifold3d boolean union).

    Args:
        tubes: watertight tubes; the first is the main path, the others branch off it.

    Returns:
        The tree's mesh (the first tube itself when there is nothing to join).
    """
    if len(tubes) == 1:
        return tubes[0]
    mesh = trimesh.boolean.union(tubes, engine="manifold", check_volume=False)
    if not mesh.is_watertight:
        raise RuntimeError("the union of a vessel tree is not watertight")
    return mesh
