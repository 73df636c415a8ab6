"""The words of ``sdmnet bench``: the header line, the side-by-side table, the floors under each ratio, each
step's FLOPs and rate against the CPU's float32 peak, the JSON.

Every figure printed comes from the rows :func:`sdmnet.bench.run.run_bench` returns; nothing here measures. The
peak (:func:`cpu_peak`) is arithmetic on what ``/proc/cpuinfo`` says of the clock and the vector width.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

from phantom.common.files import atomic_write_json
from sdmnet.bench.steps import NETWORKS
from sdmnet.bench.timing import timed_rounds

ASSUMED_GHZ = 3.0  # the clock where /proc/cpuinfo gives none
NAMES = {"sdmnet": "SDMNet", "psmnet": "PSMNet"}
REPORT_KEYS = ("rows", "table", "cpu_peak")  # the JSON of --out (:func:`report`)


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


def cpu_peak_gflops(cores: int, ghz: float, fma_units: int = 2, lanes: int = 8) -> float:
    """The float32 peak of a CPU in GFLOP/s: ``cores * ghz * fma_units * lanes * 2``.

    Each core issues ``fma_units`` fused multiply-adds per cycle on ``lanes`` float32 values each (AVX2: 8,
    AVX-512: 16), and a multiply-add is 2 FLOPs, as PyTorch's FLOP counter counts it.
    """
    return cores * ghz * fma_units * lanes * 2


def cpu_peak(cores: int, cpuinfo: str | None = None) -> dict[str, Any]:
    """The float32 peak of ``cores`` cores of this CPU (:func:`cpu_peak_gflops`) and what it rests on.

    The clock is the highest ``cpu MHz`` in ``cpuinfo`` (the text of ``/proc/cpuinfo`` when None), else
    :data:`ASSUMED_GHZ` (``clock``: ``assumed``); the flag ``avx512f`` gives 16 float32 lanes, else AVX2's 8.

    Returns:
        ``cores``, ``ghz`` (GHz), ``clock`` (``cpu MHz`` or ``assumed``), ``fma_units``, ``lanes``, ``isa``
        (``AVX2`` or ``AVX-512``) and ``gflops`` (GFLOP/s).
    """
    if cpuinfo is None:
        try:
            with open("/proc/cpuinfo") as handle:
                cpuinfo = handle.read()
        except OSError:
            cpuinfo = ""
    mhz = [float(m) for m in re.findall(r"^cpu MHz\s*:\s*([0-9.]+)\s*$", cpuinfo, re.MULTILINE)]
    flags = re.findall(r"^flags\s*:(.*)$", cpuinfo, re.MULTILINE)
    avx512 = any("avx512f" in line.split() for line in flags)
    ghz, lanes, fma_units = (max(mhz) / 1000 if mhz else ASSUMED_GHZ), (16 if avx512 else 8), 2
    return {
        "cores": cores,
        "ghz": ghz,
        "clock": "cpu MHz" if mhz else "assumed",
        "fma_units": fma_units,
        "lanes": lanes,
        "isa": "AVX-512" if avx512 else "AVX2",
        "gflops": cpu_peak_gflops(cores, ghz, fma_units, lanes),
    }


def peak_line(peak: dict[str, Any]) -> str:
    """The CPU's float32 peak (:func:`cpu_peak`) as its product, with what the FLOPs per step count."""
    cores = peak["cores"]
    clock = f"{peak['ghz']:.2f} GHz" + (" (assumed: no cpu MHz in /proc/cpuinfo)" if peak["clock"] == "assumed" else "")
    if cores == 1:
        shared = ""
    elif cores == 2:
        shared = "; half that if the two threads share one physical core"
    else:
        shared = f"; half that if the {cores} threads run two to a physical core"
    unit = "core" if cores == 1 else "cores"
    product = f"{cores} {unit} x {clock} x {peak['fma_units']} FMA x {peak['lanes']} lanes x 2"
    return (
        f"float32 peak of this CPU: {product} = {peak['gflops']:.0f} GFLOP/s ({peak['isa']}{shared}); FLOPs per "
        "step by torch's FlopCounterMode over one more, untimed step (convolutions and matrix products, a "
        "multiply-add = 2 FLOPs; elementwise work not counted); the clock is the one /proc/cpuinfo reports, so "
        "a share above 100 % means the cores ran faster than it (boost)"
    )


def flops_line(row: dict[str, Any], peak: dict[str, Any] | None) -> str:
    """Each network's FLOPs per step in ``row``, the GFLOP/s its median step reached and, given the CPU's
    ``peak`` (:func:`cpu_peak`; None on a GPU), the percentage of it."""

    def rate(name: str) -> str:
        fig = row[name]
        share = f" = {100 * fig['gflops_per_s'] / peak['gflops']:.0f} % of peak" if peak else ""
        return f"{NAMES[name]} FLOPs per step {fig['flops'] / 1e9:.1f} G, {fig['gflops_per_s']:.1f} GFLOP/s{share}"

    counted = "; ".join(rate(name) for name in NETWORKS if "flops" in row[name])
    return f"{row['preset']}, {row['precision']} {step_label(row)}: {counted}"


def report(rows: list[dict[str, Any]], steps: int, perceptual: str, out: str | Path | None = None) -> str:
    """Print the header line, the table of ``rows``, the CPU's float32 peak and each row's floors and FLOP rates
    (and write them as JSON to ``out``, the peak as ``cpu_peak``, None on a GPU); returns the table."""
    table = format_table(rows)
    on_cpu = not rows[0].get("device", "cpu").startswith("cuda")
    peak = cpu_peak(rows[0]["threads"]) if on_cpu else None
    print(
        f"SDMNet vs PSMNet reference, same process, shape and precision: {steps} interleaved timed rounds "
        f"({timed_rounds(steps, 'infer')} for inference) after one warm-up step each; median seconds per step "
        f"(range); SDMNet train = both views, all losses (perceptual={perceptual}); PSMNet train = one view, "
        f"supervised 3-output smooth-L1; {memory_wording(rows[0])}; "
        f"{rows[0]['threads']} threads, load average {os.getloadavg()[0]:.1f} on "
        f"{os.cpu_count()} cores{bfloat16_note(rows)}"
    )
    print(table)
    if peak:
        print(peak_line(peak))
    for row in rows:
        if "features" in row:
            print(inference_bound_line(row))
        if "features_train" in row:
            print(training_bound_line(row))
        if "perceptual_term" in row:
            print(perceptual_term_line(row))
        if any("flops" in row[name] for name in NETWORKS):
            print(flops_line(row, peak))
    if out:
        atomic_write_json(out, dict(zip(REPORT_KEYS, (rows, table, peak), strict=True)))
    return table
