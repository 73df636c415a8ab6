"""Vessel placement: random smooth paths that satisfy every constraint of the scene, or a clear error.

Each tree is drawn from the config (chord length, direction, sideways wiggle of the spline's control points,
depth behind the front surface with a bounded slope, radius) and kept only if it:

- runs within ``direction_spread_deg`` of the layout's main direction (drawn once from ``direction_deg``), its
  centre in its own lane across the region (lanes side by side, one per tree, in random order);
- stays inside the region (``region_x_mm``, ``region_y_mm``) with its whole tube;
- bends no tighter than ``min_radius_of_curvature_mm``;
- keeps its top at least ``clearance_mm`` behind the front surface (slab far face, or the skin) and its surface at
  least ``clearance_mm`` in front of every back surface (background, tissue back face);
- keeps ``spacing_mm`` from every tree placed before it.

Tries are bounded: ``max_attempts`` per tree (and per branch), and ``layouts`` fresh starts of the whole layout;
when every layout fails, :class:`ConfigError` names the keys to change. A branch that cannot be placed is left
out. Distances between trees are checked on the centreline samples with a margin of one sample step, which
makes the check safe for the continuous tubes.
"""

from __future__ import annotations

import logging
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from phantom.common.config import ConfigError
from phantom.heightfield import HeightField
from phantom.scene_config import PhantomConfig
from phantom.vessels import radius_of_curvature, smooth_path

log = logging.getLogger(__name__)

_REASONS = {
    "region": "the tube leaves region_x_mm / region_y_mm",
    "curvature": "a bend is tighter than vessels.min_radius_of_curvature_mm",
    "front": "the top comes closer than clearance_mm to the front surface",
    "back": "the tube comes closer than clearance_mm to the background or tissue back",
    "depth": "no depth in vessels.depth_mm fits the slope limit",
    "spacing": "the tube comes closer than vessels.spacing_mm to another vessel",
}


@dataclass
class VesselPath:
    """The centrelines of one vessel tree before meshing (mm, camera frame)."""

    radius_mm: float
    centerline_mm: np.ndarray
    branches: list[tuple[float, np.ndarray]] = field(default_factory=list)  # (radius_mm, centreline (n, 3))


@dataclass(frozen=True)
class Bounds:
    """The surfaces that bound the vessels: tops ``depth`` behind ``front``, tubes in front of every ``backs``."""

    front: HeightField
    backs: tuple[HeightField, ...]


class _Placed:
    """Centreline samples of the trees accepted so far, for spacing checks."""

    def __init__(self) -> None:
        self.points = np.empty((0, 3))
        self.radii = np.empty(0)
        self.step = 0.0

    def add(self, points: np.ndarray, radius: float) -> None:
        self.points = np.concatenate([self.points, points])
        self.radii = np.concatenate([self.radii, np.full(len(points), radius)])
        self.step = max(self.step, _max_step(points))

    def clear_of(self, points: np.ndarray, radius: float, spacing: float) -> bool:
        return _clear(points, radius, self.points, self.radii, spacing, _max_step(points) / 2 + self.step / 2)


def _max_step(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).max())


def _clear(points: np.ndarray, radius: float, others: np.ndarray, radii: np.ndarray, spacing: float, margin: float):
    """True if every sample is at least radius + other radius + spacing + margin from every other sample."""
    if len(others) == 0 or len(points) == 0:
        return True
    reach = radius + float(radii.max()) + spacing + margin
    pairs = cKDTree(points).sparse_distance_matrix(cKDTree(others), reach, output_type="ndarray")
    if len(pairs) == 0:
        return True
    return bool(np.all(pairs["v"] >= radius + radii[pairs["j"]] + spacing + margin))


