"""The phantom's scene model: vessels, background, slab, tissue, and the phantom that holds them.

Pure data (numpy arrays and trimesh meshes) in millimetres, in the left camera's OpenCV frame (x right, y down,
z forward). Nothing here renders; ``render/`` turns these into Mitsuba shapes.

Texture convention of :class:`Background`: ``mesh.visual`` is ``TextureVisuals(uv=...)`` with
``u = (x - x_min) / (x_max - x_min)`` and ``v = 1 - (y - y_min) / (y_max - y_min)`` (OpenGL, as trimesh uses it:
v = 0 is the bottom row of the image). ``albedo`` row 0 is y_min (the top of the camera image), column 0 is
x_min; texel (row r, column c) covers ``[c, c + 1) / W`` in u and has its centre at ``u = (c + 0.5) / W``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import trimesh

from phantom.common.config import to_dict
from phantom.scene_config import PMMA_IOR, PhantomConfig


@dataclass
class Vessel:
    """One vessel tree: its main centreline, its branches and its single watertight mesh."""

    id: int  # 1, 2, ... (0 is the background in masks)
    diameter_mm: float
    centerline_mm: np.ndarray  # (n, 3) float64, the polyline the main tube was swept along
    branches_mm: list[np.ndarray]  # (m, 3) centrelines of the Y-branches, each starting on the main centreline
    mesh: trimesh.Trimesh  # the whole tree, watertight
    branch_diameters_mm: list[float] = field(default_factory=list)  # one per entry of branches_mm

    def to_json(self) -> dict:
        """JSON-ready description (no mesh)."""
        return {
            "id": self.id,
            "diameter_mm": float(self.diameter_mm),
            "centerline_mm": self.centerline_mm.tolist(),
            "branches": [
                {"diameter_mm": float(d), "centerline_mm": b.tolist()}
                for d, b in zip(self.branch_diameters_mm, self.branches_mm, strict=True)
            ],
        }


@dataclass
class Background:
    """The textured surface behind the vessels, its normals facing the cameras (-z)."""

    mesh: trimesh.Trimesh  # with mesh.visual = TextureVisuals(uv=...), see the module docstring
    albedo: np.ndarray  # (H, W) float32 in [0, 1]; row 0 = y_min, column 0 = x_min
    extent_mm: tuple[float, float, float, float]  # x_min, x_max, y_min, y_max of the texture mapping
    texture_seed: int
    pose: dict  # JSON-ready: z_mm at centre_mm, tilt_x_deg, tilt_y_deg, curvature_x/y_per_mm
    # z(x, y) of the exact surface, in the phantom's own frame (Phantom.pose maps it to the cameras' frame)
    surface_z_mm: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None

    def albedo_at(self, points_mm: np.ndarray) -> np.ndarray:
        """Bilinear albedo lookup with texel centres at half-integers, clamped at the border.

        Args:
            points_mm: (n, 3) or (n, 2) points; only x and y are used.

        Returns:
            (n,) float64 albedo.
        """
        height, width = self.albedo.shape
        x_min, x_max, y_min, y_max = self.extent_mm
        col = (points_mm[:, 0] - x_min) / (x_max - x_min) * width - 0.5
        row = (points_mm[:, 1] - y_min) / (y_max - y_min) * height - 0.5
        col = np.clip(col, 0.0, width - 1.0)
        row = np.clip(row, 0.0, height - 1.0)
        c0 = np.minimum(np.floor(col).astype(np.intp), width - 2) if width > 1 else np.zeros(len(col), np.intp)
        r0 = np.minimum(np.floor(row).astype(np.intp), height - 2) if height > 1 else np.zeros(len(row), np.intp)
        fc, fr = col - c0, row - r0
        c1, r1 = np.minimum(c0 + 1, width - 1), np.minimum(r0 + 1, height - 1)
        a = self.albedo.astype(np.float64)
        top = a[r0, c0] * (1 - fc) + a[r0, c1] * fc
        bottom = a[r1, c0] * (1 - fc) + a[r1, c1] * fc
        return top * (1 - fr) + bottom * fr

    def to_json(self) -> dict:
        """JSON-ready description (no mesh, no texels)."""
        return {
            "pose": self.pose,
            "texture_seed": int(self.texture_seed),
            "extent_mm": [float(v) for v in self.extent_mm],
            "texture_shape": list(self.albedo.shape),
            "uv": "u = (x - x_min) / (x_max - x_min), v = 1 - (y - y_min) / (y_max - y_min); albedo row 0 = y_min",
        }


@dataclass
class Slab:
    """The acrylic plate: a closed box covering both cameras' field of view, its faces normal . X = z_near / z_far.

    Parallel to the image plane (normal (0, 0, 1): the faces are z = z_near_mm and z = z_far_mm) unless the
    phantom is posed (:mod:`phantom.pose`), which tilts the normal.
    """

    thickness_mm: float
    z_near_mm: float  # face towards the cameras (its height along normal)
    z_far_mm: float
    mesh: trimesh.Trimesh
    ior: float = PMMA_IOR
    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)  # unit, away from the cameras

    def to_json(self) -> dict:
        """JSON-ready description (no mesh)."""
        lo, hi = self.mesh.bounds
        payload = {
            "thickness_mm": float(self.thickness_mm),
            "z_near_mm": float(self.z_near_mm),
            "z_far_mm": float(self.z_far_mm),
            "ior": float(self.ior),
            "x_mm": [float(lo[0]), float(hi[0])],
            "y_mm": [float(lo[1]), float(hi[1])],
        }
        if tuple(self.normal) != (0.0, 0.0, 1.0):
            payload["normal"] = [float(v) for v in self.normal]  # faces: normal . X = z_near_mm, z_far_mm
        return payload


@dataclass
class Tissue:
    """The hand's watertight skin-like block; its camera-facing face is the skin surface."""

    mesh: trimesh.Trimesh
    skin_z_mm: Callable[[np.ndarray, np.ndarray], np.ndarray]  # skin z at (x, y), phantom's own frame
    thickness_mm: float = 0.0  # the back face is the skin moved this far along +z
    pose: dict = field(default_factory=dict)  # JSON-ready description of the skin surface

    def to_json(self) -> dict:
        """JSON-ready description (no mesh)."""
        lo, hi = self.mesh.bounds
        return {
            "skin": self.pose,
            "thickness_mm": float(self.thickness_mm),
            "x_mm": [float(lo[0]), float(hi[0])],
            "y_mm": [float(lo[1]), float(hi[1])],
        }


