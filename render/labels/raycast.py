"""Ray casting on merged meshes: Embree for the hit triangle, then the exact float64 hit on its plane.

Embree (``trimesh.ray.ray_pyembree``, package embreex) works in float32; it only picks the triangle here, and the
distance is recomputed in float64 on that triangle's plane, so labels do not carry float32 rounding. Without
embreex an exact but slow numpy caster (:class:`BruteIntersector`) takes over with one warning line.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

import numpy as np
import trimesh

log = logging.getLogger(__name__)


class BruteIntersector:
    """Exact float64 Moller-Trumbore ray casting over every triangle (the fallback when embreex is missing).

    It costs O(rays x triangles): fine for test scenes, far too slow for a phantom at the paper rig.
    """

    def __init__(self, mesh: trimesh.Trimesh, chunk: int = 2_000_000) -> None:
        triangles = np.asarray(mesh.triangles, dtype=np.float64)
        self.v0 = triangles[:, 0]
        self.e1 = triangles[:, 1] - self.v0
        self.e2 = triangles[:, 2] - self.v0
        self.rays_per_chunk = max(1, chunk // max(1, len(triangles)))

    def intersects_first(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """Index of the first triangle each ray hits (-1 for none), like trimesh's intersectors."""
        result = np.full(len(origins), -1, dtype=np.int64)
        for lo in range(0, len(origins), self.rays_per_chunk):
            o = origins[lo : lo + self.rays_per_chunk, None, :]
            d = directions[lo : lo + self.rays_per_chunk, None, :]
            p = np.cross(d, self.e2[None])
            det = np.einsum("rfk,fk->rf", p, self.e1)
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = 1.0 / det
                s = o - self.v0[None]
                u = np.einsum("rfk,rfk->rf", s, p) * inv
                q = np.cross(s, self.e1[None])
                v = np.einsum("rfk,rfk->rf", d, q) * inv
                t = np.einsum("fk,rfk->rf", self.e2, q) * inv
            ok = (np.abs(det) > 1e-300) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
            t = np.where(ok, t, np.inf)
            best = np.argmin(t, axis=1)
            found = np.isfinite(t[np.arange(len(best)), best])
            result[lo : lo + len(best)] = np.where(found, best, -1)
        return result


def _intersector(mesh: trimesh.Trimesh) -> Any:
    """Embree ray intersector for ``mesh``, or the exact but slow :class:`BruteIntersector` without embreex."""
    try:
        from trimesh.ray.ray_pyembree import RayMeshIntersector

        return RayMeshIntersector(mesh)
    except ImportError:
        log.warning("embreex is not installed: labels use a slow brute-force ray caster (pip install embreex)")
        return BruteIntersector(mesh)


class SurfaceSet:
    """Meshes with an integer id each, merged into one ray-castable mesh (first hit over all of them)."""

    def __init__(self, surfaces: Sequence[tuple[trimesh.Trimesh, int]]) -> None:
        """Args: surfaces: (mesh, id) pairs; id 0 = background / skin, k = vessel k."""
        meshes = [m for m, _ in surfaces if len(m.faces)]
        self.empty = not meshes
        if self.empty:
            return
        offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
        vertices = np.concatenate([np.asarray(m.vertices, dtype=np.float64) for m in meshes])
        faces = np.concatenate([np.asarray(m.faces) + o for m, o in zip(meshes, offsets, strict=True)])
        self.mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
        # The renderer gets each mesh's own vertex normals (render.scene.build.mitsuba_mesh); keep them per vertex.
        self.vertex_normals = np.concatenate([np.asarray(m.vertex_normals, dtype=np.float64) for m in meshes])
        self.face_ids = np.concatenate([np.full(len(m.faces), i, dtype=np.int64) for m, i in surfaces if len(m.faces)])
        triangles = vertices[faces]
        normals = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
        self.plane_normals = normals
        self.plane_points = triangles[:, 0]
        self.z_range = (float(vertices[:, 2].min()), float(vertices[:, 2].max()))
        self.intersector = _intersector(self.mesh)

    def first_hit(
        self, origins: np.ndarray, directions: np.ndarray, lengths: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """First hit along each ray within its length.

        Args:
            origins: (n, 3) mm; directions: (n, 3) unit; lengths: (n,) mm (inf = unbounded).

        Returns:
            t: (n,) float64 distance to the hit in mm (inf where none within the length);
            face: (n,) int64 index of the hit face of the merged mesh (-1 where none).
        """
        n = len(origins)
        t = np.full(n, np.inf)
        face = np.full(n, -1, dtype=np.int64)
        if self.empty or n == 0:
            return t, face
        z_end = origins[:, 2] + np.where(np.isfinite(lengths), lengths, 1e12) * directions[:, 2]
        lo, hi = np.minimum(origins[:, 2], z_end), np.maximum(origins[:, 2], z_end)
        todo = np.flatnonzero((hi >= self.z_range[0]) & (lo <= self.z_range[1]) & (lengths > 0))
        if len(todo) == 0:
            return t, face
        hit_face = np.asarray(self.intersector.intersects_first(origins[todo], directions[todo]), dtype=np.int64)
        ok = hit_face >= 0
        rays, faces = todo[ok], hit_face[ok]
        normals = self.plane_normals[faces]
        with np.errstate(divide="ignore", invalid="ignore"):
            dist = np.einsum("ij,ij->i", normals, self.plane_points[faces] - origins[rays]) / np.einsum(
                "ij,ij->i", normals, directions[rays]
            )
        keep = np.isfinite(dist) & (dist < lengths[rays])
        t[rays[keep]] = np.maximum(dist[keep], 0.0)
        face[rays[keep]] = faces[keep]
        return t, face

    def shading_normals(self, points: np.ndarray, faces: np.ndarray) -> np.ndarray:
        """Unit normals at hit points as a renderer shades them: vertex normals interpolated barycentrically.

        Args:
            points: (n, 3) points on the faces, mm; faces: (n,) face indices of the merged mesh.

        Returns:
            (n, 3) unit normals (oriented like the meshes' vertex normals).
        """
        tri = self.mesh.vertices[self.mesh.faces[faces]]
        v0, v1, v2 = tri[:, 0], tri[:, 1], tri[:, 2]
        e1, e2, rel = v1 - v0, v2 - v0, points - v0
        d11, d12, d22 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
        r1, r2 = (rel * e1).sum(1), (rel * e2).sum(1)
        denom = d11 * d22 - d12 * d12
        b1 = (d22 * r1 - d12 * r2) / denom
        b2 = (d11 * r2 - d12 * r1) / denom
        normals = self.vertex_normals[self.mesh.faces[faces]]
        n = (1 - b1 - b2)[:, None] * normals[:, 0] + b1[:, None] * normals[:, 1] + b2[:, None] * normals[:, 2]
        return n / np.linalg.norm(n, axis=1, keepdims=True)