def _depth_profile(rng: np.random.Generator, arc: np.ndarray, start: float, low: float, high: float, tilt: float):
    """Depths along ``arc`` going linearly from ``start`` to an end drawn in [low, high] within the slope limit."""
    reach = arc[-1] * np.tan(np.radians(tilt))
    end_low, end_high = max(low, start - reach), min(high, start + reach)
    if end_low > end_high:
        return None
    end = rng.uniform(end_low, end_high)
    return start + (end - start) * arc / arc[-1]


def _lift(xy: np.ndarray, depth: np.ndarray, radius: float, bounds: Bounds) -> np.ndarray:
    """3-D centreline whose top lies ``depth`` behind the front surface."""
    z = bounds.front.z(xy[:, 0], xy[:, 1]) + depth + radius
    return np.column_stack([xy, z])


def _arc(xy: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])


def _check_tube(points: np.ndarray, radius: float, config: PhantomConfig, bounds: Bounds) -> str | None:
    """The first constraint a single tube breaks (a key of ``_REASONS``), or None."""
    (x0, x1), (y0, y1) = config.region_x_mm, config.region_y_mm
    x, y = points[:, 0], points[:, 1]
    if x.min() - radius < x0 or x.max() + radius > x1 or y.min() - radius < y0 or y.max() + radius > y1:
        return "region"
    if radius_of_curvature(points).min() < config.vessels.min_radius_of_curvature_mm:
        return "curvature"
    # A ring is normal to the tangent, so no vertex lies nearer the cameras than z - radius.
    if np.min(points[:, 2] - radius - bounds.front.z(x, y)) < config.clearance_mm - 1e-9:
        return "front"
    for back in bounds.backs:
        if np.min(back.gap_mm(points)) < radius + config.clearance_mm:
            return "back"
    return None


def _lanes(config: PhantomConfig, direction_deg: float, rng: np.random.Generator) -> list[tuple[float, float]]:
    """Side-by-side lanes, one per tree in a random order, as ranges of lateral offset from the region's centre.

    The lateral axis is the main direction turned by +90 degrees. The lanes split the lateral extent of the box
    where the centre of the shortest chord along the main direction may go (so that every lane has room).
    """
    cfg = config.vessels
    phi = np.radians(direction_deg)
    main, lateral = np.array([np.cos(phi), np.sin(phi)]), np.array([-np.sin(phi), np.cos(phi)])
    half = np.abs(main) * cfg.length_mm[0] / 2 + np.abs(lateral) * cfg.wiggle_mm + cfg.radius_range_mm[1]
    (x0, x1), (y0, y1) = config.region_x_mm, config.region_y_mm
    box_half = np.maximum(np.array([x1 - x0, y1 - y0]) / 2 - half, 0.0)
    reach = float(np.abs(lateral) @ box_half)
    edges = np.linspace(-reach, reach, cfg.count + 1)
    return [(float(edges[k]), float(edges[k + 1])) for k in rng.permutation(cfg.count)]


