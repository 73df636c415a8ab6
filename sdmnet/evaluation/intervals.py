"""Bootstrap confidence intervals over test samples (and training seeds) of mean figures and paired differences.

A percentile bootstrap: draw the test samples with replacement ``resamples`` times, take the mean of each draw,
and report the ``(1 - level) / 2`` and ``(1 + level) / 2`` quantiles of those means. With several training seeds
the figures form a (seeds, samples) matrix and each draw resamples both the seeds and the samples (a two-level
bootstrap), so the interval holds seed noise as well as the choice of test scenes.

A *paired* difference is the mean over the same samples (and seeds) of ``figure(A) - figure(B)``; its interval
comes from bootstrapping those per-sample differences, so what the two methods share (a hard scene) cancels. A
difference whose interval excludes 0 is marked real (``*`` in the tables). Everything is seeded: the same figures,
seed and number of resamples give the same interval on any machine.
"""

from __future__ import annotations

import numbers
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from phantom.common.config import ConfigError, check_seed, is_count
from sdmnet.evaluation.errors import EvalError

INTERVAL_KEYS = ("mae_px", "bad_1_pct")
# A paired interval is "real" only if it clears 0 by more than this (float32 predictions carry ~1e-7 px noise).
REAL_TOLERANCE = 1e-6
# The mask of the flat-map check: a flat map's error is largest on the vessels.
FLAT_CHECK_MASK = "vessel"

INTERVAL_DEFINITIONS = {
    "intervals": (
        "95 % percentile-bootstrap confidence interval of each mean figure: the test samples (and, in an "
        "experiment with several training seeds, the seeds too) are drawn with replacement `resamples` times "
        "(seeded); lo and hi are the 2.5 % and 97.5 % quantiles of the resampled means"
    ),
    "paired": (
        "paired difference A - B of a mean figure over the same test samples (negative: A has the smaller "
        "error), with its bootstrap interval from resampling the per-sample differences; `*` marks an interval "
        "that excludes 0 (a real difference at the 95 % level)"
    ),
}


# The most resamples: 50 times the default; the draws of 100 samples then take 80 MB.
MAX_RESAMPLES = 100_000


@dataclass(frozen=True)
class Bootstrap:
    """How to bootstrap: the number of resamples, the seed and the confidence level."""

    resamples: int = 2000
    seed: int = 0
    level: float = 0.95

    def __post_init__(self) -> None:
        """One :class:`ConfigError` line for settings numpy would fail on deep in the draw (a float count, a
        negative seed) or that mean another interval than meant (``level=95`` for 95 %)."""
        if not is_count(self.resamples) or self.resamples > MAX_RESAMPLES:
            raise ConfigError(
                f"bootstrap resamples = {self.resamples!r}: allowed: an integer >= 1 and <= {MAX_RESAMPLES}"
            )
        check_seed(self.seed, "bootstrap seed")
        level = self.level
        if isinstance(level, bool) or not isinstance(level, numbers.Real) or not 0.0 < level < 1.0:
            raise ConfigError(
                f"bootstrap level = {level!r}: allowed: a fraction in (0, 1), e.g. 0.95 for a 95 % interval"
            )

    def describe(self) -> dict[str, Any]:
        """The settings as written into a JSON document."""
        return {"method": "percentile bootstrap", "resamples": self.resamples, "seed": self.seed, "level": self.level}


