"""``sdmnet compare``: several methods (SDMNet runs and SGBM) on the same split and masks, one table, one figure.

Writes ``CMP/comparison.md`` and ``CMP/comparison.json`` (the mean figures of every method, rows = methods),
``CMP/comparison.png`` (rows = samples; columns = left image, label, then each method's disparity and error, all
on one disparity scale and one error scale) and, per method, the full evaluation of :mod:`sdmnet.evaluate` in
``CMP/methods/NAME/``.
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from phantom.common.cli import add_command
from phantom.common.files import atomic_write_json, atomic_write_text
from sdmnet.eval_cli import add_data_arguments
from sdmnet.figures import colorize_disparity, colorize_error, colour_bar, grey_rgb, grid, write_rgb
from sdmnet.methods import EvalError, load_checkpoint_method
from sdmnet.readers import detect_format, list_samples
from sdmnet.report import fmt_figure, thumb, write_evaluation
from sdmnet.scoring import Scored, error_map, score_split, shared_scale

log = logging.getLogger(__name__)

FIGURE_SAMPLES = 8
TABLE_COLUMNS = [
    ("mae_px", "MAE px"),
    ("bad_1_pct", "bad-1 %"),
    ("bad_3_pct", "bad-3 %"),
    ("d1_pct", "D1 %"),
    ("depth_mae_mm", "depth MAE mm"),
]


def unique_names(names: Sequence[str]) -> list[str]:
    """Method names made unique by a numeric suffix (two runs may share a folder name)."""
    out: list[str] = []
    for name in names:
        candidate, k = name, 2
        while candidate in out:
            candidate, k = f"{name}-{k}", k + 1
        out.append(candidate)
    return out


def comparison_figure(per_method: dict[str, list[Scored]], scale: dict) -> np.ndarray:
    """Rows = samples; columns = left image, label, then each method's disparity and |error|."""
    lo, hi = scale["disparity_px"]
    error_max = scale["error_px"][1]
    first = next(iter(per_method.values()))
    rows = []
    for i, result in enumerate(first[:FIGURE_SAMPLES]):
        label = result.sample.disp if result.sample.disp is not None else np.full(result.disp.shape, np.inf)
        row = [thumb(grey_rgb(result.sample.left)), thumb(colorize_disparity(label, lo, hi))]
        for results in per_method.values():
            row += [
                thumb(colorize_disparity(results[i].disp, lo, hi)),
                thumb(colorize_error(error_map(results[i]), error_max)),
            ]
        rows.append(row)
    titles = ["left image", "label"]
    for name in per_method:
        titles += [f"{name}: disparity", f"{name}: |error|"]
    width = min(sum(t.shape[1] for t in rows[0][:2]), 512)
    return grid(
        rows,
        titles,
        row_titles=[r.sample.name for r in first[:FIGURE_SAMPLES]],
        footer=[colour_bar(width, lo, hi, "disparity"), colour_bar(width, 0.0, error_max, "error")],
    )