def _sample_main(
    rng: np.random.Generator, config: PhantomConfig, bounds: Bounds, direction_deg: float, lane: tuple[float, float]
) -> tuple[VesselPath | None, str]:
    """One random main path in its lane: (path, "") if its tube meets the one-tube constraints, else (None, reason)."""
    cfg = config.vessels
    radius = rng.uniform(*cfg.radius_range_mm)
    length = rng.uniform(*cfg.length_mm)
    theta = np.radians(direction_deg + rng.uniform(-cfg.direction_spread_deg, cfg.direction_spread_deg))
    along = np.array([np.cos(theta), np.sin(theta)])
    side = np.array([-along[1], along[0]])
    # The chord's centre may go where the chord, the wiggle and the tube stay inside the region: a box.
    half = np.abs(along) * length / 2 + np.abs(side) * cfg.wiggle_mm + radius
    (x0, x1), (y0, y1) = config.region_x_mm, config.region_y_mm
    low = np.array([x0, y0]) + half
    high = np.array([x1, y1]) - half
    if np.any(low > high):
        return None, "region"
    # Its lateral offset comes from the lane; along the main direction it may go anywhere the box allows.
    phi = np.radians(direction_deg)
    main, lateral = np.array([np.cos(phi), np.sin(phi)]), np.array([-np.sin(phi), np.cos(phi)])
    origin = np.array([(x0 + x1) / 2, (y0 + y1) / 2]) + rng.uniform(*lane) * lateral
    a_low, a_high = -np.inf, np.inf
    for axis in range(2):
        if abs(main[axis]) > 1e-12:
            ends = np.sort([(low[axis] - origin[axis]) / main[axis], (high[axis] - origin[axis]) / main[axis]])
            a_low, a_high = max(a_low, ends[0]), min(a_high, ends[1])
        elif not low[axis] <= origin[axis] <= high[axis]:
            return None, "region"
    if a_low > a_high:
        return None, "region"
    centre = origin + rng.uniform(a_low, a_high) * main
    s = np.linspace(-length / 2, length / 2, cfg.control_points)
    offsets = rng.uniform(-cfg.wiggle_mm, cfg.wiggle_mm, cfg.control_points)
    xy = smooth_path(centre + s[:, None] * along + offsets[:, None] * side, cfg.step_mm)
    arc = _arc(xy)
    depth = _depth_profile(rng, arc, rng.uniform(*cfg.depth_mm), *cfg.depth_mm, cfg.tilt_max_deg)
    if depth is None:
        return None, "depth"
    points = _lift(xy, depth, radius, bounds)
    reason = _check_tube(points, radius, config, bounds)
    return (None, reason) if reason else (VesselPath(radius, points), "")


def _sample_branch(
    rng: np.random.Generator, config: PhantomConfig, bounds: Bounds, tree: VesselPath
) -> tuple[tuple[float, np.ndarray] | None, str]:
    """One random branch leaving ``tree``'s main path; (branch, "") if it fits the tree, else (None, reason)."""
    cfg = config.vessels
    main, radius = tree.centerline_mm, tree.radius_mm
    index = int(np.clip(round(rng.uniform(*cfg.branch_position) * (len(main) - 1)), 1, len(main) - 2))
    junction = main[index]
    tangent = main[index + 1, :2] - main[index - 1, :2]
    tangent /= np.linalg.norm(tangent)
    beta = np.radians(rng.uniform(*cfg.branch_angle_deg)) * (1.0 if rng.random() < 0.5 else -1.0)
    along = np.array(
        [np.cos(beta) * tangent[0] - np.sin(beta) * tangent[1], np.sin(beta) * tangent[0] + np.cos(beta) * tangent[1]]
    )
    side = np.array([-along[1], along[0]])
    branch_radius = radius * rng.uniform(*cfg.branch_diameter_ratio)
    length = rng.uniform(*cfg.branch_length_mm)
    count = max(3, round((cfg.control_points - 1) * length / np.mean(cfg.length_mm)) + 1)
    s = np.linspace(0.0, length, count)
    # The wiggle grows from zero at the junction, so the branch leaves at the drawn angle.
    offsets = rng.uniform(-cfg.wiggle_mm, cfg.wiggle_mm, count) * (s / length)
    xy = smooth_path(junction[:2] + s[:, None] * along + offsets[:, None] * side, cfg.step_mm)
    # The branch's centre starts on the main centre: its top starts (radius - branch_radius) deeper.
    start = junction[2] - bounds.front.z(junction[0], junction[1]) - branch_radius
    depth = _depth_profile(rng, _arc(xy), start, *cfg.depth_mm, cfg.tilt_max_deg)
    if depth is None:
        return None, "depth"
    points = _lift(xy, depth, branch_radius, bounds)
    points[0] = junction
    reason = _check_tube(points, branch_radius, config, bounds)
    if reason:
        return None, reason
    # Near its junction the branch is inside the main tube by design; beyond it, it must keep the spacing.
    margin = _max_step(points) / 2 + _max_step(main) / 2
    free = (radius + branch_radius + cfg.spacing_mm + margin) / np.sin(abs(beta)) + cfg.step_mm
    away = points[np.linalg.norm(points - junction, axis=1) > free]
    if len(away) == 0 or not _clear(away, branch_radius, main, np.full(len(main), radius), cfg.spacing_mm, margin):
        return None, "spacing"
    for other_radius, other in tree.branches:
        margin = _max_step(points) / 2 + _max_step(other) / 2
        if not _clear(points, branch_radius, other, np.full(len(other), other_radius), cfg.spacing_mm, margin):
            return None, "spacing"
    return (branch_radius, points), ""