def bootstrap_interval(values: Any, boot: Bootstrap = Bootstrap()) -> dict[str, Any] | None:
    """Mean and bootstrap interval of per-sample figures.

    Args:
        values: (N,) per-sample figures, or (S, N) for S training seeds on the same N samples; NaN (or None)
            marks a missing figure and drops that sample (the whole column).
        boot: resamples, seed and level.

    Returns:
        ``{"mean", "lo", "hi", "n", "seeds"}`` (n = samples used), or None when no sample is left.
    """
    array = np.array(values, dtype=np.float64)
    if array.ndim == 1:
        array = array[None, :]
    if array.ndim != 2:
        raise EvalError(f"bootstrap needs (N,) or (S, N) figures, got shape {array.shape}")
    array = array[:, np.all(np.isfinite(array), axis=0)]
    seeds, n = array.shape
    if n == 0 or seeds == 0:
        return None
    rng = np.random.default_rng(boot.seed)
    rows = rng.integers(0, seeds, size=(boot.resamples, seeds)) if seeds > 1 else None
    cols = rng.integers(0, n, size=(boot.resamples, n))
    # The mean of a resampled submatrix = mean over the drawn columns of the mean over the drawn rows.
    row_means = array[rows].mean(axis=1) if rows is not None else np.broadcast_to(array[0], (boot.resamples, n))
    means = np.take_along_axis(row_means, cols, axis=1).mean(axis=1)
    tail = (1.0 - boot.level) / 2.0
    lo, hi = np.quantile(means, [tail, 1.0 - tail])
    mean = float(array.mean())
    # Quantiles of constant draws may differ from the mean by rounding; an interval always holds its mean.
    return {"mean": mean, "lo": float(min(lo, mean)), "hi": float(max(hi, mean)), "n": int(n), "seeds": int(seeds)}


def paired_interval(a: Any, b: Any, boot: Bootstrap = Bootstrap()) -> dict[str, Any] | None:
    """Mean and interval of ``a - b`` over the same samples (and seeds), with ``real``: the interval excludes 0
    (by more than :data:`REAL_TOLERANCE`).

    Args:
        a, b: per-sample figures of two methods, (N,) or (S, N) in the same sample (and seed) order.
        boot: resamples, seed and level.
    """
    a, b = np.array(a, dtype=np.float64), np.array(b, dtype=np.float64)
    if a.shape != b.shape:
        raise EvalError(f"paired figures differ in shape: {a.shape} and {b.shape}")
    out = bootstrap_interval(a - b, boot)
    if out is not None:
        out["real"] = bool(out["lo"] > REAL_TOLERANCE or out["hi"] < -REAL_TOLERANCE)
    return out


def sample_figures(scores: Sequence[Mapping], group: str, mask: str, key: str) -> np.ndarray:
    """One figure of every sample, NaN where missing: ``scores[i][group][mask][key]`` as an (N,) array.

    ``group`` is ``"masks"`` for a method's own figures, ``"reference_flat"`` or ``"reference_plane"`` for an oracle.
    """
    out = []
    for item in scores:
        value = ((item.get(group) or {}).get(mask) or {}).get(key)
        out.append(np.nan if value is None else float(value))
    return np.array(out, dtype=np.float64)


def figure_matrix(runs: Sequence[Sequence[Mapping]], group: str, mask: str, key: str) -> np.ndarray:
    """(S, N) figures of S runs (training seeds) on the same N samples, NaN where missing (:func:`sample_figures`)."""
    return np.stack([sample_figures(run, group, mask, key) for run in runs])


def paired_differences(
    runs_a: Sequence[Sequence[Mapping]],
    runs_b: Sequence[Sequence[Mapping]],
    boot: Bootstrap,
    masks: Sequence[str],
    *,
    group_a: str = "masks",
    group_b: str = "masks",
) -> dict[str, dict[str, dict[str, Any] | None]]:
    """Paired intervals of ``A - B`` per mask for MAE and bad-1 (:func:`paired_interval`).

    Args:
        runs_a, runs_b: per seed, the per-sample score documents of A and B on the same samples in the same order
            (one seed: a one-element list); seed ``i`` of A is paired with seed ``i`` of B.
        boot: resamples, seed and level.
        masks: the mask names.
        group_a, group_b: ``"masks"`` (the method), or ``"reference_plane"`` / ``"reference_flat"`` (an oracle).

    Returns:
        ``{mask: {"mae_px": interval, "bad_1_pct": interval}}``.
    """
    return {
        mask: {
            key: paired_interval(
                figure_matrix(runs_a, group_a, mask, key), figure_matrix(runs_b, group_b, mask, key), boot
            )
            for key in INTERVAL_KEYS
        }
        for mask in masks
    }