def config_dict(config: PhantomConfig) -> dict:
    """The resolved config as plain types, without the non-key ``source``."""
    table = to_dict(config)
    table.pop("source", None)
    return table


@dataclass
class Phantom:
    """A whole phantom: what ``generate_phantom`` returns and ``phantom.json`` describes."""

    scene: str  # "acrylic" | "hand"
    seed: int
    config: PhantomConfig
    vessels: list[Vessel]
    background: Background | None
    slab: Slab | None
    tissue: Tissue | None
    pose: Any = None  # phantom.pose.Pose of a posed phantom (meshes already moved), None without a pose

    def vessels_mesh(self) -> trimesh.Trimesh:
        """All vessel trees in one mesh, with ``face_attributes["vessel_id"]`` (int32) naming each face's tree."""
        mesh = trimesh.util.concatenate([v.mesh for v in self.vessels])
        ids = np.concatenate([np.full(len(v.mesh.faces), v.id, dtype=np.int32) for v in self.vessels])
        mesh.face_attributes["vessel_id"] = ids
        return mesh

    def to_json(self) -> dict:
        """What ``phantom.json`` holds: units, frame, seed, vessels, slab or tissue, background, files, config."""
        payload: dict = {
            "units": "mm",
            "frame": "left camera, OpenCV: x right, y down, z forward; left camera centre at the origin",
            "scene": self.scene,
            "seed": int(self.seed),
            "vessels": [v.to_json() for v in self.vessels],
        }
        meshes = {"vessels": "vessels.ply"}
        if self.slab is not None:
            payload["slab"] = self.slab.to_json()
            meshes["slab"] = "slab.ply"
        if self.tissue is not None:
            payload["tissue"] = self.tissue.to_json()
            meshes["tissue"] = "tissue.ply"
        if self.background is not None:
            payload["background"] = self.background.to_json()
            meshes["background"] = "background.ply"
            meshes["background_albedo"] = "background_albedo.png"
        if self.pose is not None:
            payload["pose"] = self.pose.to_json()
        payload["files"] = meshes
        payload["config"] = config_dict(self.config)
        return payload
