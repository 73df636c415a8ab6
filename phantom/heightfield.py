"""Gently curved surfaces z = f(x, y) (background, skin) and the trimesh sheets and blocks built on them.

A :class:`HeightField` is a plane with a slope and a convex quadratic bulge about a centre:
``z = z0 + sx dx + sy dy + (kx dx^2 + ky dy^2) / 2`` with ``(dx, dy) = (x, y) - centre``. With kx, ky >= 0 the
points nearer the cameras than the surface (smaller z) lie on one side of every tangent plane, which makes the
tangent-plane distance a safe (never too large) estimate of the distance to the surface.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh


@dataclass(frozen=True)
class HeightField:
    """``z = z0 + sx dx + sy dy + (kx dx^2 + ky dy^2) / 2`` around ``centre``; all lengths in mm."""

    z0_mm: float
    centre_mm: tuple[float, float]
    slope_x: float = 0.0
    slope_y: float = 0.0
    curvature_x_per_mm: float = 0.0
    curvature_y_per_mm: float = 0.0

    def z(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Surface z at ``x``, ``y`` (any broadcastable shapes, mm)."""
        dx = np.asarray(x, dtype=np.float64) - self.centre_mm[0]
        dy = np.asarray(y, dtype=np.float64) - self.centre_mm[1]
        return (
            self.z0_mm
            + self.slope_x * dx
            + self.slope_y * dy
            + 0.5 * (self.curvature_x_per_mm * dx * dx + self.curvature_y_per_mm * dy * dy)
        )

    def gradient(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(dz/dx, dz/dy) at ``x``, ``y``."""
        dx = np.asarray(x, dtype=np.float64) - self.centre_mm[0]
        dy = np.asarray(y, dtype=np.float64) - self.centre_mm[1]
        return self.slope_x + self.curvature_x_per_mm * dx, self.slope_y + self.curvature_y_per_mm * dy

    def gap_mm(self, points_mm: np.ndarray) -> np.ndarray:
        """Distance from points in front of the surface (smaller z) to its tangent plane below them.

        Args:
            points_mm: (n, 3) points.

        Returns:
            (n,) distances in mm; negative for points behind the surface. For a convex surface the true distance
            is at least this.
        """
        x, y, z = points_mm[:, 0], points_mm[:, 1], points_mm[:, 2]
        gx, gy = self.gradient(x, y)
        return (self.z(x, y) - z) / np.sqrt(1.0 + gx * gx + gy * gy)

    def pose(self) -> dict:
        """JSON-ready description of the surface."""
        return {
            "z_mm": float(self.z0_mm),
            "centre_mm": [float(self.centre_mm[0]), float(self.centre_mm[1])],
            "tilt_x_deg": float(np.degrees(np.arctan(self.slope_x))),
            "tilt_y_deg": float(np.degrees(np.arctan(self.slope_y))),
            "curvature_x_per_mm": float(self.curvature_x_per_mm),
            "curvature_y_per_mm": float(self.curvature_y_per_mm),
        }


def grid_axes(x_mm: tuple[float, float], y_mm: tuple[float, float], cell_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Evenly spaced grid lines covering ``x_mm`` and ``y_mm`` with cells no larger than ``cell_mm``."""
    nx = max(1, int(np.ceil((x_mm[1] - x_mm[0]) / cell_mm - 1e-9)))
    ny = max(1, int(np.ceil((y_mm[1] - y_mm[0]) / cell_mm - 1e-9)))
    return np.linspace(x_mm[0], x_mm[1], nx + 1), np.linspace(y_mm[0], y_mm[1], ny + 1)


def _grid_faces(nx: int, ny: int, offset: int = 0, towards_camera: bool = True) -> np.ndarray:
    """Triangles of an (ny + 1) x (nx + 1) vertex grid stored row by row (row = y); normals -z if towards_camera."""
    j, i = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    a = (j * (nx + 1) + i).ravel() + offset
    b, c, d = a + 1, a + nx + 1, a + nx + 2
    # (a, b) steps +x and (a, c) steps +y: (a, c, b) winds so that the normal is -z, towards the cameras.
    faces = np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1)])
    return faces if towards_camera else faces[:, ::-1]


def sheet_mesh(
    field: HeightField, x_mm: tuple[float, float], y_mm: tuple[float, float], cell_mm: float
) -> trimesh.Trimesh:
    """An open grid surface on ``field`` whose face normals point towards the cameras (-z).

    Returns:
        (mesh, xs, ys): the trimesh and the grid lines, vertices stored row by row (row index = y).
    """
    xs, ys = grid_axes(x_mm, y_mm, cell_mm)
    gx, gy = np.meshgrid(xs, ys)
    vertices = np.stack([gx.ravel(), gy.ravel(), field.z(gx, gy).ravel()], axis=1)
    faces = _grid_faces(len(xs) - 1, len(ys) - 1)
    return trimesh.Trimesh(vertices, faces, process=False), xs, ys


def block_mesh(
    front: HeightField, thickness_mm: float, x_mm: tuple[float, float], y_mm: tuple[float, float], cell_mm: float
) -> trimesh.Trimesh:
    """A closed, outward-facing block between ``front`` and ``front`` moved ``thickness_mm`` along +z."""
    xs, ys = grid_axes(x_mm, y_mm, cell_mm)
    nx, ny = len(xs) - 1, len(ys) - 1
    gx, gy = np.meshgrid(xs, ys)
    top = np.stack([gx.ravel(), gy.ravel(), front.z(gx, gy).ravel()], axis=1)
    back = top + np.array([0.0, 0.0, thickness_mm])
    count = len(top)
    faces = [_grid_faces(nx, ny), _grid_faces(nx, ny, offset=count, towards_camera=False)]
    index = np.arange(count).reshape(ny + 1, nx + 1)
    # The rim walked once around (counter-clockwise seen from -z): bottom row, right column, top row, left column.
    rim = np.concatenate([index[0, :-1], index[:-1, -1], index[-1, :0:-1], index[:0:-1, 0]])
    nxt = np.roll(rim, -1)
    walls = np.concatenate([np.stack([rim, nxt, nxt + count], 1), np.stack([rim, nxt + count, rim + count], 1)])
    # Along the first rim edge (+x at y_min) the walls' normal is x cross z = -y: outwards, like every rim edge.
    return trimesh.Trimesh(np.concatenate([top, back]), np.concatenate([*faces, walls]), process=False)