def flat_map_check(runs: Sequence[Sequence[Mapping]], boot: Bootstrap) -> dict[str, Any] | None:
    """Is a method better than the flat-map oracle on the vessels? ``runs``: per seed, the per-sample scores.

    The vessels are where a flat map errs most, and a self-supervised run that collapsed to a nearly uniform map
    scores like one there. Returns ``{"mask": "vessel", "mae_minus_flat_px": paired interval, "near_flat": bool}``
    (``near_flat``: the interval does not lie below 0), or None when no sample has a vessel mask.
    """
    diff = paired_interval(
        figure_matrix(runs, "masks", FLAT_CHECK_MASK, "mae_px"),
        figure_matrix(runs, "reference_flat", FLAT_CHECK_MASK, "mae_px"),
        boot,
    )
    if diff is None:
        return None
    return {"mask": FLAT_CHECK_MASK, "mae_minus_flat_px": diff, "near_flat": not diff["hi"] < -REAL_TOLERANCE}


def flat_map_warning(name: str, check: Mapping | None) -> str | None:
    """The one-line warning for a :func:`flat_map_check` that came out ``near_flat`` (None otherwise)."""
    if not check or not check.get("near_flat"):
        return None
    diff = check["mae_minus_flat_px"]
    return (
        f"{name} is not better than a flat map on the vessels (its MAE minus the flat map's: "
        f"{fmt_difference(diff)} px, {diff['n']} samples): a self-supervised run that ended near a flat map scores "
        "like this; look at its disparity maps, and train longer or with other seeds"
    )


def flat_map_warnings(checks: Iterable[tuple[str, Mapping | None]]) -> list[str]:
    """The :func:`flat_map_warning` of every ``(name, check)`` that has one."""
    return [w for name, check in checks if (w := flat_map_warning(name, check))]


def warnings_markdown(warnings: Sequence[str]) -> list[str]:
    """Markdown lines of a ``## Warnings`` section (none without warnings)."""
    return ["", "## Warnings", "", *[f"- {w}." for w in warnings]] if warnings else []


def score_intervals(scores: Sequence[Mapping], boot: Bootstrap, masks: Sequence[str]) -> dict[str, Any]:
    """Intervals of the mean MAE and bad-1 per mask of one method and of the two oracles on the same samples.

    Args:
        scores: the per-sample score documents of :func:`sdmnet.evaluation.metrics.score_sample`.
        boot: resamples, seed and level.
        masks: the mask names to report.

    Returns:
        ``{"bootstrap": settings, "masks": {mask: {key: interval}}, "reference_flat": ..., "reference_plane": ...}``.
    """
    out: dict[str, Any] = {"bootstrap": boot.describe()}
    for group in ("masks", "reference_flat", "reference_plane"):
        table = {
            mask: {key: bootstrap_interval(sample_figures(scores, group, mask, key), boot) for key in INTERVAL_KEYS}
            for mask in masks
        }
        if any(v is not None for figures in table.values() for v in figures.values()):
            out[group] = table
    return out


def spread(matrix: np.ndarray, boot: Bootstrap) -> dict[str, Any]:
    """The figures of S seeds (or runs) on N samples, (S, N), summed up: the mean over seeds of each seed's mean,
    the spread of those means (sd, min, max), each seed's mean (None where it has no figure) and the two-level
    bootstrap interval (:func:`bootstrap_interval`)."""
    per_seed = [float(np.nanmean(row)) if np.isfinite(row).any() else None for row in np.asarray(matrix)]
    values = [v for v in per_seed if v is not None]
    return {
        "mean": float(np.mean(values)) if values else None,
        "sd": float(np.std(values, ddof=1)) if len(values) > 1 else None,
        "min": float(min(values)) if values else None,
        "max": float(max(values)) if values else None,
        "per_seed": per_seed,
        "interval": bootstrap_interval(matrix, boot),
    }


