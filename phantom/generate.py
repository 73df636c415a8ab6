"""Build a phantom from its config and a seed, and write it: ``phantom.json``, PLY meshes, albedo, config.

``generate_phantom`` reads top to bottom: background (pose, texture seed), slab or tissue, the surfaces that bound
the vessels, vessel placement, then the meshes. Every random choice comes from the one generator it is given,
in that fixed order, so the same seed gives bit-identical arrays.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from phantom.background import make_background
from phantom.common.config import ConfigError, check_seed, check_tables, from_table, load_toml, resolve_preset
from phantom.common.files import (
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_text,
    atomic_write_with,
    check_output_path,
)
from phantom.hand import back_surface, make_tissue
from phantom.heightfield import HeightField
from phantom.layout import Bounds, place_vessels
from phantom.model import Phantom, Slab, Vessel, config_dict
from phantom.pose import pose_phantom
from phantom.scene_config import PhantomConfig, SlabConfig
from phantom.vessels import sweep_tube, union_tree

__all__ = [
    "SCENE_TABLES",
    "PhantomConfig",
    "generate_phantom",
    "load_phantom_config",
    "make_phantom",
    "make_slab",
    "write_phantom",
    "write_phantom_files",
]

log = logging.getLogger(__name__)

SCENE_TABLES = ("phantom", "materials", "lights", "camera_model", "variation")
"""The top-level tables of a scene file: ``[phantom]`` read here, the rest by :mod:`render.scene`."""


def load_phantom_config(path_or_name: str | Path) -> PhantomConfig:
    """Read the ``[phantom]`` table of a scene TOML.

    Args:
        path_or_name: a TOML path, or a preset name in ``scenes/`` such as ``"acrylic"`` or ``"hand"``.

    Returns:
        The validated config (remembering its file for error messages).

    Raises:
        ConfigError: missing file or table, unknown key, wrong type or value out of range (one line).
    """
    path = resolve_preset(path_or_name)
    data = load_toml(path)
    check_tables(data, path, SCENE_TABLES)
    if "phantom" not in data:
        raise ConfigError(f"{path}: missing table [phantom]")
    return from_table(PhantomConfig, data["phantom"], source=str(path), section="phantom").with_source(str(path))


def make_slab(cfg: SlabConfig) -> Slab:
    """The acrylic plate as a closed box from ``z_near_mm`` to ``z_near_mm + thickness_mm``."""
    (x0, x1), (y0, y1) = cfg.x_mm, cfg.y_mm
    z0, z1 = cfg.z_near_mm, cfg.z_far_mm
    centre = [(x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2]
    mesh = trimesh.creation.box(
        extents=[x1 - x0, y1 - y0, z1 - z0], transform=trimesh.transformations.translation_matrix(centre)
    )
    return Slab(thickness_mm=cfg.thickness_mm, z_near_mm=z0, z_far_mm=z1, mesh=mesh, ior=cfg.ior)


def _require_behind(surface_vertices: np.ndarray, front: HeightField, what: str, config: PhantomConfig) -> None:
    """Raise ConfigError if any background vertex is not behind ``front`` (larger z)."""
    gap = surface_vertices[:, 2] - front.z(surface_vertices[:, 0], surface_vertices[:, 1])
    if gap.min() <= 0.0:
        worst = surface_vertices[int(np.argmin(gap))]
        raise ConfigError(
            f"{config.source}: the background reaches {what} at x = {worst[0]:.1f}, y = {worst[1]:.1f} mm; "
            "move phantom.background.z_mm back or lower its tilt_x_deg / tilt_y_deg / curvature_per_mm"
        )


def generate_phantom(config: PhantomConfig, rng: np.random.Generator, seed: int) -> Phantom:
    """Build a phantom: a pure function of ``config`` and the state of ``rng``.

    Args:
        config: the resolved phantom config.
        rng: the generator every random choice is drawn from (derive it from ``seed``).
        seed: recorded in the phantom's metadata.

    Returns:
        The phantom (vessel trees as watertight meshes, background, slab or tissue).

    Raises:
        ConfigError: the layout cannot be satisfied (bounded tries, never an endless retry).
    """
    background = surface = None
    if config.background is not None:
        background, surface = make_background(config.background, rng)
    slab = tissue = None
    if config.scene == "acrylic":
        slab = make_slab(config.slab)
        front = HeightField(slab.z_far_mm, (0.0, 0.0))
        _require_behind(background.mesh.vertices, front, "the slab's far face", config)
        backs: tuple[HeightField, ...] = (surface,)
    else:
        tissue, front = make_tissue(config.tissue, rng)
        tissue_back = back_surface(front, config.tissue.thickness_mm)
        if background is not None:
            _require_behind(background.mesh.vertices, tissue_back, "the tissue's back face", config)
        backs = (tissue_back,)
    trees = place_vessels(config, rng, Bounds(front=front, backs=backs))
    segments = config.vessels.segments_around
    vessels = []
    for number, tree in enumerate(trees, start=1):
        tubes = [sweep_tube(tree.centerline_mm, tree.radius_mm, segments)]
        tubes += [sweep_tube(points, radius, segments) for radius, points in tree.branches]
        vessels.append(
            Vessel(
                id=number,
                diameter_mm=2.0 * tree.radius_mm,
                centerline_mm=tree.centerline_mm,
                branches_mm=[points for _, points in tree.branches],
                mesh=union_tree(tubes),
                branch_diameters_mm=[2.0 * radius for radius, _ in tree.branches],
            )
        )
    return Phantom(config.scene, int(seed), config, vessels, background, slab, tissue)


def make_phantom(config: PhantomConfig, seed: int, accept: Callable[[Phantom], str | None] | None = None) -> Phantom:
    """:func:`generate_phantom` with ``rng = np.random.default_rng(seed)``, then posed if ``[phantom.pose]`` is set.

    Args:
        config: the resolved phantom config.
        seed: the phantom's seed.
        accept: for a posed phantom, refuses a drawn pose by returning a reason (the next draw is tried, see
            :func:`phantom.pose.pose_phantom`); None takes the first draw.
    """
    if not isinstance(config, PhantomConfig):
        raise ConfigError(f"config = {config!r}: allowed: a PhantomConfig (load_phantom_config(scene) gives one)")
    seed = check_seed(seed)
    phantom = generate_phantom(config, np.random.default_rng(seed), seed)
    if config.pose is None:
        return phantom
    return pose_phantom(phantom, config.pose, seed, accept)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")


def config_toml(config: PhantomConfig) -> str:
    """The resolved config as a ``[phantom]`` TOML table that :func:`load_phantom_config` reads back."""

    def tables(table: dict, name: str) -> list[str]:
        lines = [f"[{name}]"]
        nested = []
        for key, value in table.items():
            if isinstance(value, dict):
                nested.append((key, value))
            elif value is not None:
                lines.append(f"{key} = {_toml_value(value)}")
        for key, value in nested:
            lines += ["", *tables(value, f"{name}.{key}")]
        return lines

    header = f"# Resolved phantom config (from {config.source}).\n"
    return header + "\n".join(tables(config_dict(config), "phantom")) + "\n"


def _png16(image: np.ndarray) -> bytes:
    import cv2  # lazily: only writing needs it

    ok, data = cv2.imencode(".png", np.round(np.clip(image, 0.0, 1.0) * 65535.0).astype(np.uint16))
    if not ok:
        raise OSError("could not encode the albedo as PNG")
    return data.tobytes()


def _write_ply(path: Path, mesh: trimesh.Trimesh) -> None:
    atomic_write_with(path, lambda tmp: mesh.export(str(tmp), file_type="ply"))


def write_phantom_files(phantom: Phantom, out_dir: str | Path) -> Path:
    """Write a built phantom into ``out_dir``, every file atomically.

    Files: ``vessels.ply`` (all trees, face attribute ``vessel_id``), ``background.ply`` (with UVs as s, t) and
    ``background_albedo.png`` (16-bit, row 0 = y_min), ``slab.ply`` or ``tissue.ply``, ``phantom.json`` and the
    resolved config ``phantom_config.toml``.

    Returns:
        ``out_dir``.

    Raises:
        OutputPathError: ``out_dir`` cannot be a folder (a file there or on the way, a dataset's root or sample),
            before anything is written.
    """
    check_output_path(out_dir, "out_dir")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _write_ply(out / "vessels.ply", phantom.vessels_mesh())
    if phantom.background is not None:
        _write_ply(out / "background.ply", phantom.background.mesh)
        atomic_write_bytes(out / "background_albedo.png", _png16(phantom.background.albedo))
    if phantom.slab is not None:
        _write_ply(out / "slab.ply", phantom.slab.mesh)
    if phantom.tissue is not None:
        _write_ply(out / "tissue.ply", phantom.tissue.mesh)
    atomic_write_text(out / "phantom_config.toml", config_toml(phantom.config))
    atomic_write_json(out / "phantom.json", phantom.to_json())
    return out


def write_phantom(config: PhantomConfig, seed: int, out_dir: str | Path) -> Path:
    """Build the phantom of ``seed`` and write it into ``out_dir`` (see :func:`write_phantom_files`)."""
    check_output_path(out_dir, "out_dir")  # before the build, not only before the first file
    phantom = make_phantom(config, seed)
    log.debug("phantom %s seed %d: %d vessels", phantom.scene, seed, len(phantom.vessels))
    return write_phantom_files(phantom, out_dir)
