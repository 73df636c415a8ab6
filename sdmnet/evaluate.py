"""``sdmnet eval``: score a method (an SDMNet checkpoint or SGBM) against the labels of one split.

Writes ``EVAL/metrics.json`` (every figure per sample and mean, the definitions and the masks used),
``EVAL/summary.md`` (tables), per sample ``EVAL/samples/NAME/{disp0.pfm, disp0.png, error0.png}`` with every
colour map on one shared scale, and ``EVAL/figure.png`` in the paper's Fig. 9 layout (top to bottom: left image,
label, prediction, error map; one column per sample).

A *method* is any callable ``method(left, right, calib) -> (H, W) disparity`` with a ``name`` and a ``config``.
The right view's disparity, needed for the right view's reconstruction score, comes from the mirrored pair:
``d_r = flip(method(flip(I_r), flip(I_l)))`` (mirroring keeps disparities positive and in the same window).
"""

from __future__ import annotations

import argparse
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from phantom.common.cli import add_command
from phantom.common.config import UserError
from phantom.common.files import atomic_write_json, atomic_write_text
from render.formats import Calib, write_pfm
from sdmnet.figures import colorize_disparity, colorize_error, colour_bar, grey_rgb, grid, write_rgb
from sdmnet.metrics import DEFINITIONS, MASK_DEFINITIONS, MASK_NAMES, mean_scores, score_sample
from sdmnet.readers import FORMATS, EvalSample, list_samples

log = logging.getLogger(__name__)

FIGURE_SAMPLES = 6
TILE_MAX_WIDTH = 320


class EvalError(UserError, ValueError):
    """Bad input to an evaluation, worded as one line."""


@dataclass
class CheckpointMethod:
    """An SDMNet checkpoint as a method (``sdmnet.inference.load_predictor``)."""

    name: str
    predictor: Any
    config: dict

    def __call__(self, left: np.ndarray, right: np.ndarray, calib: Calib | None = None) -> np.ndarray:
        return np.asarray(self.predictor(left, right, calib), dtype=np.float32)


def checkpoint_file(path: str | Path) -> Path:
    """A checkpoint file, or ``RUN/ckpt.pt`` for a run folder; one line if neither exists."""
    path = Path(path)
    if path.is_dir():
        path = path / "ckpt.pt"
    if not path.is_file():
        raise EvalError(f"{path}: checkpoint not found (give RUN/ckpt.pt or the run folder)")
    return path


def load_checkpoint_method(checkpoint: str | Path, device: str = "cpu", name: str | None = None) -> CheckpointMethod:
    """Wrap ``sdmnet.inference.load_predictor(checkpoint, device)`` as a method named after its run folder."""
    path = checkpoint_file(checkpoint)
    try:
        from sdmnet.inference import load_predictor
    except ImportError as exc:
        raise EvalError(f"SDMNet inference is not available ({exc}); use --method sgbm") from None
    predictor = load_predictor(path, device=device)
    config = dict(getattr(predictor, "config", {}) or {})
    return CheckpointMethod(name or path.parent.name or "sdmnet", predictor, {"checkpoint": str(path), **config})


def load_method(
    *,
    checkpoint: str | Path | None = None,
    method: str | None = None,
    data: str | Path | None = None,
    fmt: str | None = None,
    sgbm_params: str | Path | None = None,
    out: str | Path = ".",
    device: str = "cpu",
) -> Callable:
    """The method a command line asks for: ``--checkpoint`` or ``--method sgbm`` (tuned on ``DATA/val``)."""
    if (checkpoint is None) == (method is None):
        raise EvalError("give exactly one of --checkpoint RUN/ckpt.pt and --method sgbm")
    if checkpoint is not None:
        return load_checkpoint_method(checkpoint, device)
    if method != "sgbm":
        raise EvalError(f"--method {method!r} is unknown; allowed: sgbm")
    from sdmnet.sgbm import SGBMMatcher, SGBMParams, load_params, tuned_params

    if data is not None:
        return SGBMMatcher(tuned_params(data, fmt, sgbm_params, out))
    return SGBMMatcher(load_params(sgbm_params) if sgbm_params else SGBMParams())


