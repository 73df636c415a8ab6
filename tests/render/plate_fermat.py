"""Fermat's principle for a tilted plate, solved with scipy: the independent reference of the plate tests.

The light path from a camera centre C to a point P through the plate's faces is the one whose optical length
|A - C| + n |B - A| + |P - B| is stationary over the entry point A (on the near face) and the exit point B (on
the far face); scipy's root finder solves the four in-plane stationarity equations. No Snell's law in vector
form and no plane-of-incidence reduction (what render.labels.refraction uses) is involved.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import root

from render.labels.refraction import PlatePlanes


def tilted_normal(rot_x_deg: float, rot_y_deg: float) -> np.ndarray:
    ax, ay = np.radians([rot_x_deg, rot_y_deg])
    rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    return ry @ rx @ np.array([0.0, 0.0, 1.0])


def plane_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    e1 = np.cross(normal, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(normal, e1)


def fermat_path(center: np.ndarray, point: np.ndarray, plate: PlatePlanes) -> tuple[np.ndarray, np.ndarray]:
    """Entry A and exit B of the stationary optical path C -> A -> B -> P (scipy root of the gradient)."""
    normal = np.asarray(plate.normal)
    e1, e2 = plane_basis(normal)
    near0, far0 = plate.z_near_mm * normal, plate.z_far_mm * normal

    def points(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return near0 + q[0] * e1 + q[1] * e2, far0 + q[2] * e1 + q[3] * e2

    def gradient(q: np.ndarray) -> np.ndarray:
        a, b = points(q)
        u_ca = (a - center) / np.linalg.norm(a - center)
        u_ab = (b - a) / np.linalg.norm(b - a)
        u_bp = (point - b) / np.linalg.norm(point - b)
        grad_a = u_ca - plate.ior * u_ab
        grad_b = plate.ior * u_ab - u_bp
        return np.array([grad_a @ e1, grad_a @ e2, grad_b @ e1, grad_b @ e2])

    # Start where the straight segment C -> P crosses the faces.
    start = []
    for height in (plate.z_near_mm, plate.z_far_mm):
        t = (height - center @ normal) / ((point - center) @ normal)
        x = center + t * (point - center)
        start += [x @ e1, x @ e2]
    solution = root(gradient, np.array(start), method="hybr", tol=1e-14)
    assert np.abs(gradient(solution.x)).max() < 1e-11  # stationary (scipy may warn it cannot improve further)
    return points(solution.x)
