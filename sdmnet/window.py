"""SDMNet's disparity search window from the rig's working range, and the checks that the window fits the data.

A rig declares the working range it is built for (``range_mm = [near, far]`` or ``range_px = [lo, hi]`` in
``scenes/rigs.toml``, :meth:`render.rig.RigConfig.working_disparities`). A preset that names the rig
(``[model] rig = "cpu"``) and sets neither ``min_disp`` nor ``max_disp`` searches::

    min_disp = 4 * floor((lo - margin) / 4),   min_disp + max_disp = 4 * ceil((hi + margin) / 4)

with ``margin = window_margin_px`` (a multiple of 4: whole quarter-resolution levels), so the soft-argmin never
has to reach the window's edge for a disparity of the working range. Training (the cost volume and the region
strategy's margin ``min_disp + max_disp``), evaluation and prediction all read that one window from the run's
config. Outside the working range the user is told: ``sdmnet eval`` reports the share of labelled pixels
outside the window, ``sdmnet predict`` warns when many predictions sit at its edges.

numpy only (no torch), so the config can be resolved anywhere.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any

import numpy as np

from phantom.common.config import ConfigError, UserError
from render.rig import WINDOW_MARGIN_PX, window_from_range  # numpy only, no renderer

log = logging.getLogger("veinstereo.sdmnet")

EDGE_TOL_PX = 1.0  # a prediction this close to a window edge "sits at the edge"
EDGE_WARN_FRACTION = 0.05  # predict warns when more than this share of the pixels sits at an edge
WINDOW_DEFINITION = (
    "lo_px, hi_px: the method's search window [min_disp, min_disp + max_disp] px; labelled: pixels with a finite "
    "label; outside: labelled pixels with a label < lo_px or > hi_px; outside_pct = 100 outside / labelled"
)


def rig_window(rig: str, margin_px: int) -> tuple[int, int]:
    """``(min_disp, max_disp)`` from the working range of a rig (a name in ``scenes/rigs.toml`` or a TOML path)."""
    from render.rig import load_rig

    cfg = load_rig(rig)
    found = cfg.working_disparities()
    if found is None:
        raise ConfigError(
            f"rig '{rig}' declares no working range: add range_mm = [near, far] (or range_px = [lo, hi]) to it, "
            "or set min_disp and max_disp in the preset"
        )
    return window_from_range(found[0], found[1], margin_px)


def resolve_model_table(table: Mapping[str, Any], source: str) -> dict[str, Any]:
    """A preset's ``[model]`` table with ``min_disp`` and ``max_disp`` filled in from its rig where not set.

    A table that sets both keys keeps them (the explicit window wins); one that names a ``rig`` and sets
    neither gets the rig's window; setting only one of the two next to a rig is an error.
    """
    out = dict(table)
    rig = out.get("rig", "")
    given = [key for key in ("min_disp", "max_disp") if key in out]
    if not rig or len(given) == 2:
        return out
    if given:
        raise ConfigError(
            f"{source}: [model] sets '{given[0]}' but not the other: set both min_disp and max_disp, or neither "
            f"(then the window follows from rig '{rig}')"
        )
    if not isinstance(rig, str):
        raise ConfigError(f"{source}: key 'model.rig' = {rig!r} must be a string")
    margin = out.get("window_margin_px", WINDOW_MARGIN_PX)
    if isinstance(margin, bool) or not isinstance(margin, int):
        raise ConfigError(f"{source}: key 'model.window_margin_px' = {margin!r} must be an integer")
    try:
        out["min_disp"], out["max_disp"] = rig_window(rig, margin)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    except UserError as exc:  # an unknown rig name, or a rig file that cannot be read
        raise ConfigError(f"{source}: key 'model.rig' = {rig!r}: {exc}") from None
    return out


def window_of(config: Mapping[str, Any] | None) -> tuple[int, int] | None:
    """The window ``(lo, hi)`` px of a method's config dict (``{'model': {'min_disp', 'max_disp'}}``), or None."""
    model = (config or {}).get("model")
    if not isinstance(model, Mapping) or "max_disp" not in model:
        return None
    lo = int(model.get("min_disp", 0))
    return lo, lo + int(model["max_disp"])


def outside_share(labels: np.ndarray | None, window: tuple[int, int]) -> dict[str, float | int]:
    """Labelled pixels outside the search window.

    Args:
        labels: (H, W) disparity labels in px, non-finite where unlabelled (None: no labels).
        window: ``(lo, hi)`` px.

    Returns:
        ``labelled`` (finite labels), ``outside`` (labels < lo or > hi) and ``outside_pct`` (NaN without labels).
    """
    if labels is None:
        return {"labelled": 0, "outside": 0, "outside_pct": float("nan")}
    values = np.asarray(labels, dtype=np.float64)
    values = values[np.isfinite(values)]
    outside = int(np.count_nonzero((values < window[0]) | (values > window[1])))
    pct = 100.0 * outside / values.size if values.size else float("nan")
    return {"labelled": int(values.size), "outside": outside, "outside_pct": pct}


def edge_share(disp: np.ndarray, window: tuple[int, int], tol_px: float = EDGE_TOL_PX) -> float:
    """Share (0-1) of the finite predictions within ``tol_px`` of either edge of the window."""
    values = np.asarray(disp, dtype=np.float64)
    values = values[np.isfinite(values)]
    if not values.size:
        return 0.0
    at_edge = (values <= window[0] + tol_px) | (values >= window[1] - tol_px)
    return float(np.count_nonzero(at_edge)) / values.size


def warn_at_edges(disp: np.ndarray, window: tuple[int, int] | None, name: str) -> float:
    """Log a warning when more than 5 % of a prediction sits at the window's edges; returns the share (0-1)."""
    if window is None:
        return 0.0
    share = edge_share(disp, window)
    if share > EDGE_WARN_FRACTION:
        log.warning(
            "%s: %.1f %% of the predicted disparities sit within %.0f px of the search window's edges [%d, %d] px: "
            "the scene is probably outside the rig's working range (widen range_mm of the rig or set "
            "min_disp/max_disp in the preset, then retrain)",
            name,
            100.0 * share,
            EDGE_TOL_PX,
            window[0],
            window[1],
        )
    return share