def predict_both(method: Callable, left: np.ndarray, right: np.ndarray, calib: Calib | None) -> tuple:
    """Left- and right-view disparities of one pair (the right one from the mirrored pair), (H, W) px each."""
    d_left = np.asarray(method(left, right, calib), dtype=np.float32)
    d_right = np.fliplr(np.asarray(method(np.fliplr(right).copy(), np.fliplr(left).copy(), calib), np.float32))
    if d_left.shape != left.shape:
        raise EvalError(f"{getattr(method, 'name', 'method')} returned shape {d_left.shape} for images {left.shape}")
    return d_left, np.ascontiguousarray(d_right)


def clean(value: Any) -> Any:
    """Nested figures with non-finite floats turned into None (JSON has no inf or nan)."""
    if isinstance(value, dict):
        return {k: clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [clean(v) for v in value]
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


# ------------------------------------------------------------------------------------------- scoring
@dataclass
class Scored:
    """One evaluated sample: its data, both predictions and its figures."""

    sample: EvalSample
    disp: np.ndarray
    disp_right: np.ndarray
    seconds: float
    scores: dict


def score_split(samples: Sequence, method: Callable, *, reconstruction: bool = True) -> list[Scored]:
    """Run ``method`` on every sample (``SampleRef`` or ``EvalSample``) and score it; a progress bar."""
    results = []
    for item in tqdm(samples, desc=f"eval {getattr(method, 'name', 'method')}", unit="pair"):
        sample = item.load() if hasattr(item, "load") else item
        start = time.perf_counter()
        d_left, d_right = predict_both(method, sample.left, sample.right, sample.calib)
        seconds = time.perf_counter() - start
        calib = sample.calib
        scores = score_sample(
            d_left,
            sample.disp,
            sample.masks or None,
            focal_baseline=None if calib is None else calib.focal_px * calib.baseline_mm,
            doffs=0.0 if calib is None else calib.doffs,
            left=sample.left if reconstruction else None,
            right=sample.right if reconstruction else None,
            disp_right_pred=d_right,
        )
        results.append(Scored(sample, d_left, d_right, seconds, scores))
    return results


def shared_scale(results: Sequence[Scored], error_max: float) -> dict[str, list[float]]:
    """One disparity scale for every map: the range of all labels (else the 1st-99th percentile of predictions)."""
    labels = [r.sample.disp[np.isfinite(r.sample.disp)] for r in results if r.sample.disp is not None]
    values = np.concatenate(labels) if labels and sum(v.size for v in labels) else np.array([])
    if values.size:
        lo, hi = float(values.min()), float(values.max())  # labels are exact: no outliers to clip
    else:
        values = np.concatenate([r.disp[np.isfinite(r.disp)].ravel() for r in results] + [np.zeros(1)])
        lo, hi = np.percentile(values, [1, 99])
    if hi - lo < 1.0:
        lo, hi = lo - 0.5, hi + 0.5
    return {"disparity_px": [float(np.floor(lo)), float(np.ceil(hi))], "error_px": [0.0, float(error_max)]}


def error_map(result: Scored) -> np.ndarray:
    """|prediction - label| in px, inf where there is no label."""
    if result.sample.disp is None:
        return np.full(result.disp.shape, np.inf)
    with np.errstate(invalid="ignore"):
        return np.where(np.isfinite(result.sample.disp), np.abs(result.disp - result.sample.disp), np.inf)


def thumb(rgb: np.ndarray, max_width: int = TILE_MAX_WIDTH) -> np.ndarray:
    """Shrink an RGB tile to ``max_width`` (nearest neighbour, so colours stay on the scale)."""
    import cv2

    if rgb.shape[1] <= max_width:
        return rgb
    scale = max_width / rgb.shape[1]
    return cv2.resize(rgb, (max_width, max(1, round(rgb.shape[0] * scale))), interpolation=cv2.INTER_NEAREST)


# -------------------------------------------------------------------------------------------- output
def write_sample_maps(result: Scored, folder: Path, scale: dict) -> dict[str, str]:
    """``disp0.pfm`` (the prediction), ``disp0.png`` and ``error0.png`` on the shared scale."""
    lo, hi = scale["disparity_px"]
    write_pfm(folder / "disp0.pfm", result.disp)
    write_rgb(folder / "disp0.png", colorize_disparity(result.disp, lo, hi))
    write_rgb(folder / "error0.png", colorize_error(error_map(result), scale["error_px"][1]))
    return {"disp0": "disp0.pfm", "disp0_png": "disp0.png", "error0_png": "error0.png"}


def fig9(results: Sequence[Scored], scale: dict, title: str) -> np.ndarray:
    """The paper's Fig. 9 layout: rows left image / label / prediction / error, one column per sample."""
    lo, hi = scale["disparity_px"]
    shown = list(results[:FIGURE_SAMPLES])
    columns = [
        [
            thumb(grey_rgb(r.sample.left)),
            thumb(
                colorize_disparity(
                    r.sample.disp if r.sample.disp is not None else np.full(r.disp.shape, np.inf), lo, hi
                )
            ),
            thumb(colorize_disparity(r.disp, lo, hi)),
            thumb(colorize_error(error_map(r), scale["error_px"][1])),
        ]
        for r in shown
    ]
    rows = [list(row) for row in zip(*columns, strict=True)]
    width = min(sum(t.shape[1] for t in rows[0]), 512)
    return grid(
        rows,
        [r.sample.name for r in shown],
        row_titles=["left image", "label", f"{title}: disparity", f"{title}: |error|"],
        footer=[colour_bar(width, lo, hi, "disparity"), colour_bar(width, 0.0, scale["error_px"][1], "error")],
    )


def metrics_document(results: Sequence[Scored], *, method: Any, data: str, split: str, fmt: str, scale: dict) -> dict:
    """The content of ``metrics.json``."""
    samples = [{"name": r.sample.name, "path": str(r.sample.path), "seconds": r.seconds, **r.scores} for r in results]
    used = sorted({m for r in results for m in r.scores["masks"]}, key=MASK_NAMES.index)
    return clean(
        {
            "method": getattr(method, "name", "method"),
            "method_config": getattr(method, "config", {}),
            "data": data,
            "split": split,
            "format": fmt,
            "definitions": DEFINITIONS,
            "masks": {m: MASK_DEFINITIONS[m] for m in used},
            "scales": scale,
            "samples": samples,
            "mean": {
                **mean_scores([r.scores for r in results]),
                "seconds": float(np.mean([r.seconds for r in results])),
            },
        }
    )


def fmt_figure(value: Any, digits: int = 3) -> str:
    if value is None:
        return "-"
    if isinstance(value, int):
        return str(value)
    return f"{value:.{digits}f}"


MASK_COLUMNS = [
    ("pixels", "pixels"),
    ("mae_px", "MAE px"),
    ("rmse_px", "RMSE px"),
    ("bad_0.5_pct", "bad-0.5 %"),
    ("bad_1_pct", "bad-1 %"),
    ("bad_2_pct", "bad-2 %"),
    ("bad_3_pct", "bad-3 %"),
    ("d1_pct", "D1 %"),
    ("depth_mae_mm", "depth MAE mm"),
    ("depth_rmse_mm", "depth RMSE mm"),
]


def summary_markdown(doc: dict) -> str:
    """``summary.md``: the mean figures per mask, KITTI 2012 and reconstruction scores, then one row per sample."""
    mean = doc["mean"]
    lines = [
        f"# {doc['method']} on {doc['data']} (split {doc['split']}, {doc['format']}, {len(doc['samples'])} samples)",
        "",
        "## Mean over samples",
        "",
        "| mask | " + " | ".join(title for _, title in MASK_COLUMNS) + " |",
        "|---" * (len(MASK_COLUMNS) + 1) + "|",
    ]
    for mask, figures in mean["masks"].items():
        cells = [fmt_figure(figures.get(key), 0 if key == "pixels" else 3) for key, _ in MASK_COLUMNS]
        lines.append(f"| {mask} | " + " | ".join(cells) + " |")
    flat = mean.get("reference_flat", {})
    for mask, figures in flat.items():
        cells = ["-"] * len(MASK_COLUMNS)
        cells[1] = fmt_figure(figures.get("mae_px"))
        cells[4] = fmt_figure(figures.get("bad_1_pct"))
        lines.append(f"| {mask}: flat map at the label median (oracle reference) | " + " | ".join(cells) + " |")
    k12, rec = mean.get("kitti2012", {}), mean.get("reconstruction", {})
    lines += [
        "",
        f"KITTI 2012: Out-Noc (3 px) {fmt_figure(k12.get('out_noc_3px_pct'))} %, "
        f"Out-All (3 px) {fmt_figure(k12.get('out_all_3px_pct'))} %. "
        f"Reconstruction (section 5.4): SSIM {fmt_figure(rec.get('ssim'))}, L1 {fmt_figure(rec.get('l1'))} (0-255). "
        f"Mean time per pair (both views) {fmt_figure(mean.get('seconds'))} s.",
        "",
        "## Per sample",
        "",
        "| sample | MAE all px | MAE nocc px | MAE vessel px | bad-1 all % | D1 all % | depth MAE all mm | SSIM | L1 |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for s in doc["samples"]:
        m = s["masks"]
        lines.append(
            f"| {s['name']} | "
            + " | ".join(
                [
                    fmt_figure(m.get("all", {}).get("mae_px")),
                    fmt_figure(m.get("nocc", {}).get("mae_px")),
                    fmt_figure(m.get("vessel", {}).get("mae_px")),
                    fmt_figure(m.get("all", {}).get("bad_1_pct")),
                    fmt_figure(m.get("all", {}).get("d1_pct")),
                    fmt_figure(m.get("all", {}).get("depth_mae_mm")),
                    fmt_figure(s["reconstruction"].get("ssim")),
                    fmt_figure(s["reconstruction"].get("l1")),
                ]
            )
            + " |"
        )
    lines += ["", "## Definitions", ""]
    lines += [f"- `{k}`: {v}" for k, v in doc["definitions"].items()]
    lines += [f"- mask `{k}`: {v}" for k, v in doc["masks"].items()]
    return "\n".join(lines) + "\n"


def evaluate(
    data: str | Path,
    split: str,
    method: Callable,
    out: str | Path,
    *,
    fmt: str | None = None,
    error_max: float = 3.0,
    limit: int | None = None,
) -> dict:
    """Score ``method`` on one split and write every output into ``out``.

    Args:
        data: the dataset folder (ours, KITTI 2012/2015 or Middlebury 2014).
        split: ``train``, ``val`` or ``test``.
        method: a callable ``(left, right, calib) -> (H, W) disparity`` (see :func:`load_method`).
        out: output folder.
        fmt: the format, or None to detect it.
        error_max: top of the error colour scale in px.
        limit: score only the first ``limit`` samples.

    Returns:
        The ``metrics.json`` document.
    """
    from sdmnet.readers import detect_format

    if error_max <= 0:
        raise EvalError(f"--error-max {error_max} must be > 0 px")
    fmt = fmt or detect_format(data)
    refs = list_samples(data, split, fmt)[:limit]
    results = score_split(refs, method)
    scale = shared_scale(results, error_max)
    return write_evaluation(results, method, out, data=str(data), split=split, fmt=fmt, scale=scale)


def write_evaluation(
    results: Sequence[Scored], method: Any, out: str | Path, *, data: str, split: str, fmt: str, scale: dict
) -> dict:
    """Write ``metrics.json``, ``summary.md``, the per-sample maps and ``figure.png``; return the document."""
    out = Path(out)
    doc = metrics_document(results, method=method, data=data, split=split, fmt=fmt, scale=scale)
    for result, entry in zip(results, doc["samples"], strict=True):
        entry["files"] = {
            k: f"samples/{result.sample.name}/{v}"
            for k, v in write_sample_maps(result, out / "samples" / result.sample.name, scale).items()
        }
    write_rgb(out / "figure.png", fig9(results, scale, doc["method"]))
    atomic_write_json(out / "metrics.json", doc)
    atomic_write_text(out / "summary.md", summary_markdown(doc))
    return doc


# ----------------------------------------------------------------------------------------------- CLI
def add_method_arguments(parser: argparse.ArgumentParser) -> None:
    """``--checkpoint`` | ``--method sgbm``, ``--sgbm-params``, ``--device``."""
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--checkpoint", help="SDMNet checkpoint (RUN/ckpt.pt or the run folder)")
    group.add_argument("--method", choices=("sgbm",), help="a classical baseline instead of a checkpoint")
    parser.add_argument(
        "--sgbm-params",
        help="SGBM parameter JSON (eval: default DATA/sgbm_params.json, tuned on DATA/val if missing; "
        "predict: OpenCV-style defaults unless given)",
    )
    parser.add_argument("--device", default="cpu", help="torch device of the checkpoint (cpu, cuda)")


def eval_command(args: argparse.Namespace) -> int:
    """``sdmnet eval``."""
    method = load_method(
        checkpoint=args.checkpoint,
        method=args.method,
        data=args.data,
        fmt=args.format,
        sgbm_params=args.sgbm_params,
        out=args.out,
        device=args.device,
    )
    doc = evaluate(args.data, args.split, method, args.out, fmt=args.format, error_max=args.error_max, limit=args.limit)
    mean = doc["mean"]["masks"]
    for mask, figures in mean.items():
        log.info(
            "%s %s: MAE %s px, bad-1 %s %%, D1 %s %%",
            doc["method"],
            mask,
            fmt_figure(figures.get("mae_px")),
            fmt_figure(figures.get("bad_1_pct")),
            fmt_figure(figures.get("d1_pct")),
        )
    print(Path(args.out) / "summary.md")
    return 0


def add_data_arguments(parser: argparse.ArgumentParser) -> None:
    """``--data``, ``--split``, ``--format``, ``--error-max``, ``--limit``."""
    parser.add_argument("--data", required=True, help="dataset folder (ours, KITTI 2012/2015, Middlebury 2014)")
    parser.add_argument("--split", default="test", help="split to score (train, val, test)")
    parser.add_argument("--format", choices=FORMATS, help="dataset format (default: detected)")
    parser.add_argument("--error-max", type=float, default=3.0, help="top of the error colour scale in px")
    parser.add_argument("--limit", type=int, help="score only the first N samples")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Register ``sdmnet eval``."""
    parser = add_command(
        subparsers,
        "eval",
        eval_command,
        help="score a checkpoint or SGBM against the labels of a split (metrics.json, summary.md, maps)",
        example="sdmnet eval --data data/acrylic-cpu --split test --checkpoint runs/sdmnet-cpu/ckpt.pt --out runs/eval",
    )
    add_data_arguments(parser)
    add_method_arguments(parser)
    parser.add_argument("--out", required=True, help="output folder")


__all__ = [
    "CheckpointMethod",
    "EvalError",
    "Scored",
    "evaluate",
    "load_checkpoint_method",
    "load_method",
    "metrics_document",
    "predict_both",
    "register",
    "score_split",
    "shared_scale",
    "summary_markdown",
    "write_evaluation",
]
