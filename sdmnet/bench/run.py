"""``sdmnet bench``: SDMNet and the PSMNet reference timed side by side, row by row, each row in fresh processes.

The command is :mod:`sdmnet.cli.bench`. :func:`run_bench` measures every combination of preset, precision, heap
policy and training setting asked for: per row one worker process (:mod:`sdmnet.bench.worker`) builds both
networks at the same input shape and precision (:mod:`sdmnet.bench.steps`) and times them interleaved
(:mod:`sdmnet.bench.timing`); then one more worker per network measures its peak memory alone. The rows' words
and table are :mod:`sdmnet.bench.report`'s. :func:`bench_precisions` is the precision policy: bfloat16 is timed
by default only where the device computes it natively.
"""

from __future__ import annotations

import dataclasses
import logging
import sys
import time
from collections.abc import Sequence
from typing import Any

from tqdm import tqdm

from sdmnet.bench import worker
from sdmnet.bench.report import step_label
from sdmnet.bench.steps import NETWORKS

log = logging.getLogger("veinstereo.sdmnet")


def preset_shape(preset: str) -> tuple[int, int]:
    """(H, W) a preset trains on: its crop (``paper`` 256x512, ``cpu`` 64x256, ``cpu_paper`` 128x256, a TOML file's)."""
    from sdmnet.config import load_run_config

    train = load_run_config(preset).train
    return train.crop_height, train.crop_width


def memory_heap(device: str) -> str:
    """What a row's memory figures are: the resident set under the ``system`` heap, or CUDA's allocator."""
    return "cuda allocated" if device.startswith("cuda") else "system"


def merge_memory(row: dict[str, Any], memory: dict[str, dict[str, float]]) -> dict[str, Any]:
    """``row`` with both networks' memory figures (:func:`sdmnet.bench.timing.memory_round`) and their ratios."""
    for name, figures in memory.items():
        row[name] = {**row.get(name, {}), **figures}
    row["memory_ratio"] = memory["psmnet"]["peak_mb"] / memory["sdmnet"]["peak_mb"]
    row["step_memory_ratio"] = memory["psmnet"]["step_mb"] / max(memory["sdmnet"]["step_mb"], 1e-9)
    return row


def run_bench(
    presets: Sequence[str],
    precisions: Sequence[str],
    recomputes: Sequence[str],
    *,
    mirrors: Sequence[str] = ("preset",),
    heaps: Sequence[str] = ("keep",),
    shape: tuple[int, int] | None = None,
    steps: int = 3,
    perceptual: str = "random",
    psmnet_max_disp: int = 0,
    threads: int = 0,
    device: str = "cpu",
) -> list[dict[str, Any]]:
    """Measure every (preset, precision, heap): a training row per (recompute, mirror), then one inference row.

    Each row is a fresh worker process. Checkpointing and mirroring change only training, so inference is
    measured once per preset, precision and heap policy. Peak memory is measured for each network in a worker of
    its own (where no other step has run) under the ``system`` policy, ``sdmnet train``'s: under ``keep`` a
    step's resident set depends on how the heap has fragmented, which differs from one fresh process to the next.

    Args:
        presets, precisions, recomputes, mirrors: the combinations to measure (see
            :func:`sdmnet.bench.steps.build_steps`).
        heaps: the C heap's policies for freed memory (:mod:`sdmnet.bench.heap`), each in its own workers.
        shape: (H, W) of the images (None: the preset's training crop, :func:`preset_shape`).
        steps: timed training rounds (one step of each network per round); inference rows time
            :data:`sdmnet.bench.timing.INFER_ROUNDS_PER_STEP` times as many.
        perceptual: ``random`` or ``off``.
        psmnet_max_disp: PSMNet's D (0: the rig's ``ndisp``).
        threads: torch threads (0: torch's default).
        device: torch device of both networks (``cpu``, ``cuda``, ``cuda:N``; checked by the caller).

    Returns:
        One row per training combination and one inference row, per preset and precision, with both networks'
        figures.
    """
    from sdmnet.config import load_run_config

    for preset in presets:  # a bad preset is one line here, not a failed worker
        load_run_config(preset)
        check_psmnet_max_disp(psmnet_max_disp, str(preset), shape)
    jobs = []
    for preset in presets:
        for precision in precisions:
            for heap in heaps:
                jobs += [(preset, precision, rc, mi, "train", heap) for rc in recomputes for mi in mirrors]
                jobs.append((preset, precision, "preset", "preset", "infer", heap))
    rows = []
    bar = tqdm(jobs, desc="sdmnet bench", disable=not sys.stderr.isatty())
    start = time.perf_counter()
    for preset, precision, recompute, mirror, mode, heap in bar:
        h, w = shape or preset_shape(str(preset))
        job = worker.Job(
            preset=str(preset),
            mode=mode,
            precision=precision,
            height=h,
            width=w,
            steps=steps,
            perceptual=perceptual,
            recompute=recompute,
            mirror=mirror,
            psmnet_max_disp=psmnet_max_disp,
            threads=threads,
            heap=heap,
            part="time",
            device=device,
        )
        row = worker.measure(job)
        memory = {
            name: worker.measure(dataclasses.replace(job, heap="system", part="memory", memory_of=name))[name]
            for name in NETWORKS
        }
        rows.append({**merge_memory(row, memory), "memory_heap": memory_heap(device)})
        if bar.disable:  # a log or a pipe gets a line per row instead of the bar
            where = f"({preset}, {precision} {step_label(rows[-1])}), {time.perf_counter() - start:.0f} s so far"
            log.info("bench: row %d of %d done %s", len(rows), len(jobs), where)
    return rows