def fmt_spread(figure: Mapping | None) -> str:
    """``0.291 ± 0.012 [0.250, 0.330]`` (mean over seeds ± sd over seeds [bootstrap interval])."""
    if not figure or figure.get("mean") is None:
        return "-"
    sd = "" if figure.get("sd") is None else f" ± {figure['sd']:.3f}"
    interval = figure.get("interval")
    bounds = "" if interval is None else f" [{interval['lo']:.3f}, {interval['hi']:.3f}]"
    return f"{figure['mean']:.3f}{sd}{bounds}"


def fmt_interval(interval: Mapping | None, digits: int = 3) -> str:
    """``0.291 [0.250, 0.330]`` (``-`` for None)."""
    if interval is None:
        return "-"
    return f"{interval['mean']:.{digits}f} [{interval['lo']:.{digits}f}, {interval['hi']:.{digits}f}]"


def fmt_difference(interval: Mapping | None, digits: int = 3) -> str:
    """``-0.120 [-0.200, -0.050] *`` with ``*`` when the paired interval excludes 0 (``-`` for None)."""
    if interval is None:
        return "-"
    values = (interval["mean"], interval["lo"], interval["hi"])
    # A real difference too small for the fixed digits is written in exponent form rather than as "+0.000".
    tiny = interval.get("real") and max(abs(v) for v in values) < 0.5 * 10**-digits
    spec = "+.1e" if tiny else f"+.{digits}f"
    mean, lo, hi = (format(v, spec) for v in values)
    return f"{mean} [{lo}, {hi}]" + (" *" if interval.get("real") else "")


def interval_table(
    rows: Mapping[str, Mapping], masks: Sequence[str], first: str = "method", fmt: Callable = fmt_interval
) -> list[str]:
    """Markdown lines of a table of intervals: one row per name, MAE and bad-1 per mask (``fmt`` writes a cell)."""
    header = [first] + [f"{title} ({mask})" for mask in masks for title in ("MAE px", "bad-1 %")]
    lines = ["| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
    for label, per_mask in rows.items():
        cells = [label]
        for mask in masks:
            figures = per_mask.get(mask) or {}
            cells += [fmt(figures.get(key)) for key in INTERVAL_KEYS]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def paired_markdown(rows: Mapping[str, Mapping], masks: Sequence[str]) -> list[str]:
    """Markdown lines of a paired-difference table: one row per ``"A - B"``, MAE and bad-1 per mask."""
    return interval_table(rows, masks, "difference", fmt_difference)


def interval_markdown(intervals: Mapping, title: str = "method") -> list[str]:
    """Markdown lines: one row per mask and source (the method, then the oracles), MAE and bad-1 with intervals."""
    level = f"{intervals['bootstrap']['level']:.0%}"
    lines = [
        f"| {title} / mask | mean MAE px [{level} interval] | mean bad-1 % [{level} interval] |",
        "|---|---|---|",
    ]
    labels = {"masks": "", "reference_flat": "flat map (oracle), ", "reference_plane": "LSQ plane (oracle), "}
    for group, label in labels.items():
        for mask, figures in (intervals.get(group) or {}).items():
            lines.append(
                f"| {label}{mask} | {fmt_interval(figures.get('mae_px'))} | {fmt_interval(figures.get('bad_1_pct'))} |"
            )
    return lines


__all__ = [
    "INTERVAL_DEFINITIONS",
    "INTERVAL_KEYS",
    "REAL_TOLERANCE",
    "Bootstrap",
    "bootstrap_interval",
    "figure_matrix",
    "fmt_difference",
    "fmt_interval",
    "interval_markdown",
    "interval_table",
    "paired_differences",
    "paired_interval",
    "paired_markdown",
    "sample_figures",
    "score_intervals",
]
