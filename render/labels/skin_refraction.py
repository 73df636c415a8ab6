"""Refraction at a curved interface mesh (the skin of the ``hand`` scene) for the hidden-surface labels.

The renderer makes the skin a (rough) dielectric with the tissue's index and shades it with the mesh's vertex
normals (:func:`render.scene.build.mitsuba_mesh`). Labels of the vessels under the skin use the specular path through
that smooth-shaded surface: a camera ray hits the skin at S, bends by Snell's law about the interpolated vertex
normal (:meth:`render.labels.raycast.SurfaceSet.shading_normals`) and goes on to the vessel surface. The skin's bump
texture and roughness only spread the paths around this one and are left out.

Inverse (where a point P under the skin appears in a camera): a 2D Newton solve on the pixel (col, row) of the
camera: trace the refracted ray of the pixel, intersect it with the plane z = P_z, and drive the offset from P
to zero (Jacobian by central differences, 1e-3 px). It stops at 1e-9 mm and marks pixels that do not converge.
"""

from __future__ import annotations

import numpy as np

from render.labels.raycast import SurfaceSet
from render.rig import RigConfig

NEWTON_TOL_MM = 1e-9
NEWTON_MAX_ITER = 20
STEP_PX = 1e-3


def refract_at_interface(
    origins: np.ndarray, directions: np.ndarray, interface: SurfaceSet, ior: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where rays from air cross the interface, and their direction inside (index ``ior``).

    Args:
        origins, directions: (n, 3) rays in air (mm, unit).
        interface: the refracting surface (first hit).
        ior: index behind the interface (air in front).

    Returns:
        points: (n, 3) crossing points (NaN where missed); inside: (n, 3) unit directions (NaN where missed);
        hit: (n,) bool.
    """
    t, face = interface.first_hit(origins, directions, np.full(len(origins), np.inf))
    hit = face >= 0
    points = np.full_like(origins, np.nan)
    inside = np.full_like(directions, np.nan)
    if hit.any():
        p = origins[hit] + t[hit, None] * directions[hit]
        normal = interface.shading_normals(p, face[hit])
        facing = np.einsum("ij,ij->i", normal, directions[hit]) > 0
        normal[facing] *= -1.0  # Snell needs the normal against the ray
        cos_i = -np.einsum("ij,ij->i", directions[hit], normal)
        eta = 1.0 / ior
        cos_t = np.sqrt(1.0 - eta * eta * (1.0 - cos_i * cos_i))
        points[hit] = p
        inside[hit] = eta * directions[hit] + (eta * cos_i - cos_t)[:, None] * normal
    return points, inside, hit


def trace_through_interface(
    origins: np.ndarray, directions: np.ndarray, interface: SurfaceSet, targets: SurfaceSet, ior: float
) -> tuple[np.ndarray, np.ndarray]:
    """First target surface hit by rays refracted at the interface.

    Returns:
        points: (n, 3) hit points on the targets, mm (NaN where none); face: (n,) target face index or -1.
    """
    entry, inside, hit = refract_at_interface(origins, directions, interface, ior)
    points = np.full_like(origins, np.nan)
    face = np.full(len(origins), -1, dtype=np.int64)
    rays = np.flatnonzero(hit)
    t, f = targets.first_hit(entry[rays], inside[rays], np.full(len(rays), np.inf))
    ok = f >= 0
    points[rays[ok]] = entry[rays[ok]] + t[ok, None] * inside[rays[ok]]
    face[rays[ok]] = f[ok]
    return points, face


def _pixel_rays(rig: RigConfig, view: int, col_row: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Straight camera rays through sub-pixel positions (n, 2) of ``view``."""
    directions = np.column_stack(
        [
            (col_row[:, 0] - rig.cx_of(view)) / rig.focal_px,
            (col_row[:, 1] - rig.cy) / rig.focal_px,
            np.ones(len(col_row)),
        ]
    )
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    return np.broadcast_to(rig.camera_center_mm(view), directions.shape).copy(), directions


def _offset_at_depth(
    rig: RigConfig, view: int, col_row: np.ndarray, z_mm: np.ndarray, interface: SurfaceSet, ior: float
) -> np.ndarray:
    """(x, y) where the refracted ray of each sub-pixel position reaches z = z_mm; NaN where it misses."""
    origins, directions = _pixel_rays(rig, view, col_row)
    entry, inside, _ = refract_at_interface(origins, directions, interface, ior)
    t = (z_mm - entry[:, 2]) / inside[:, 2]
    return entry[:, :2] + t[:, None] * inside[:, :2]


def locate_through_interface(
    rig: RigConfig, points_mm: np.ndarray, view: int, interface: SurfaceSet, ior: float
) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel position in ``view`` whose ray, refracted at the interface, passes through each point.

    Args:
        rig: the stereo rig.
        points_mm: (n, 3) points behind the interface, mm.
        view: 0 (left) or 1 (right).
        interface: the refracting surface; ior: the index behind it.

    Returns:
        col_row: (n, 2) (col, row) in px; converged: (n,) bool (residual below 1e-6 mm).
    """
    points = np.asarray(points_mm, dtype=np.float64).reshape(-1, 3)
    col_row = rig.project(points, view)  # straight ray: within a pixel or so of the answer
    z = points[:, 2]
    residual = _offset_at_depth(rig, view, col_row, z, interface, ior) - points[:, :2]
    active = np.flatnonzero(np.isfinite(residual).all(axis=1))
    for _ in range(NEWTON_MAX_ITER):
        norm = np.linalg.norm(residual[active], axis=1)
        active = active[norm > NEWTON_TOL_MM]
        if len(active) == 0:
            break
        jac = np.empty((len(active), 2, 2))
        for axis in (0, 1):
            step = np.zeros(2)
            step[axis] = STEP_PX
            plus = _offset_at_depth(rig, view, col_row[active] + step, z[active], interface, ior)
            minus = _offset_at_depth(rig, view, col_row[active] - step, z[active], interface, ior)
            jac[:, :, axis] = (plus - minus) / (2 * STEP_PX)
        ok = np.isfinite(jac).all(axis=(1, 2)) & (np.abs(np.linalg.det(jac)) > 1e-30)
        active = active[ok]
        update = np.linalg.solve(jac[ok], residual[active][..., None])[..., 0]
        col_row[active] -= update
        residual[active] = _offset_at_depth(rig, view, col_row[active], z[active], interface, ior) - points[active, :2]
    final = np.linalg.norm(residual, axis=1)
    converged = np.isfinite(final) & (final < 1e-6)
    return col_row, converged