def comparison_markdown(docs: dict[str, dict], data: str, split: str) -> str:
    """One table: rows = methods, columns = the key figures on each mask, then reconstruction SSIM and L1."""
    masks = [m for m in ("all", "nocc", "vessel") if any(m in d["mean"]["masks"] for d in docs.values())]
    header = ["method"]
    for mask in masks:
        header += [f"{title} ({mask})" for _, title in TABLE_COLUMNS]
    header += ["SSIM", "L1 (0-255)", "s / pair"]
    n = len(next(iter(docs.values()))["samples"])
    lines = [
        f"# Comparison on {data} (split {split}, {n} samples)",
        "",
        "Means over samples; the definitions are in each method's metrics.json.",
        "",
        "| " + " | ".join(header) + " |",
        "|---" * len(header) + "|",
    ]
    for name, doc in docs.items():
        cells = [name]
        for mask in masks:
            figures = doc["mean"]["masks"].get(mask, {})
            cells += [fmt_figure(figures.get(key)) for key, _ in TABLE_COLUMNS]
        rec = doc["mean"].get("reconstruction", {})
        cells += [fmt_figure(rec.get("ssim")), fmt_figure(rec.get("l1")), fmt_figure(doc["mean"].get("seconds"))]
        lines.append("| " + " | ".join(cells) + " |")
    flat = next(iter(docs.values()))["mean"].get("reference_flat")
    if flat:
        cells = ["flat map at the label median (oracle reference)"]
        for mask in masks:
            figures = flat.get(mask, {})
            cells += [fmt_figure(figures.get("mae_px")), fmt_figure(figures.get("bad_1_pct"))]
            cells += ["-"] * (len(TABLE_COLUMNS) - 2)
        cells += ["-", "-", "-"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def compare(
    data: str | Path,
    split: str,
    methods: Sequence[Callable],
    out: str | Path,
    *,
    fmt: str | None = None,
    error_max: float = 3.0,
    limit: int | None = None,
) -> dict[str, dict]:
    """Score every method on the same samples and write the table, the figure and each method's evaluation.

    Args:
        data: the dataset folder.
        split: the split to score.
        methods: callables ``(left, right, calib) -> (H, W) disparity`` with a ``name``.
        out: output folder.
        fmt: the dataset format, or None to detect it.
        error_max: top of the shared error colour scale in px.
        limit: score only the first ``limit`` samples.

    Returns:
        ``{method name: its metrics.json document}``.
    """
    if not methods:
        raise EvalError("nothing to compare: give --runs RUN ... and/or --sgbm")
    out = Path(out)
    fmt = fmt or detect_format(data)
    refs = list_samples(data, split, fmt)[:limit]
    names = unique_names([getattr(m, "name", "method") for m in methods])
    per_method = {name: score_split(refs, m) for name, m in zip(names, methods, strict=True)}
    scale = shared_scale(next(iter(per_method.values())), error_max)
    docs = {}
    for (name, results), method in zip(per_method.items(), methods, strict=True):
        docs[name] = write_evaluation(
            results, method, out / "methods" / name, data=str(data), split=split, fmt=fmt, scale=scale
        )
        docs[name]["method"] = name
    write_rgb(out / "comparison.png", comparison_figure(per_method, scale))
    atomic_write_text(out / "comparison.md", comparison_markdown(docs, str(data), split))
    atomic_write_json(
        out / "comparison.json",
        {
            "data": str(data),
            "split": split,
            "format": fmt,
            "scales": scale,
            "methods": {name: {"config": d["method_config"], "mean": d["mean"]} for name, d in docs.items()},
            "definitions": next(iter(docs.values()))["definitions"],
        },
    )
    return docs


def compare_command(args: argparse.Namespace) -> int:
    """``sdmnet compare``."""
    from sdmnet.sgbm import SGBMMatcher, tuned_params

    methods: list[Callable] = [load_checkpoint_method(run, args.device) for run in args.runs]
    if args.sgbm:
        methods.append(SGBMMatcher(tuned_params(args.data, args.format, args.sgbm_params, args.out)))
    compare(args.data, args.split, methods, args.out, fmt=args.format, error_max=args.error_max, limit=args.limit)
    print(Path(args.out) / "comparison.md")
    print(Path(args.out) / "comparison.png")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Register ``sdmnet compare``."""
    parser = add_command(
        subparsers,
        "compare",
        compare_command,
        help="score several SDMNet runs and SGBM on one split: one table (comparison.md) and one figure",
        example="sdmnet compare --data data/acrylic-cpu --runs runs/full runs/baseline --sgbm --out runs/compare",
    )
    add_data_arguments(parser)
    parser.add_argument("--runs", nargs="*", default=[], help="run folders (RUN/ckpt.pt) or checkpoint files")
    parser.add_argument("--sgbm", action="store_true", help="add OpenCV SGBM (tuned once on DATA/val)")
    parser.add_argument("--sgbm-params", help="SGBM parameter JSON (default DATA/sgbm_params.json)")
    parser.add_argument("--device", default="cpu", help="torch device of the checkpoints")
    parser.add_argument("--out", required=True, help="output folder")


__all__ = ["compare", "comparison_figure", "comparison_markdown", "register", "unique_names"]
