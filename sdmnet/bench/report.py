"""The words of ``sdmnet bench``: the header line, the side-by-side table, the floors under each ratio, the JSON.

Every figure printed comes from the rows :func:`sdmnet.bench.run.run_bench` returns; nothing here measures.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from phantom.common.files import atomic_write_json
from sdmnet.bench.timing import timed_rounds


def step_label(row: dict[str, Any]) -> str:
    """What a row timed: ``train (recompute, mirror, heap POLICY)`` or ``inference (heap POLICY)``."""
    heap = f"heap {row['heap']}"
    return f"train ({row['recompute']}, {row['mirror']}, {heap})" if row["mode"] == "train" else f"inference ({heap})"


def spread(fig: dict[str, Any]) -> str:
    """``(lo-hi)``: the range of a figure's timed rounds, in s."""
    return f"({min(fig['seconds_all']):.2f}-{max(fig['seconds_all']):.2f})"


def format_table(rows: list[dict[str, Any]]) -> str:
    """The side-by-side table: per preset, precision and mode both networks, their ratios and peak memory."""
    lines = [
        "| preset, shape | precision | step | SDMNet window, s (range) | PSMNet window, s (range) "
        "| PSMNet s / SDMNet s (range) | peak MB SDMNet / PSMNet (step MB) | PSMNet MB / SDMNet MB |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        h, w = row["shape"][2:]
        s, p = row["sdmnet"], row["psmnet"]
        what = step_label(row)

        def timing(fig: dict[str, Any], window: list[int], closed: bool) -> str:
            bracket = "]" if closed else ")"
            return f"[{window[0]}, {window[1]}{bracket} {fig['seconds']:.2f} {spread(fig)}"

        ratios = row["speed_ratios"]
        lines.append(
            f"| {row['preset']}, {h}x{w} | {row['precision']} | {what} | "
            f"{timing(s, row['sdmnet_window'], True)} | {timing(p, row['psmnet_window'], False)} | "
            f"{row['speed_ratio']:.2f}x ({min(ratios):.2f}-{max(ratios):.2f}) | "
            f"{s['peak_mb']:.0f} / {p['peak_mb']:.0f} ({s['step_mb']:.0f} / {p['step_mb']:.0f}) | "
            f"{row['memory_ratio']:.2f}x ({row['step_memory_ratio']:.2f}x) |"
        )
    return "\n".join(lines)


def bfloat16_note(rows: list[dict[str, Any]]) -> str:
    """``; bfloat16 native (...)`` or ``; bfloat16 emulated (...)`` when a row ran in bfloat16, else nothing."""
    if not any(row["precision"] == "bfloat16" for row in rows):
        return ""
    from sdmnet.nn.precision import native_bfloat16

    native, why = native_bfloat16(rows[0].get("device", "cpu"))
    return f"; bfloat16 {'native' if native else 'emulated'} ({why})"


def inference_bound_line(row: dict[str, Any]) -> str:
    """The floor under SDMNet's inference that no search window can lower: its 2D features of both images, timed
    alone in the same rounds; PSMNet's step over it bounds PSMNet s / SDMNet s."""
    fig = row["features"]
    return (
        f"{row['preset']}, {row['precision']} {step_label(row)}: SDMNet's 2D features of both images alone "
        f"{fig['seconds']:.2f} s {spread(fig)}; PSMNet s / "
        f"features s = {row['psmnet']['seconds'] / fig['seconds']:.2f}x bounds the inference ratio of any "
        f"search window with this feature extractor"
    )


def perceptual_term_line(row: dict[str, Any]) -> str:
    """SDMNet's perceptual term alone, against its whole training step, and PSMNet's step over the rest of it."""
    fig, step = row["perceptual_term"], row["sdmnet"]["seconds"]
    rest = step - fig["seconds"]
    versus = f"{row['psmnet']['seconds'] / rest:.2f}x" if rest > 0 else "- (the term took the whole step)"
    return (
        f"{row['preset']}, {row['precision']} {step_label(row)}: SDMNet's perceptual "
        f"term alone (VGG16 over both views, forward and backward) {fig['seconds']:.2f} s "
        f"{spread(fig)} of its {step:.2f} s step; "
        f"PSMNet s / (SDMNet s - term s) = {versus}"
    )


def training_bound_line(row: dict[str, Any]) -> str:
    """The floor under SDMNet's training step that no window or 3D stage can lower, and the ratio it bounds.

    The step encodes its images with the 2D features, forward and backward (:meth:`SDMNet.encoded_images`, their
    count in ``row["encoded_images"]``), and adds the perceptual term; both were timed alone in
    the same rounds. PSMNet's step over their sum bounds PSMNet s / SDMNet s whatever the rest of the step costs.
    """
    fig, term = row["features_train"], row.get("perceptual_term")
    floor = fig["seconds"] + (term["seconds"] if term else 0.0)
    with_term = f"; with the perceptual term {floor:.2f} s" if term else ""
    return (
        f"{row['preset']}, {row['precision']} {step_label(row)}: SDMNet's 2D features of its "
        f"{row['encoded_images']} images alone, "
        f"forward and backward, {fig['seconds']:.2f} s {spread(fig)}"
        f"{with_term}; PSMNet s / that = {row['psmnet']['seconds'] / floor:.2f}x bounds the training ratio of any "
        f"search window and 3D stages with this feature extractor and loss"
    )


def memory_wording(row: dict[str, Any]) -> str:
    """The header's words for what the peak memory figures are and where the networks ran."""
    device = row.get("device", "cpu")
    if device.startswith("cuda"):
        return (
            f"on {device} ({row['device_name']}), TF32 off (float32 is IEEE float32), every timed step synchronised; "
            "peak = CUDA tensors allocated during one more, untimed step after a warm-up "
            "(torch.cuda.max_memory_allocated), each network in a process of its own (step MB: above what was "
            "allocated before it)"
        )
    return (
        "peak = resident memory during one more, untimed step after a warm-up, each network in a process of its "
        "own under the C heap's 'system' policy, as sdmnet train runs (step MB: above the resident set before it)"
    )


def report(rows: list[dict[str, Any]], steps: int, perceptual: str, out: str | Path | None = None) -> str:
    """Print the header line and the table of ``rows`` (and write them as JSON to ``out``); returns the table."""
    table = format_table(rows)
    print(
        f"SDMNet vs PSMNet reference, same process, shape and precision: {steps} interleaved timed rounds "
        f"({timed_rounds(steps, 'infer')} for inference) after one warm-up step each; median seconds per step "
        f"(range); SDMNet train = both views, all losses (perceptual={perceptual}); PSMNet train = one view, "
        f"supervised 3-output smooth-L1; {memory_wording(rows[0])}; "
        f"{rows[0]['threads']} threads, load average {os.getloadavg()[0]:.1f} on "
        f"{os.cpu_count()} cores{bfloat16_note(rows)}"
    )
    print(table)
    for row in rows:
        if "features" in row:
            print(inference_bound_line(row))
        if "features_train" in row:
            print(training_bound_line(row))
        if "perceptual_term" in row:
            print(perceptual_term_line(row))
    if out:
        atomic_write_json(out, {"rows": rows, "table": table})
    return table
