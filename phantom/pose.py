"""Pose of the whole phantom: working distance, rotation about the cameras' x and y axes, in-plane rotation.

The phantom is built in its own frame exactly as without a pose (front surface at ``slab.z_near_mm`` or
``tissue.skin_z_mm``, centred on the background's or tissue's ``centre_mm``), then moved rigidly::

    X_world = R (X - pivot) + target,    R = R_y(rot_y) R_x(rot_x) R_z(roll),

with ``pivot`` the centre of the front surface, ``(cx, cy, z_front)``, and ``target = (cx, cy,
working_distance)``: the phantom turns in its own plane by ``roll`` about its normal, tilts about the x axis
by ``rot_x`` and about the y axis by ``rot_y`` (right-handed, camera frame: x right, y down, z forward), and its
front surface's centre lands ``working_distance`` in front of the cameras. A rigid motion keeps every
constraint the layout checked (clearances, spacing, depth under the front surface), and the labels are cast
on the moved meshes; the plate's faces stay parallel planes with normal ``R (0, 0, 1)`` (see
:mod:`render.labels.refraction` for the exact refraction through a tilted plate).

Poses are drawn from their own generator, ``np.random.default_rng([seed, POSE_STREAM])``, so that a phantom
without a pose draws exactly what it drew before. A caller may refuse a draw (e.g. one whose disparities leave
the rig's search range, :mod:`render.scene.variation`); the next draw of the same sequence is then tried, up to
``attempts`` times, and the phantom records which draw it took.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from phantom.common.config import ConfigError, check_ranges, param, validate

POSE_STREAM = 1703  # second entry of the pose generator's seed sequence: [seed, POSE_STREAM]


@dataclass(frozen=True)
class PoseConfig:
    """Ranges of the whole phantom's pose, drawn per phantom (``[phantom.pose]``); low == high fixes a value."""

    working_distance_mm: tuple[float, float] = param(
        (360.0, 450.0), gt=0.0, le=10000.0, help="z of the front surface's centre after the pose"
    )
    rot_x_deg: tuple[float, float] = param((-15.0, 15.0), ge=-60.0, le=60.0, help="rotation about the x axis")
    rot_y_deg: tuple[float, float] = param((-15.0, 15.0), ge=-60.0, le=60.0, help="rotation about the y axis")
    roll_deg: tuple[float, float] = param(
        (-180.0, 180.0), ge=-360.0, le=360.0, help="in-plane rotation about the phantom's normal"
    )
    attempts: int = param(20, ge=1, le=1000, help="draws tried before giving up when a draw is refused")

    def __post_init__(self) -> None:
        validate(self)
        check_ranges(self, "working_distance_mm", "rot_x_deg", "rot_y_deg", "roll_deg")


def rotation_matrix(rot_x_deg: float, rot_y_deg: float, roll_deg: float) -> np.ndarray:
    """``R_y(rot_y) R_x(rot_x) R_z(roll)``, (3, 3) float64 (angles in degrees, right-handed)."""
    ax, ay, az = np.radians([rot_x_deg, rot_y_deg, roll_deg])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(ax), -np.sin(ax)], [0.0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0.0, np.sin(ay)], [0.0, 1.0, 0.0], [-np.sin(ay), 0.0, np.cos(ay)]])
    rz = np.array([[np.cos(az), -np.sin(az), 0.0], [np.sin(az), np.cos(az), 0.0], [0.0, 0.0, 1.0]])
    return ry @ rx @ rz


@dataclass(frozen=True)
class Pose:
    """One drawn pose: angles in degrees, lengths in mm, and the index of the draw that was taken."""

    working_distance_mm: float
    rot_x_deg: float
    rot_y_deg: float
    roll_deg: float
    pivot_mm: tuple[float, float, float]
    draw: int = 0

    def rotation(self) -> np.ndarray:
        """The (3, 3) rotation R."""
        return rotation_matrix(self.rot_x_deg, self.rot_y_deg, self.roll_deg)

    def world_from_phantom(self) -> np.ndarray:
        """The (4, 4) rigid transform from the phantom's own frame to the camera frame."""
        pivot = np.asarray(self.pivot_mm, dtype=np.float64)
        target = np.array([pivot[0], pivot[1], self.working_distance_mm])
        matrix = np.eye(4)
        matrix[:3, :3] = self.rotation()
        matrix[:3, 3] = target - matrix[:3, :3] @ pivot
        return matrix

    def apply(self, points_mm: np.ndarray) -> np.ndarray:
        """Move (n, 3) points from the phantom's frame to the camera frame."""
        matrix = self.world_from_phantom()
        return np.asarray(points_mm, dtype=np.float64) @ matrix[:3, :3].T + matrix[:3, 3]

    def normal(self) -> np.ndarray:
        """The phantom's front normal (its +z, away from the cameras) in the camera frame, (3,)."""
        return self.rotation()[:, 2].copy()

    def to_json(self) -> dict:
        """JSON-ready record: the drawn values, the draw index, the transform and the front normal."""
        return {
            "working_distance_mm": float(self.working_distance_mm),
            "rot_x_deg": float(self.rot_x_deg),
            "rot_y_deg": float(self.rot_y_deg),
            "roll_deg": float(self.roll_deg),
            "pivot_mm": [float(v) for v in self.pivot_mm],
            "draw": int(self.draw),
            "world_from_phantom": self.world_from_phantom().tolist(),
            "front_normal": self.normal().tolist(),
            "convention": "X = R (X_phantom - pivot) + (pivot_x, pivot_y, working_distance), R = Ry Rx Rz(roll)",
        }