def check_psmnet_max_disp(max_disp: int, preset: str, shape: tuple[int, int] | None) -> None:
    """Refuse a PSMNet D that its network cannot be built with or that is wider than the images it is timed on.

    PSMNet searches disparities ``[0, D)`` in steps of 4 px (its quarter-resolution volume), so D is a multiple of
    4 (else the worker failed with a traceback); and a disparity wider than the image matches nothing, while the
    volume grows with D: ``--psmnet-max-disp 100000`` on 64 px wide images took 15 GB and minutes before any figure.
    0 (the rig's own ``ndisp``, :func:`sdmnet.bench.steps.reference_max_disp`) is always allowed, as its volume is
    bounded; where it or SDMNet's window reaches past the images' width (a small ``--shape`` beside the ``paper``
    rig's 160 px), a warning says that the rows time a search wider than the images.

    Raises:
        ConfigError: one line naming the option, the value, the images' width and what is allowed.
    """
    from phantom.common.config import ConfigError
    from sdmnet.bench.steps import reference_max_disp
    from sdmnet.config import load_run_config

    width = (shape or preset_shape(preset))[1]
    source = f"--shape {shape[0]}x{shape[1]}" if shape else f"the training crop of preset '{preset}'"
    if max_disp == 0:
        model = load_run_config(preset).model
        top = max(reference_max_disp(model.rig, model.margin_px), model.margin_px)
        if top > width:
            log.warning(
                "bench: preset '%s' searches up to %d px (SDMNet's window [%d, %d], PSMNet's [0, %d)), wider than "
                "the %d px images (%s): the rows time the cost of that search, not a match",
                preset,
                top,
                model.min_disp,
                model.margin_px,
                reference_max_disp(model.rig, model.margin_px),
                width,
                source,
            )
        return
    if max_disp % 4 or max_disp > width:
        raise ConfigError(
            f"--psmnet-max-disp {max_disp}: PSMNet searches [0, D) in steps of 4 px over images {width} px wide "
            f"({source}); allowed: 0 (the rig's ndisp) or a multiple of 4 from 4 to {width // 4 * 4}"
        )


def bench_precisions(requested: Sequence[str] | None, device: str) -> list[str]:
    """The precisions to time: ``requested`` (once each, in order), or by default float32 and, where ``device``
    computes bfloat16 natively, bfloat16 too.

    Emulated bfloat16 is slow and says nothing of a device with bfloat16 units: on a CPU without them a
    bfloat16 step takes several times its float32 one, and far more where oneDNN runs no bfloat16 at all
    (AVX2 only). So the default leaves it out with one line saying why; asked for by name it runs, after a
    warning that its rows time the emulation.
    """
    from sdmnet.nn.precision import native_bfloat16

    native, why = native_bfloat16(device)
    if requested is None:
        if not native:
            log.warning("bench: bfloat16 left out: %s (--precision float32 bfloat16 times it anyway)", why)
        return ["float32", "bfloat16"] if native else ["float32"]
    if "bfloat16" in requested and not native:
        log.warning(
            "bench: the bfloat16 rows time an emulation: %s; a bfloat16 step takes several times a float32 one "
            "there (docs/speed.md)",
            why,
        )
    return list(dict.fromkeys(requested))