def _place_once(
    config: PhantomConfig, rng: np.random.Generator, bounds: Bounds
) -> tuple[list[VesselPath] | None, int, Counter[str]]:
    """One greedy layout: (trees, 0, _) on success, else (None, number of the tree that found no place, reasons)."""
    cfg = config.vessels
    # Veins (and the paper's line mimics) run roughly side by side: one main direction per layout.
    direction_deg = rng.uniform(*cfg.direction_deg)
    lanes = _lanes(config, direction_deg, rng)
    placed = _Placed()
    trees: list[VesselPath] = []
    for number, lane in enumerate(lanes, start=1):
        failures: Counter[str] = Counter()
        for _ in range(cfg.max_attempts):
            tree, reason = _sample_main(rng, config, bounds, direction_deg, lane)
            if tree is not None and not placed.clear_of(tree.centerline_mm, tree.radius_mm, cfg.spacing_mm):
                tree, reason = None, "spacing"
            if tree is not None:
                break
            failures[reason] += 1
        else:
            return None, number, failures
        for _ in range(cfg.branches_max):
            if rng.random() >= cfg.branch_probability:
                continue
            for _ in range(cfg.max_attempts):
                branch, _ = _sample_branch(rng, config, bounds, tree)
                if branch is not None and placed.clear_of(branch[1], branch[0], cfg.spacing_mm):
                    tree.branches.append(branch)
                    break
            else:
                log.debug("vessel %d: a branch found no place in %d attempts", number, cfg.max_attempts)
        placed.add(tree.centerline_mm, tree.radius_mm)
        for branch_radius, branch_points in tree.branches:
            placed.add(branch_points, branch_radius)
        trees.append(tree)
    return trees, 0, Counter()


def place_vessels(config: PhantomConfig, rng: np.random.Generator, bounds: Bounds) -> list[VesselPath]:
    """Draw ``config.vessels.count`` vessel trees that satisfy every constraint.

    Trees are placed one after the other, each with up to ``max_attempts`` tries; when one finds no place the
    whole layout starts again, up to ``layouts`` times.

    Args:
        config: the phantom's configuration.
        rng: the generator every random choice is drawn from.
        bounds: the front surface and the back surfaces of the scene.

    Returns:
        The trees' centrelines, in placement order.

    Raises:
        ConfigError: no layout was found within the bounded number of tries.
    """
    cfg = config.vessels
    failures: Counter[str] = Counter()
    furthest = 0
    for _ in range(cfg.layouts):
        trees, number, reasons = _place_once(config, rng, bounds)
        if trees is not None:
            return trees
        failures.update(reasons)
        furthest = max(furthest, number)
    worst = max(_REASONS, key=lambda key: failures[key])
    raise ConfigError(
        f"{config.source}: cannot place {cfg.count} vessels ({cfg.layouts} layouts of up to {cfg.max_attempts} "
        f"attempts per vessel reached at most vessel {furthest}; most tries failed because {_REASONS[worst]}); "
        f"lower phantom.vessels.count or length_mm, or widen phantom.region_x_mm {config.region_x_mm!r} / "
        f"region_y_mm {config.region_y_mm!r}"
    )
