"""How ``sdmnet bench`` times two networks' steps and measures their peak memory.

* Timing: one untimed warm-up step of each network (oneDNN builds its kernels on the first call), then timed
  rounds of one step of each, the order alternating from round to round (SDMNet first, then PSMNet first, ...)
  so that a change of load on a shared machine hits both. A ratio is taken within each round (PSMNet seconds /
  SDMNet seconds); the median of the rounds is reported with their range. Inference rows run
  :data:`INFER_ROUNDS_PER_STEP` times as many rounds as training rows: an inference step is much shorter than a
  training step, and its median needs more rounds to settle.
* On CUDA a call returns before the GPU has finished, so every step (the warm-up too) ends with
  ``torch.cuda.synchronize`` inside the timing (:func:`synchronizer`).
* Peak memory (:func:`memory_round`): one warm-up step, then one more while a thread samples the process's
  resident set (``/proc/self/statm``) every millisecond; freed heap memory is handed back to the system
  (``malloc_trim``) before it, so the sample reflects that step. ``step_mb`` is the peak minus the resident set
  just before the step. On CUDA the peak is the caching allocator's ``max_memory_allocated`` over the step (its
  peak statistics reset before it), ``step_mb`` that minus ``memory_allocated`` before it: the tensors, not the
  allocator's cached blocks nor the CUDA context, which neither network owns.
* FLOPs (:func:`count_flops`): one more, untimed step of each network after the timed rounds, under PyTorch's own
  counter (``torch.utils.flop_counter.FlopCounterMode``), so the count cannot change the timings.
"""

from __future__ import annotations

import contextlib
import os
import statistics
import threading
import time
from collections.abc import Callable
from typing import Any

from sdmnet.bench.heap import trim_heap
from sdmnet.bench.steps import NETWORKS

SAMPLE_PERIOD_S = 0.001
INFER_ROUNDS_PER_STEP = 4  # inference rows time this many times --steps rounds: an inference step is short


