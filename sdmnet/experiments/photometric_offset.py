"""``sdmnet experiment photometric-offset``: how far the images' own evidence sits from the labels, per pair.

A self-supervised stereo network learns the disparity that makes the right image, warped onto the left, look
like the left image; a classical matcher looks for the same thing. Both can only be as right as that evidence
is. This experiment asks, for each labelled pair: by how many pixels must the true disparity map be shifted,
as a whole, for the warp to match best? It warps the right image by ``label + delta`` for a grid of offsets
``delta`` and scores the reconstruction against the left image with two costs:

- ``appearance``: the training loss's appearance term (:func:`sdmnet.training.losses.appearance_loss`: SSIM on
  3x3 windows, L1 and gradient L1), the cost SDMNet minimises;
- ``low-pass``: the L1 difference of both images after a Gaussian blur of ``sigma_px`` (2 px), the scale of the
  texture's blotches rather than of its pixel noise.

The best offset (the grid minimum, refined by a parabola through its neighbours) is reported per mask: every
labelled pixel whose match stays inside the right image for every offset of the grid, its vessel pixels and
the rest. An offset of 0 says the images agree with the labels; an offset of +0.8 px says the image content
matches best 0.8 px nearer to the cameras than the labelled surface, so a matcher that reproduced the images
perfectly would still be about 0.8 px off there. Behind a frosted plate this is what one expects: the plate
scatters the light it passes, and part of what the cameras see is anchored to the plate, not to the surface
behind it (the offset grows with the plate's roughness, which the table shows where ``meta.json`` records it).

With a checkpoint (``--checkpoint RUN``) it also scores the trained network's own map of each pair with both
costs over the same pixels, as a ratio to the labels' cost: a ratio below 1 says the loss prefers the network's
map to the truth, so training on that loss has no reason to move towards the truth there.

Writes ``OUT/photometric_offset.md`` (the table), ``.json`` (the curves and offsets) and ``.png`` (cost against
offset, each pair's curve divided by its value at 0).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from phantom.common.config import ConfigError
from phantom.common.files import write_report
from render.formats import write_png
from sdmnet.data.pairs import find_pairs
from sdmnet.nn.model import prefilter
from sdmnet.nn.warp import warp_right_to_left
from sdmnet.training.losses import appearance_loss

COSTS = ("appearance", "low-pass")
MASKS = ("all", "vessel", "background")
COLOURS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75)]
COLOURS += [(227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]
MIN_PIXELS = 50  # a mask with fewer matchable pixels gets no offset
MAX_OFFSETS = 2001  # offsets per curve; each costs a warp of every pair


def cost_curves(
    left: np.ndarray,
    right: np.ndarray,
    disparity: np.ndarray,
    masks: dict[str, np.ndarray],
    offsets: np.ndarray,
    sigma_px: float = 2.0,
) -> dict[str, dict[str, np.ndarray]]:
    """Each cost of :data:`COSTS` over each mask, at ``disparity + delta`` for every ``delta`` of ``offsets``.

    Args:
        left, right: (H, W) images in [0, 1].
        disparity: (H, W) left-view disparity in px, finite wherever a mask is true.
        masks: name -> (H, W) bool pixels to score.
        offsets: the offsets in px.
        sigma_px: the low-pass cost's blur.

    Returns:
        cost -> mask -> (len(offsets),) float64 mean cost over the mask.
    """
    as_t = lambda a: torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))[None, None]  # noqa: E731
    img_l, img_r = as_t(left), as_t(right)
    base = as_t(np.where(np.isfinite(disparity), disparity, 0.0))
    weights = {name: as_t(mask) for name, mask in masks.items()}
    low_l = prefilter(img_l, sigma_px)
    out = {cost: {name: np.zeros(len(offsets)) for name in masks} for cost in COSTS}
    with torch.no_grad():
        for i, delta in enumerate(offsets):
            recon = warp_right_to_left(img_r, base + float(delta))
            low_diff = (low_l - prefilter(recon, sigma_px)).abs()
            for name, w in weights.items():
                out["appearance"][name][i] = appearance_loss(img_l, recon, w).item()
                out["low-pass"][name][i] = ((low_diff * w).sum() / w.sum()).item()
    return out


def best_offset(offsets: np.ndarray, costs: np.ndarray) -> float:
    """The offset of the lowest cost, refined by the parabola through it and its two neighbours (px)."""
    i = int(np.argmin(costs))
    if 0 < i < len(costs) - 1:
        c0, c1, c2 = costs[i - 1], costs[i], costs[i + 1]
        curvature = c0 - 2 * c1 + c2
        if curvature > 0:
            step = offsets[i + 1] - offsets[i]
            return float(offsets[i] + 0.5 * step * (c0 - c2) / curvature)
    return float(offsets[i])


def pair_masks(disparity: np.ndarray, vessel: np.ndarray | None, reach_px: float) -> dict[str, np.ndarray]:
    """The scored masks of one pair: labelled pixels whose match ``x - d - reach`` lies inside the right image."""
    cols = np.arange(disparity.shape[1], dtype=np.float32)[None, :]
    finite = np.isfinite(disparity)
    inside = finite & (cols - np.where(finite, disparity, 0.0) - reach_px >= 1.0)
    vessel = np.zeros_like(inside) if vessel is None else (vessel > 0)
    return {"all": inside, "vessel": inside & vessel, "background": inside & ~vessel}


def _roughness(path: Path) -> float | None:
    meta = path / "meta.json"
    if not meta.is_file():
        return None
    value = json.loads(meta.read_text()).get("variation", {}).get("slab_roughness")
    return None if value is None else float(value)


def model_cost_ratio(
    sample: Any, mask: np.ndarray, predictor: Callable[..., np.ndarray], sigma_px: float
) -> dict[str, float]:
    """Each cost of the network's map over ``mask`` divided by the labels' cost there (below 1: the map wins)."""
    disparity = predictor(sample.left, sample.right, sample.calib)
    masks = {"all": mask}
    zero = np.zeros(1)
    at_model = cost_curves(sample.left, sample.right, disparity, masks, zero, sigma_px)
    at_labels = cost_curves(sample.left, sample.right, sample.disp, masks, zero, sigma_px)
    return {cost: float(at_model[cost]["all"][0] / at_labels[cost]["all"][0]) for cost in COSTS}


def measure_offsets(
    data: str | Path,
    split: str = "val",
    reach_px: float = 3.0,
    step_px: float = 0.125,
    sigma_px: float = 2.0,
    checkpoint: str | Path | None = None,
) -> dict[str, Any]:
    """The document of :mod:`this experiment <sdmnet.experiments.photometric_offset>` for the labelled pairs of a split.

    Args:
        data: a dataset in any layout ``find_pairs`` reads, with labels.
        split: its split to measure.
        reach_px: the offsets span ``[-reach_px, +reach_px]``.
        step_px: their spacing.
        sigma_px: the low-pass cost's blur.
        checkpoint: an SDMNet run or ``ckpt.pt`` whose maps are scored too (:func:`model_cost_ratio`).
    """
    if not (math.isfinite(reach_px) and reach_px > 0):  # before the checkpoint loads
        raise ConfigError(
            f"photometric offset: --reach {reach_px} px is out of range (the offsets span [-reach, +reach]); "
            "allowed: a finite number > 0"
        )
    if not 0 < step_px <= reach_px:
        raise ConfigError(
            f"photometric offset: --step {step_px} px is out of range; allowed: > 0 and <= --reach ({reach_px} px)"
        )
    if 2 * reach_px / step_px + 1 > MAX_OFFSETS:
        raise ConfigError(
            f"photometric offset: reach {reach_px} px in steps of {step_px} px gives more than {MAX_OFFSETS} offsets; "
            f"allowed: step >= reach / {(MAX_OFFSETS - 1) // 2}"
        )
    predictor = None
    if checkpoint is not None:
        from sdmnet.evaluation.inference import load_predictor
        from sdmnet.evaluation.methods import checkpoint_file

        predictor = load_predictor(checkpoint_file(checkpoint))
    offsets = np.arange(-reach_px, reach_px + 0.5 * step_px, step_px)
    rows = []
    for ref in find_pairs(data, split, whole=False, skip_hint=False).pairs:
        sample = ref.load()
        if sample.disp is None:
            raise ConfigError(f"photometric offset: pair {sample.name} of {data} ({split}) has no label")
        masks = pair_masks(sample.disp, sample.vessel, reach_px)
        masks = {name: m for name, m in masks.items() if m.sum() >= MIN_PIXELS}
        if "all" not in masks:
            continue
        curves = cost_curves(sample.left, sample.right, sample.disp, masks, offsets, sigma_px)
        ratio = None if predictor is None else model_cost_ratio(sample, masks["all"], predictor, sigma_px)
        rows.append(
            {
                "model_cost_ratio": ratio,
                "pair": sample.name,
                "slab_roughness": _roughness(sample.path),
                "pixels": {name: int(m.sum()) for name, m in masks.items()},
                "offset_px": {
                    cost: {name: best_offset(offsets, c) for name, c in per_mask.items()}
                    for cost, per_mask in curves.items()
                },
                "curves": {cost: {name: c.tolist() for name, c in m.items()} for cost, m in curves.items()},
            }
        )
    if not rows:
        raise ConfigError(f"photometric offset: no pair of {data} ({split}) has {MIN_PIXELS} matchable labelled pixels")
    summary = {}
    for cost in COSTS:
        for name in MASKS:
            values = [r["offset_px"][cost][name] for r in rows if name in r["offset_px"][cost]]
            if values:
                summary[f"{cost}/{name}"] = {
                    "mean_px": float(np.mean(values)),
                    "mean_abs_px": float(np.mean(np.abs(values))),
                    "min_px": float(np.min(values)),
                    "max_px": float(np.max(values)),
                    "pairs": len(values),
                }
    if predictor is not None:
        for cost in COSTS:
            ratios = [r["model_cost_ratio"][cost] for r in rows]
            summary[f"model/{cost}"] = {
                "mean_ratio": float(np.mean(ratios)),
                "below_1": int(np.sum(np.less(ratios, 1))),
            }
    return {
        "data": str(data),
        "split": split,
        "checkpoint": None if checkpoint is None else str(checkpoint),
        "offsets_px": offsets.tolist(),
        "sigma_px": sigma_px,
        "pairs": rows,
        "summary": summary,
    }


def markdown(doc: dict[str, Any]) -> str:
    """The per-pair table and the summary of a :func:`measure_offsets` document."""
    head = [f"{cost}: {name}" for cost in COSTS for name in MASKS]
    model = doc.get("checkpoint") is not None
    head += [f"model / labels, {cost}" for cost in COSTS] if model else []
    lines = [
        f"# Photometric offset of the labels: {doc['data']} ({doc['split']}, {len(doc['pairs'])} pairs)",
        "",
        "The uniform shift (px) of the label map at which the warped right image matches the left one best;"
        f" low-pass: L1 after a {doc['sigma_px']:g} px Gaussian blur. Positive: the images match nearer to the"
        " cameras than the labels.",
        "",
        "| pair | plate roughness | " + " | ".join(head) + " |",
        "|---|---|" + "---|" * len(head),
    ]
    for row in doc["pairs"]:
        rough = "-" if row["slab_roughness"] is None else f"{row['slab_roughness']:.3f}"
        cells = [f"{row['offset_px'][c][m]:+.2f}" if m in row["offset_px"][c] else "-" for c in COSTS for m in MASKS]
        cells += [f"{row['model_cost_ratio'][c]:.3f}" for c in COSTS] if model else []
        lines.append(f"| {row['pair']} | {rough} | " + " | ".join(cells) + " |")
    lines += ["", "| cost: mask | mean px | mean of abs px | min px | max px | pairs |", "|---|---|---|---|---|---|"]
    offsets = {k: v for k, v in doc["summary"].items() if not k.startswith("model/")}
    for key, s in offsets.items():
        lines.append(
            f"| {key} | {s['mean_px']:+.3f} | {s['mean_abs_px']:.3f} | {s['min_px']:+.2f} | {s['max_px']:+.2f} | "
            f"{s['pairs']} |"
        )
    if model:
        lines += [
            "",
            f"Cost of the maps of {doc['checkpoint']} over the labels' cost (below 1: the loss prefers the map):",
        ]
        lines += [""] + [
            f"- {cost}: mean ratio {doc['summary'][f'model/{cost}']['mean_ratio']:.3f}, below 1 on "
            f"{doc['summary'][f'model/{cost}']['below_1']} of {len(doc['pairs'])} pairs"
            for cost in COSTS
        ]
    return "\n".join(lines) + "\n"


def _panel(doc: dict[str, Any], cost: str, size: tuple[int, int] = (520, 380)) -> np.ndarray:
    """One cost's panel: each pair's cost over all its pixels against the offset, divided by its value at 0."""
    import cv2

    offsets = np.asarray(doc["offsets_px"])
    zero = int(np.argmin(np.abs(offsets)))
    font, black = cv2.FONT_HERSHEY_SIMPLEX, (0, 0, 0)
    width, height = size
    left, right, top, bottom = 60, 15, 30, 45
    img = np.full((height, width, 3), 255, np.uint8)
    curves = [np.asarray(r["curves"][cost]["all"]) / r["curves"][cost]["all"][zero] for r in doc["pairs"]]
    lo, hi = min(c.min() for c in curves), max(c.max() for c in curves)
    hi = hi if hi > lo else lo + 1e-3

    def to_px(x: float, y: float) -> tuple[int, int]:
        fx = (x - offsets[0]) / (offsets[-1] - offsets[0])
        return round(left + fx * (width - left - right)), round(top + (hi - y) / (hi - lo) * (height - top - bottom))

    cv2.rectangle(img, (left, top), (width - right, height - bottom), black, 1)
    cv2.putText(img, f"{cost} cost / its value at the labels", (left, 20), font, 0.45, black, 1, cv2.LINE_AA)
    for tick in np.linspace(lo, hi, 5):
        y = to_px(0.0, tick)[1]
        cv2.putText(img, f"{tick:.3f}", (5, y + 4), font, 0.38, black, 1, cv2.LINE_AA)
    for tick in np.linspace(offsets[0], offsets[-1], 7):
        x = to_px(tick, lo)[0]
        cv2.putText(img, f"{tick:+.1f}", (x - 14, height - bottom + 16), font, 0.38, black, 1, cv2.LINE_AA)
    x0 = to_px(0.0, lo)[0]
    cv2.line(img, (x0, top), (x0, height - bottom), (200, 200, 200), 1)
    cv2.putText(img, "offset added to the labels (px)", (left + 110, height - 8), font, 0.42, black, 1)
    for curve, colour in zip(curves, COLOURS * len(curves), strict=False):
        pts = np.array([to_px(x, y) for x, y in zip(offsets, curve, strict=True)], dtype=np.int32)
        cv2.polylines(img, [pts], False, colour, 2, cv2.LINE_AA)
        best = pts[int(np.argmin(curve))]
        cv2.circle(img, (int(best[0]), int(best[1])), 4, colour, -1, cv2.LINE_AA)
    return img


def draw_curves(doc: dict[str, Any], path: str | Path) -> Path:
    """The panels of both costs side by side (PNG, atomically); a dot marks each pair's best offset."""
    return write_png(path, np.concatenate([_panel(doc, cost) for cost in COSTS], axis=1))


def run_photometric_offset(data: str | Path, out: str | Path, split: str = "val", **kwargs: Any) -> tuple[dict, str]:
    """Measure, then write ``photometric_offset.md``, ``.json`` and ``.png`` under ``out``; returns (doc, table)."""
    doc = measure_offsets(data, split, **kwargs)
    table = markdown(doc)
    write_report(out, "photometric_offset", table, doc)
    draw_curves(doc, Path(out) / "photometric_offset.png")
    return doc, table


__all__: Sequence[str] = ("best_offset", "cost_curves", "markdown", "measure_offsets", "run_photometric_offset")
