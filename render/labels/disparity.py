"""Exact per-pixel labels of a rectified pair, ray cast on the same meshes that are rendered.

For each view and every pixel centre: the camera ray (bent at both faces of the plate, if there is one, see
:mod:`render.labels.refraction`) is cast against the opaque surfaces; its first hit P gives the depth label (P's z;
both cameras sit at z = 0, so that is Z in either camera's frame) and the surface id. P is then located in the
OTHER camera by the exact inverse solve (the refracted ray of the other camera that passes through P), which
gives the disparity at sub-pixel precision::

    disp0 = x_left - x_right   (left pixel x_left, P's column x_right in the right image)
    disp1 = x_left - x_right   (right pixel x_right, P's column x_left in the left image)

Without a plate this is ``focal_px * baseline_mm / Z - doffs``; with one, P appears where the refracted paths
put it in both images (then ``dy`` = row in the other view - row, is not exactly 0 either and is kept).
Occlusion masks (Middlebury): 255 where the other camera's refracted ray to P hits nothing before P and P
projects inside the other image, 128 where something is in the way, 0 without a label or out of the frame.

Ray casting uses Embree (``trimesh.ray.ray_pyembree``) to find the hit triangle, then recomputes the hit in
float64 on that triangle's plane, so labels do not carry Embree's float32 rounding.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import trimesh

from phantom.scene_config import PMMA_IOR
from render.labels.raycast import SurfaceSet
from render.labels.refraction import PlatePlanes, path_to_point, plate_ray_segments
from render.labels.skin_refraction import locate_through_interface, trace_through_interface
from render.rig import RigConfig

log = logging.getLogger(__name__)

OCCLUSION_TOL_MM = 1e-3


def trace_camera_rays(
    origins: np.ndarray, directions: np.ndarray, surfaces: SurfaceSet, plate: PlatePlanes | None
) -> tuple[np.ndarray, np.ndarray]:
    """First opaque surface along refracted camera rays.

    Args:
        origins, directions: (n, 3) camera rays in air (mm, unit).
        surfaces: what the rays can hit.
        plate: the refracting plate, or None.

    Returns:
        points: (n, 3) hit points in mm (NaN where nothing is hit); face: (n,) hit face index or -1.
    """
    n = len(origins)
    points = np.full((n, 3), np.nan)
    face = np.full(n, -1, dtype=np.int64)
    pending = np.arange(n)
    for seg_origins, seg_dirs, seg_len in plate_ray_segments(origins, directions, plate):
        if len(pending) == 0:
            break
        t, f = surfaces.first_hit(seg_origins[pending], seg_dirs[pending], seg_len[pending])
        hit = f >= 0
        rays = pending[hit]
        points[rays] = seg_origins[rays] + t[hit, None] * seg_dirs[rays]
        face[rays] = f[hit]
        pending = pending[~hit]
    return points, face


def locate_in_view(
    rig: RigConfig, points_mm: np.ndarray, view: int, plate: PlatePlanes | None
) -> tuple[np.ndarray, np.ndarray]:
    """Where points appear in ``view``: the exact refracted inverse solve.

    Args:
        rig: the stereo rig.
        points_mm: (n, 3) points in the left camera's frame, mm.
        view: 0 (left) or 1 (right).
        plate: the refracting plate, or None (then this is ``rig.project``).

    Returns:
        col_row: (n, 2) sub-pixel (col, row); vertices: (n, 4, 3) the refracted path camera -> point.
    """
    center = rig.camera_center_mm(view)
    vertices, directions = path_to_point(center, points_mm, plate)
    return rig.project(center + directions, view), vertices


def visible_along_paths(vertices: np.ndarray, surfaces: SurfaceSet, tol_mm: float = OCCLUSION_TOL_MM) -> np.ndarray:
    """True where no surface lies on the polyline path before its end point (minus ``tol_mm``).

    Args:
        vertices: (n, k, 3) path vertices from a camera centre to the target points, mm.
        surfaces: the occluders (including the surface the targets lie on).
        tol_mm: hits closer than this to the target count as the target itself.
    """
    legs = np.diff(vertices, axis=1)
    lengths = np.linalg.norm(legs, axis=2)
    # Path length still ahead from the start of each leg: the tolerance applies to the end point, whichever
    # leg reaches it (legs can have zero length, e.g. all of them but the first without a plate).
    remaining = np.cumsum(lengths[:, ::-1], axis=1)[:, ::-1]
    visible = np.ones(len(vertices), dtype=bool)
    for leg in range(legs.shape[1]):
        limit = np.minimum(lengths[:, leg], remaining[:, leg] - tol_mm)
        todo = np.flatnonzero(visible & (limit > 0))
        if len(todo) == 0:
            continue
        dirs = legs[todo, leg] / lengths[todo, leg, None]
        t, _ = surfaces.first_hit(vertices[todo, leg], dirs, limit[todo])
        visible[todo[np.isfinite(t)]] = False
    return visible


@dataclass
class Labels:
    """Labels of one stereo pair; float maps are float32 (H, W) with inf where nothing is hit."""

    disp0: np.ndarray
    disp1: np.ndarray
    depth0: np.ndarray
    depth1: np.ndarray
    vessel0: np.ndarray  # uint8 (uint16 past 255 ids): 0 background / skin, k vessel k
    vessel1: np.ndarray
    mask0nocc: np.ndarray  # uint8: 255 visible in both, 128 occluded in the other view, 0 no label / out of frame
    mask1nocc: np.ndarray
    dy0: np.ndarray  # row in the other view - row, px (0 without a plate; inf where no label)
    dy1: np.ndarray
    disp0_vessel: np.ndarray | None = None
    disp1_vessel: np.ndarray | None = None
    hidden0: np.ndarray | None = None  # ids of the first hidden surface under each pixel (0 where none)
    hidden1: np.ndarray | None = None
    timings_s: dict[str, float] = field(default_factory=dict)

    def disparity_range(self) -> tuple[float, float]:
        """(min, max) of the finite disparities of both views (the calib's vmin / vmax); (0, 0) if none."""
        values = np.concatenate([d[np.isfinite(d)] for d in (self.disp0, self.disp1)])
        return (float(values.min()), float(values.max())) if len(values) else (0.0, 0.0)

    def dy_stats(self) -> tuple[float, float]:
        """(mean |dy|, max |dy|) over labelled pixels of both views: calib.txt's dyavg and dymax."""
        values = np.abs(np.concatenate([d[np.isfinite(d)] for d in (self.dy0, self.dy1)]))
        return (float(values.mean()), float(values.max())) if len(values) else (0.0, 0.0)


def _id_image(ids: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    dtype = np.uint8 if ids.max(initial=0) < 256 else np.uint16
    return ids.reshape(shape).astype(dtype)


def _view_labels(
    rig: RigConfig,
    view: int,
    surfaces: SurfaceSet,
    plate: PlatePlanes | None,
    with_masks: bool,
    interface: tuple[SurfaceSet, float] | None = None,
) -> dict[str, np.ndarray]:
    """Disparity, depth, ids, dy and (optionally) the occlusion mask of one view.

    ``interface``: (surface, index) at which rays refract before reaching ``surfaces`` (the skin), or None.
    """
    shape = (rig.height, rig.width)
    origins, directions = (a.reshape(-1, 3) for a in rig.pixel_rays(view))
    other = 1 - view
    if interface is None:
        points, face = trace_camera_rays(origins, directions, surfaces, plate)
        hit = np.flatnonzero(face >= 0)
        col_row, vertices = locate_in_view(rig, points[hit], other, plate)
    else:
        points, face = trace_through_interface(origins, directions, interface[0], surfaces, interface[1])
        hit = np.flatnonzero(face >= 0)
        col_row, converged = locate_through_interface(rig, points[hit], other, interface[0], interface[1])
        hit, col_row = hit[converged], col_row[converged]
    cols, rows = np.meshgrid(np.arange(rig.width, dtype=np.float64), np.arange(rig.height, dtype=np.float64))
    cols, rows = cols.ravel()[hit], rows.ravel()[hit]
    disp = np.full(rig.width * rig.height, np.inf)
    disp[hit] = cols - col_row[:, 0] if view == 0 else col_row[:, 0] - cols
    depth = np.full(rig.width * rig.height, np.inf)
    depth[hit] = points[hit, 2]
    dy = np.full(rig.width * rig.height, np.inf)
    dy[hit] = col_row[:, 1] - rows
    ids = np.zeros(rig.width * rig.height, dtype=np.int64)
    if not surfaces.empty:
        ids[hit] = surfaces.face_ids[face[hit]]
    out = {
        "disp": disp.reshape(shape).astype(np.float32),
        "depth": depth.reshape(shape).astype(np.float32),
        "dy": dy.reshape(shape).astype(np.float32),
        "ids": _id_image(ids, shape),
    }
    if with_masks:
        mask = np.zeros(rig.width * rig.height, dtype=np.uint8)
        in_frame = (
            (col_row[:, 0] >= -0.5)
            & (col_row[:, 0] <= rig.width - 0.5)
            & (col_row[:, 1] >= -0.5)
            & (col_row[:, 1] <= rig.height - 0.5)
        )
        visible = np.zeros(len(hit), dtype=bool)
        visible[in_frame] = visible_along_paths(vertices[in_frame], surfaces)
        mask[hit[in_frame]] = np.where(visible[in_frame], 255, 128)
        out["mask"] = mask.reshape(shape)
    return out


def compute_labels(
    rig: RigConfig,
    surfaces: Sequence[tuple[trimesh.Trimesh, int]],
    plate: PlatePlanes | None = None,
    hidden: Sequence[tuple[trimesh.Trimesh, int]] | None = None,
    hidden_ior: float | None = None,
) -> Labels:
    """Exact labels of both views of ``rig`` for opaque meshes, optionally behind a refracting plate.

    Args:
        rig: the rectified stereo rig.
        surfaces: (mesh, id) pairs of the opaque surfaces (mm, left camera frame); id 0 = background.
        plate: plane-parallel refracting plate (any tilt) between the cameras and the surfaces, or None.
        hidden: optional extra (mesh, id) surfaces, cast on their own (the opaque ``surfaces`` are ignored for
            them), giving ``disp0_vessel`` / ``disp1_vessel``: the disparity of the first hidden surface
            under each pixel (refraction by ``plate`` included).
        hidden_ior: if given, the rays to the hidden surfaces refract at the first opaque surface (the skin,
            smooth-shaded with its vertex normals) into a medium of this index (see
            :mod:`render.labels.skin_refraction`); otherwise they go straight through it. Needs ``plate`` None.

    Returns:
        :class:`Labels` (H, W) maps of both views, with ``timings_s`` of each stage.
    """
    timings: dict[str, float] = {}
    start = time.perf_counter()
    surface_set = SurfaceSet(surfaces)
    timings["build"] = time.perf_counter() - start
    views = []
    for view in (0, 1):
        start = time.perf_counter()
        views.append(_view_labels(rig, view, surface_set, plate, with_masks=True))
        timings[f"view{view}"] = time.perf_counter() - start
    labels = Labels(
        disp0=views[0]["disp"],
        disp1=views[1]["disp"],
        depth0=views[0]["depth"],
        depth1=views[1]["depth"],
        vessel0=views[0]["ids"],
        vessel1=views[1]["ids"],
        mask0nocc=views[0]["mask"],
        mask1nocc=views[1]["mask"],
        dy0=views[0]["dy"],
        dy1=views[1]["dy"],
        timings_s=timings,
    )
    if hidden:
        start = time.perf_counter()
        hidden_set = SurfaceSet(hidden)
        if hidden_ior is not None and plate is not None:
            raise ValueError("hidden_ior (refraction at the skin) cannot be combined with a plate")
        interface = None if hidden_ior is None else (surface_set, float(hidden_ior))
        hidden_views = [
            _view_labels(rig, view, hidden_set, plate, with_masks=False, interface=interface) for view in (0, 1)
        ]
        labels.disp0_vessel, labels.disp1_vessel = hidden_views[0]["disp"], hidden_views[1]["disp"]
        labels.hidden0, labels.hidden1 = hidden_views[0]["ids"], hidden_views[1]["ids"]
        timings["hidden"] = time.perf_counter() - start
    timings["total"] = sum(timings.values())
    return labels


def plate_of(phantom: Any, ior: float | None = None) -> PlatePlanes | None:
    """The phantom's slab as a :class:`PlatePlanes` (None without a slab).

    The index comes from ``ior`` if given, else ``phantom.slab.ior``, else ``phantom.config.slab.ior``, else
    :data:`phantom.scene_config.PMMA_IOR` (PMMA at 850 nm).
    """
    slab = getattr(phantom, "slab", None)
    if slab is None:
        return None
    if ior is None:
        ior = getattr(slab, "ior", None)
    if ior is None:
        ior = getattr(getattr(getattr(phantom, "config", None), "slab", None), "ior", None)
    return PlatePlanes(
        z_near_mm=float(slab.z_near_mm),
        z_far_mm=float(slab.z_far_mm),
        ior=float(PMMA_IOR if ior is None else ior),
        normal=tuple(float(v) for v in getattr(slab, "normal", (0.0, 0.0, 1.0))),  # tilted by a pose
    )


def labels_for_phantom(
    phantom: Any, rig: RigConfig, ior: float | None = None, tissue_ior: float | None = None
) -> Labels:
    """Exact labels of a phantom (:class:`phantom.model.Phantom`) seen by ``rig``.

    ``acrylic``: the opaque surfaces are the background (id 0) and each vessel mesh (its id), behind the slab,
    which refracts (see :func:`plate_of` for its index).

    ``hand``: the first opaque surface is the skin (the tissue mesh, id 0, plus the background if there is one),
    so ``disp*``/``depth*`` label the skin. The vessels are cast on their own for ``disp0_vessel`` /
    ``disp1_vessel`` (the disparity of the top of the vessel under each pixel, inf elsewhere), and ``vessel0`` /
    ``vessel1`` then say which vessel lies under each pixel (0 none). With ``tissue_ior`` the paths to the
    vessels refract at the smooth-shaded skin (pass the renderer's tissue index when its skin is a dielectric);
    with None they go straight through it (for n = 1.4 and a vessel 2 mm deep that moves the label by up to
    ~0.2 px in the paper rig: the vessel looks ~0.6 mm shallower).

    Args:
        phantom: the phantom (meshes in mm, left camera frame).
        rig: the stereo rig.
        ior: override of the slab's refractive index.
        tissue_ior: index of the tissue behind the skin for the vessel labels, or None (straight rays).
    """
    vessels = [(v.mesh, int(v.id)) for v in phantom.vessels]
    background = [(phantom.background.mesh, 0)] if getattr(phantom, "background", None) is not None else []
    tissue = getattr(phantom, "tissue", None)
    plate = plate_of(phantom, ior)
    if tissue is None:
        return compute_labels(rig, background + vessels, plate=plate)
    labels = compute_labels(rig, [(tissue.mesh, 0), *background], plate=plate, hidden=vessels, hidden_ior=tissue_ior)
    labels.vessel0, labels.vessel1 = labels.hidden0, labels.hidden1
    return labels