def resident_mb() -> float:
    """The resident set of this process in MB (Linux ``/proc/self/statm``; else the peak so far)."""
    try:
        with open("/proc/self/statm") as handle:
            pages = int(handle.read().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


class PeakSampler:
    """Samples :func:`resident_mb` in a thread while active; ``peak`` and ``before`` in MB."""

    def __init__(self) -> None:
        self.peak = 0.0
        self.before = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _run(self) -> None:
        while not self._stop.is_set():
            self.peak = max(self.peak, resident_mb())
            time.sleep(SAMPLE_PERIOD_S)

    def __enter__(self) -> PeakSampler:
        trim_heap()
        self.before = self.peak = resident_mb()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self.peak = max(self.peak, resident_mb())


def synchronizer(device: str) -> Callable[[], None]:
    """What a timed step ends with: waiting for the GPU's queued work on CUDA (its calls return early), else
    nothing."""
    if not device.startswith("cuda"):
        return lambda: None
    import torch

    dev = torch.device(device)
    return lambda: torch.cuda.synchronize(dev)


def interleaved(
    steps: dict[str, Callable[[], None]], rounds: int, sync: Callable[[], None] = lambda: None
) -> dict[str, Any]:
    """One warm-up step of each network, then ``rounds`` timed rounds in alternating order.

    ``sync`` (:func:`synchronizer`) runs after every step, inside the timing: a step is over when its device is.

    The timed rounds run as training does, with nothing else in the process: the memory sampler's thread wakes
    every millisecond and competes for the interpreter and the cores, and a trimmed heap makes the next step
    fault its pages in again, so timing under them would add both costs (unequally: they grow with a step's
    Python work and its memory). Peak memory is measured in other processes (:func:`memory_round`).
    """
    names = list(steps)
    for name in names:
        steps[name]()
        sync()
    seconds: dict[str, list[float]] = {n: [] for n in names}
    for r in range(rounds):
        for name in names if r % 2 == 0 else names[::-1]:
            start = time.perf_counter()
            steps[name]()
            sync()
            seconds[name].append(time.perf_counter() - start)
    ratios = [p / s for s, p in zip(seconds["sdmnet"], seconds["psmnet"], strict=True)]
    out: dict[str, Any] = {
        name: {"seconds": statistics.median(seconds[name]), "seconds_all": seconds[name]} for name in names
    }
    out["speed_ratio"] = statistics.median(ratios)
    out["speed_ratios"] = ratios
    return out


def memory_round(step: Callable[[], None], device: str = "cpu") -> dict[str, float]:
    """Peak memory (MB) of a network's step after one warm-up step, and the part of it above what was held
    before the step (``step_mb``): on the CPU the resident set (:class:`PeakSampler`), on CUDA the tensors the
    caching allocator handed out (``max_memory_allocated`` with its peak reset before the step)."""
    step()  # the optimiser's state exists after the first step
    if not device.startswith("cuda"):
        with PeakSampler() as sampler:
            step()
        return {"peak_mb": sampler.peak, "step_mb": sampler.peak - sampler.before}
    import torch

    dev, sync = torch.device(device), synchronizer(device)
    sync()
    before = torch.cuda.memory_allocated(dev)
    torch.cuda.reset_peak_memory_stats(dev)
    step()
    sync()
    peak = torch.cuda.max_memory_allocated(dev)
    return {"peak_mb": peak / 2**20, "step_mb": (peak - before) / 2**20}


def timed_rounds(steps: int, mode: str) -> int:
    """The timed rounds of a row: ``steps`` for training, :data:`INFER_ROUNDS_PER_STEP` times as many for inference."""
    return steps * (INFER_ROUNDS_PER_STEP if mode == "infer" else 1)


def _onednn_flop_formulas() -> dict[Any, Callable[..., int]]:
    """FlopCounterMode's convolution formula for the oneDNN ops :mod:`sdmnet.nn.kernels` calls directly, which
    its registry lacks: ``aten.mkldnn_convolution`` and ``mkldnn._convolution_pointwise`` (both forms) count as a
    convolution, ``mkldnn._convolution_transpose_pointwise`` as a transposed one. The formulas take shapes."""
    import torch
    from torch.utils.flop_counter import conv_flop_count

    def conv(x, w, *args: Any, out_shape: Any = None, **kwargs: Any) -> int:
        return conv_flop_count(x, w, out_shape)

    def pointwise(x, *args: Any, out_shape: Any = None, **kwargs: Any) -> int:
        weight = args[0] if isinstance(args[2], list) else args[1]  # (W, B, padding, ...) or (other, W, B, ...)
        return conv_flop_count(x, weight, out_shape)

    def transposed(x, w, *args: Any, out_shape: Any = None, **kwargs: Any) -> int:
        return conv_flop_count(x, w, out_shape, transposed=True)

    formulas: dict[Any, Callable[..., int]] = {torch.ops.aten.mkldnn_convolution: conv}
    for name, formula in (("_convolution_pointwise", pointwise), ("_convolution_transpose_pointwise", transposed)):
        with contextlib.suppress(AttributeError, RuntimeError):  # a build without the op never calls it
            formulas[getattr(torch.ops.mkldnn, name)] = formula
    return formulas


def count_flops(step: Callable[[], None], sync: Callable[[], None] = lambda: None) -> float:
    """The floating-point operations of one call of ``step`` (FLOPs), by PyTorch's own counter.

    ``torch.utils.flop_counter.FlopCounterMode`` counts a multiply-add as 2 FLOPs and counts only convolutions
    (forward and backward), matrix products and attention; elementwise work (batch norms, activations, the
    losses' pixel terms, the optimiser) adds none. The oneDNN convolutions the network's kernels call directly
    count as the convolutions they are (:func:`_onednn_flop_formulas`). ``step`` runs once, its effects too (an
    optimiser step): call this after the timed rounds.
    """
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False, custom_mapping=_onednn_flop_formulas()) as counter:
        step()
        sync()
    return float(counter.get_total_flops())


def add_flops(
    figures: dict[str, Any], steps: dict[str, Callable[[], None]], sync: Callable[[], None] = lambda: None
) -> dict[str, Any]:
    """``figures`` (:func:`interleaved`'s) with each network's ``flops`` (FLOPs of one step, :func:`count_flops`)
    and ``gflops_per_s`` (those FLOPs over its median timed step, in GFLOP/s); in place."""
    for name in NETWORKS:
        flops = count_flops(steps[name], sync)
        seconds = figures[name]["seconds"]
        figures[name] |= {"flops": flops, "gflops_per_s": flops / seconds / 1e9 if seconds > 0 else 0.0}
    return figures