def pivot_of(phantom: Any) -> tuple[float, float, float]:
    """Centre of the phantom's front surface in its own frame: slab near face or skin, at its centre_mm."""
    config = phantom.config
    if phantom.slab is not None:
        centre = config.background.centre_mm
        return (float(centre[0]), float(centre[1]), float(phantom.slab.z_near_mm))
    centre = config.tissue.centre_mm
    return (float(centre[0]), float(centre[1]), float(config.tissue.skin_z_mm))


def draw_pose(cfg: PoseConfig, rng: np.random.Generator, pivot_mm: tuple[float, float, float], draw: int) -> Pose:
    """One pose from the ranges (distance, rot_x, rot_y, roll, in that order)."""
    return Pose(
        working_distance_mm=float(rng.uniform(*cfg.working_distance_mm)),
        rot_x_deg=float(rng.uniform(*cfg.rot_x_deg)),
        rot_y_deg=float(rng.uniform(*cfg.rot_y_deg)),
        roll_deg=float(rng.uniform(*cfg.roll_deg)),
        pivot_mm=pivot_mm,
        draw=draw,
    )


def _moved_mesh(mesh: Any, matrix: np.ndarray) -> Any:
    moved = mesh.copy()
    moved.apply_transform(matrix)
    return moved


def apply_pose(phantom: Any, pose: Pose) -> Any:
    """The phantom moved by ``pose``: every mesh and centreline, the slab's faces and normal; records the pose.

    Args:
        phantom: a :class:`phantom.model.Phantom` in its own frame (no pose yet).
        pose: the pose to apply.

    Returns:
        A new phantom (the input is not changed). ``background.surface_z_mm`` and ``tissue.skin_z_mm`` keep
        describing the surfaces in the phantom's own frame (``pose.world_from_phantom`` maps them).
    """
    matrix = pose.world_from_phantom()
    vessels = [
        dataclasses.replace(
            v,
            mesh=_moved_mesh(v.mesh, matrix),
            centerline_mm=pose.apply(v.centerline_mm),
            branches_mm=[pose.apply(b) for b in v.branches_mm],
        )
        for v in phantom.vessels
    ]
    background = phantom.background
    if background is not None:
        background = dataclasses.replace(background, mesh=_moved_mesh(background.mesh, matrix))
    slab = phantom.slab
    if slab is not None:
        normal = pose.normal()
        target = np.array([pose.pivot_mm[0], pose.pivot_mm[1], pose.working_distance_mm])
        # A face z = h in the phantom's frame becomes normal . X = (h - pivot_z) + normal . target.
        shift = float(normal @ target) - pose.pivot_mm[2]
        slab = dataclasses.replace(
            slab,
            z_near_mm=float(slab.z_near_mm + shift),
            z_far_mm=float(slab.z_far_mm + shift),
            mesh=_moved_mesh(slab.mesh, matrix),
            normal=tuple(float(v) for v in normal),
        )
    tissue = phantom.tissue
    if tissue is not None:
        tissue = dataclasses.replace(tissue, mesh=_moved_mesh(tissue.mesh, matrix))
    return dataclasses.replace(phantom, vessels=vessels, background=background, slab=slab, tissue=tissue, pose=pose)


def pose_phantom(phantom: Any, cfg: PoseConfig, seed: int, accept: Callable[[Any], str | None] | None = None) -> Any:
    """Draw poses for ``phantom`` until ``accept`` takes one (bounded by ``cfg.attempts``).

    Args:
        phantom: the phantom in its own frame.
        cfg: the pose ranges.
        seed: the phantom's seed; the poses come from ``default_rng([seed, POSE_STREAM])``.
        accept: returns None to take a posed phantom, or a one-line reason to refuse it; None takes the first.

    Returns:
        The posed phantom.

    Raises:
        ConfigError: every draw was refused (the message gives the last reason and the keys to change).
    """
    rng = np.random.default_rng([int(seed), POSE_STREAM])
    pivot = pivot_of(phantom)
    reason = ""
    for draw in range(cfg.attempts):
        posed = apply_pose(phantom, draw_pose(cfg, rng, pivot, draw))
        reason = accept(posed) if accept is not None else None
        if reason is None:
            return posed
    raise ConfigError(
        f"{phantom.config.source}: seed {seed}: all {cfg.attempts} poses drawn from [phantom.pose] were refused "
        f"(last: {reason}); narrow phantom.pose.working_distance_mm {list(cfg.working_distance_mm)} or "
        f"rot_x_deg / rot_y_deg, or use a rig whose search range covers them"
    )
