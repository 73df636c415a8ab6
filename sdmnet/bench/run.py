"""The ``sdmnet bench`` measurements: SDMNet and the PSMNet reference timed side by side in one process.

The command is :mod:`sdmnet.cli.bench`. One worker process (``python -m sdmnet.bench.run --preset P --mode M ...``)
per preset, precision and mode builds both
networks at the same input shape and precision with seeded weights and seeded random images, runs one untimed
warm-up step of each (oneDNN builds its kernels on the first call), then ``steps`` rounds (inference:
``INFER_ROUNDS_PER_STEP`` times as many) of one timed step of each, the order alternating from round to round
(SDMNet first, then PSMNet first, ...) so that a change of load on a shared machine hits both. A ratio is
taken within each round (PSMNet seconds / SDMNet seconds) and the median of the rounds is reported with their
range.

* A training step of SDMNet is the full step of ``sdmnet train``: both views through the network, every loss
  term (the perceptual one on a seeded random VGG16, which costs what ImageNet weights cost, or none), backward
  and Adam. PSMNet's is its supervised step: one view, three outputs, weighted smooth-L1 against a label,
  backward and Adam. Inference is one left-view disparity of each, under ``torch.inference_mode``; the
  inference rows also time SDMNet's 2D features of the two images alone, the part both networks run alike, so
  PSMNet's time over it bounds what any narrower window can gain. The training rows also time SDMNet's
  perceptual term alone (VGG16 over both views' images and reconstructions, forward and backward), the part of
  its step that the paper's loss adds and PSMNet has no counterpart of.
* The heap: each worker first sets the C heap's policy for freed memory (:mod:`sdmnet.bench.heap`; ``--heap``,
  default ``keep``; ``sdmnet train`` runs under ``system``), the same for both networks. Under glibc's own
  (``system``) every step faults the pages of its large tensors in afresh, which cost PSMNet's float32 training
  step at the paper shape 2.4-2.8 s of its 7.2-7.6 s and SDMNet's 0.1-0.2 s of its 4.9 s: a ratio measured so
  counts the allocator beside the networks.
* Peak memory: each network in a worker of its own, under the ``system`` heap, one warm-up step and one more
  while a thread samples the process's resident set (``/proc/self/statm``) every millisecond; freed heap memory
  is handed back to the system (``malloc_trim``) before it, so the sample reflects that step. ``step MB`` is
  the peak minus the resident set just before the step.
* ``--device cuda``: both networks, their optimisers, VGG16 and the images live on the GPU. A CUDA call returns
  before the GPU has finished, so every timed step ends with ``torch.cuda.synchronize`` (as does the warm-up);
  peak memory is the CUDA caching allocator's ``max_memory_allocated`` over the sampled step (its peak
  statistics reset before it), ``step MB`` that minus ``memory_allocated`` before it: the tensors, not the
  allocator's cached blocks nor the CUDA context, which neither network owns.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from tqdm import tqdm

from phantom.common.files import atomic_write_json
from sdmnet.bench.heap import trim_heap

SAMPLE_PERIOD_S = 0.001
SHAPES = {"paper": (256, 512), "cpu": (128, 256)}
NETWORKS = ("sdmnet", "psmnet")
INFER_ROUNDS_PER_STEP = 4  # inference rows time 4x --steps rounds: a step is 10-40x shorter than a training step

log = logging.getLogger("veinstereo.sdmnet")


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


def build_steps(
    preset: str,
    mode: str,
    precision: str,
    shape: tuple[int, int],
    perceptual: str,
    recompute: str,
    psmnet_max_disp: int,
    mirror: str = "preset",
    device: str = "cpu",
) -> tuple[dict[str, Callable[[], None]], dict[str, Any]]:
    """The two networks' step functions (``{'sdmnet': f, 'psmnet': g}``) and what they are.

    Args:
        preset: SDMNet preset (name or TOML path); its window, backbone and precision scheme are used.
        mode: ``train`` or ``infer``.
        precision: ``float32`` or ``bfloat16`` (both networks).
        shape: (H, W) of the images, batch 1.
        perceptual: ``random`` or ``off`` (SDMNet's perceptual term).
        recompute: SDMNet's activation checkpointing, or ``preset``.
        psmnet_max_disp: PSMNet's D (0: the preset rig's ``ndisp``, else the top of SDMNet's window).
        mirror: how SDMNet's training step matches the right view (``images``, ``features``), or ``preset``.
        device: torch device of both networks and the images (``cpu``, ``cuda``, ``cuda:N``).
    """
    import torch

    from sdmnet.bench.psmnet import PSMNetReference, psmnet_loss
    from sdmnet.config import load_run_config, with_overrides
    from sdmnet.nn.model import SDMNet, count_parameters, fold_batch_norm, pad_to_multiple, use_cpu_layout
    from sdmnet.nn.precision import exact_float32
    from sdmnet.nn.vgg import build_perceptual_network
    from sdmnet.training.losses import SelfSupervisedLoss

    cfg = load_run_config(preset)
    recompute = cfg.model.recompute if recompute == "preset" else recompute
    mirror = cfg.model.mirror if mirror == "preset" else mirror
    cfg = with_overrides(cfg, model={"precision": precision, "recompute": recompute, "mirror": mirror})
    m = cfg.model
    if psmnet_max_disp <= 0:
        psmnet_max_disp = reference_max_disp(m.rig, m.margin_px)
    h, w = shape
    dev = torch.device(device)
    on_cpu = dev.type == "cpu"
    exact_float32(dev)  # both networks: float32 rows are IEEE float32 on a GPU too
    torch.manual_seed(0)
    sdm = SDMNet(m).to(dev)
    psm = PSMNetReference(m, psmnet_max_disp).to(dev)
    for net in (sdm, psm):
        if on_cpu:  # oneDNN's layout; CUDA takes the default one, as sdmnet train does
            use_cpu_layout(net)
    gen = torch.Generator().manual_seed(0)  # drawn on the CPU: the same images on every device
    left, right = torch.rand(1, 1, h, w, generator=gen), torch.rand(1, 1, h, w, generator=gen)
    label = m.min_disp + m.max_disp * torch.rand(1, 1, h, w, generator=gen)
    left, right, label = left.to(dev), right.to(dev), label.to(dev)
    steps: dict[str, Callable[[], None]] = {}
    extra: dict[str, Any] = {}  # what only one mode has
    if mode == "train":
        vgg, _ = build_perceptual_network(perceptual, seed=0)
        loss = SelfSupervisedLoss(cfg.loss, m.margin_px, m.disp_scale_px, vgg, precision == "bfloat16").to(dev)
        opt_s = torch.optim.Adam(sdm.parameters(), lr=1e-3)
        opt_p = torch.optim.Adam(psm.parameters(), lr=1e-3)
        sdm.train()
        psm.train()

        def sdm_step() -> None:
            disp_l, disp_r = sdm(left, right, both=True)
            total = loss(left, right, disp_l, disp_r)["total"]
            opt_s.zero_grad(set_to_none=True)
            total.backward()
            opt_s.step()

        def psm_step() -> None:
            total = psmnet_loss(psm(left, right), label, psmnet_max_disp)
            opt_p.zero_grad(set_to_none=True)
            total.backward()
            opt_p.step()

        steps = {"sdmnet": sdm_step, "psmnet": psm_step}
        encoded = sdm.encoded_images(left, right)
        weights = [p for p in sdm.features.parameters() if p.requires_grad]

        def features_train() -> None:  # the 2D features of every image SDMNet's step encodes, forward and backward
            torch.autograd.grad(sdm.features_of(encoded).float().sum(), weights)

        steps["features_train"] = features_train
        extra = {"encoded_images": int(encoded.shape[0])}
        if loss.perceptual_network is not None and cfg.loss.w_p > 0:
            from sdmnet.nn.warp import warp_left_to_right, warp_right_to_left

            with torch.no_grad():  # reconstructions from the network's own disparities, as in its step
                disp_l, disp_r = sdm(left, right, both=True)
                recon = (warp_right_to_left(right, disp_l), warp_left_to_right(left, disp_r))
            masks = loss.masks(left, right)

            def perceptual_alone() -> None:  # the paper's perceptual term of SDMNet's step, forward and backward
                recon_l, recon_r = (r.clone().requires_grad_() for r in recon)
                loss.perceptual_term(left, right, recon_l, recon_r, *masks).backward()

            steps["perceptual_term"] = perceptual_alone
    elif mode == "infer":
        for net in (sdm, psm):  # as sdmnet predict and eval load a checkpoint: batch norms folded
            fold_batch_norm(net)
            if on_cpu:
                use_cpu_layout(net)

        def infer(net: torch.nn.Module) -> Callable[[], None]:
            def run() -> None:
                with torch.inference_mode():
                    net(left, right)

            return run

        def features_alone() -> None:  # the part both networks share: the 2D features of both images
            pair = pad_to_multiple(torch.cat([left, right], dim=0))
            with torch.inference_mode():
                sdm.features_of(pair)

        steps = {"sdmnet": infer(sdm), "psmnet": infer(psm), "features": features_alone}
    else:
        raise ValueError(f"mode {mode!r}: allowed 'train', 'infer'")
    info = {
        "preset": str(preset),
        "mode": mode,
        "precision": precision,
        "shape": [1, 1, h, w],
        "sdmnet_window": [m.min_disp, m.min_disp + m.max_disp],
        "recompute": recompute if mode == "train" else "-",
        "mirror": mirror if mode == "train" else "-",
        "perceptual": perceptual if mode == "train" else "-",
        "psmnet_window": [0, psmnet_max_disp],
        "params": {"sdmnet": count_parameters(sdm), "psmnet": count_parameters(psm)},
        "threads": torch.get_num_threads(),
        "device": str(dev),
        "device_name": torch.cuda.get_device_name(dev) if dev.type == "cuda" else "cpu",
        **extra,
    }
    return steps, info


def reference_max_disp(rig: str, window_top: int) -> int:
    """PSMNet's D: the rig's own search range ``ndisp`` (rounded up to 4), else the top of SDMNet's window."""
    if rig:
        from render.rig import load_rig

        ndisp = load_rig(rig).ndisp
    else:
        ndisp = window_top
    return max(4, 4 * -(-ndisp // 4))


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


def memory_heap(device: str) -> str:
    """What a row's memory figures are: the resident set under the ``system`` heap, or CUDA's allocator."""
    return "cuda allocated" if device.startswith("cuda") else "system"


def merge_memory(row: dict[str, Any], memory: dict[str, dict[str, float]]) -> dict[str, Any]:
    """``row`` with both networks' memory figures (:func:`memory_round`) and their ratios."""
    for name, figures in memory.items():
        row[name] = {**row.get(name, {}), **figures}
    row["memory_ratio"] = memory["psmnet"]["peak_mb"] / memory["sdmnet"]["peak_mb"]
    row["step_memory_ratio"] = memory["psmnet"]["step_mb"] / max(memory["sdmnet"]["step_mb"], 1e-9)
    return row


def worker(args: argparse.Namespace) -> dict[str, Any]:
    """Build both networks in this process and measure ``args.part`` of a row: ``time`` (:func:`interleaved`) or
    ``memory`` (:func:`memory_round` of ``args.memory_of`` alone); the figures as one dict."""
    from sdmnet.bench.heap import set_heap_policy

    heap = set_heap_policy(args.heap)  # before torch allocates anything large
    import torch

    if args.threads > 0:
        torch.set_num_threads(args.threads)
    steps, info = build_steps(
        args.preset,
        args.mode,
        args.precision,
        (args.height, args.width),
        args.perceptual,
        args.recompute,
        args.psmnet_max_disp,
        args.mirror,
        args.device,
    )
    if args.part == "memory":
        return {**info, "heap": heap, args.memory_of: memory_round(steps[args.memory_of], args.device)}
    rounds = args.steps * (INFER_ROUNDS_PER_STEP if args.mode == "infer" else 1)
    return {**info, "heap": heap, **interleaved(steps, rounds, synchronizer(args.device))}


def worker_parser() -> argparse.ArgumentParser:
    """The worker's command line (``python -m sdmnet.bench.run``)."""
    parser = argparse.ArgumentParser(prog="python -m sdmnet.bench.run", description="one sdmnet bench measurement")
    parser.add_argument("--preset", required=True)
    parser.add_argument("--mode", required=True, choices=("train", "infer"))
    parser.add_argument("--precision", required=True, choices=("float32", "bfloat16"))
    parser.add_argument("--height", type=int, required=True)
    parser.add_argument("--width", type=int, required=True)
    parser.add_argument("--steps", type=int, default=3, help="timed rounds (one step of each network per round)")
    parser.add_argument("--perceptual", default="random", choices=("random", "off"))
    parser.add_argument("--recompute", default="preset")
    parser.add_argument("--mirror", default="preset")
    parser.add_argument("--psmnet-max-disp", type=int, default=0)
    parser.add_argument("--threads", type=int, default=0)
    parser.add_argument("--heap", default="keep", choices=("keep", "system"))
    parser.add_argument("--part", default="time", choices=("time", "memory"), help="what to measure")
    parser.add_argument("--memory-of", default="sdmnet", choices=NETWORKS, help="the network --part memory runs")
    parser.add_argument("--device", default="cpu", help="torch device of both networks (cpu, cuda, cuda:N)")
    return parser


def measure(**options: Any) -> dict[str, Any]:
    """Run :func:`worker` in a fresh Python process (keyword arguments: the worker's options) and return its dict."""
    cmd = [sys.executable, "-m", "sdmnet.bench.run"]
    for key, value in options.items():
        cmd += [f"--{key.replace('_', '-')}", str(value)]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        tail = (done.stderr.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"bench worker {options.get('preset')}/{options.get('mode')} failed: {tail}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def step_label(row: dict[str, Any]) -> str:
    """What a row timed: ``train (recompute, mirror, heap POLICY)`` or ``inference (heap POLICY)``."""
    heap = f"heap {row['heap']}"
    return f"train ({row['recompute']}, {row['mirror']}, {heap})" if row["mode"] == "train" else f"inference ({heap})"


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
            lo, hi = min(fig["seconds_all"]), max(fig["seconds_all"])
            bracket = "]" if closed else ")"
            return f"[{window[0]}, {window[1]}{bracket} {fig['seconds']:.2f} ({lo:.2f}-{hi:.2f})"

        ratios = row["speed_ratios"]
        lines.append(
            f"| {row['preset']}, {h}x{w} | {row['precision']} | {what} | "
            f"{timing(s, row['sdmnet_window'], True)} | {timing(p, row['psmnet_window'], False)} | "
            f"{row['speed_ratio']:.2f}x ({min(ratios):.2f}-{max(ratios):.2f}) | "
            f"{s['peak_mb']:.0f} / {p['peak_mb']:.0f} ({s['step_mb']:.0f} / {p['step_mb']:.0f}) | "
            f"{row['memory_ratio']:.2f}x ({row['step_memory_ratio']:.2f}x) |"
        )
    return "\n".join(lines)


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
    step's resident set depends on how the heap has fragmented (PSMNet's step at the ``cpu`` preset varied 2-3x
    from one fresh process to the next).

    Args:
        presets, precisions, recomputes, mirrors: the combinations to measure (see :func:`build_steps`).
        heaps: the C heap's policies for freed memory (:mod:`sdmnet.bench.heap`), each in its own workers.
        shape: (H, W) of the images (None: the preset's, :data:`SHAPES`; paper's for a TOML file).
        steps: timed training rounds (one step of each network per round); inference rows time
            ``INFER_ROUNDS_PER_STEP`` times as many.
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
        h, w = shape or SHAPES.get(str(preset), SHAPES["paper"])
        options = {
            "preset": preset,
            "mode": mode,
            "precision": precision,
            "height": h,
            "width": w,
            "steps": steps,
            "perceptual": perceptual,
            "recompute": recompute,
            "mirror": mirror,
            "psmnet_max_disp": psmnet_max_disp,
            "threads": threads,
            "device": device,
        }
        row = measure(**options, heap=heap, part="time")
        memory = {name: measure(**options, heap="system", part="memory", memory_of=name)[name] for name in NETWORKS}
        rows.append({**merge_memory(row, memory), "memory_heap": memory_heap(device)})
        if bar.disable:  # a log or a pipe gets a line per row instead of the bar
            where = f"({preset}, {precision} {step_label(rows[-1])}), {time.perf_counter() - start:.0f} s so far"
            log.info("bench: row %d of %d done %s", len(rows), len(jobs), where)
    return rows


def bench_precisions(requested: Sequence[str] | None, device: str) -> list[str]:
    """The precisions to time: ``requested`` (once each, in order), or by default float32 and, where ``device``
    computes bfloat16 natively, bfloat16 too.

    Emulated bfloat16 is slow and says nothing of a device with bfloat16 units: on a 2-core Ice Lake Xeon
    (AVX-512, no bfloat16 unit) the ``cpu`` preset's SDMNet training step took 2.9x its float32 time, and on an
    AVX2-only EPYC, where oneDNN runs no bfloat16 at all, one ``cpu``-preset bfloat16 training row took 18
    minutes (README, Speed). So the default leaves it out with one line saying why; asked for by name it runs,
    after a warning that its rows time the emulation.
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
            "there (README, Speed)",
            why,
        )
    return list(dict.fromkeys(requested))


def bfloat16_note(rows: list[dict[str, Any]]) -> str:
    """``; bfloat16 native (...)`` or ``; bfloat16 emulated (...)`` when a row ran in bfloat16, else nothing."""
    if not any(row["precision"] == "bfloat16" for row in rows):
        return ""
    from sdmnet.nn.precision import native_bfloat16

    native, why = native_bfloat16(rows[0].get("device", "cpu"))
    return f"; bfloat16 {'native' if native else 'emulated'} ({why})"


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
        f"forward and backward, {fig['seconds']:.2f} s ({min(fig['seconds_all']):.2f}-{max(fig['seconds_all']):.2f})"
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
        f"({INFER_ROUNDS_PER_STEP * steps} for inference) after one warm-up step each; median seconds per step "
        f"(range); SDMNet train = both views, all losses (perceptual={perceptual}); PSMNet train = one view, "
        f"supervised 3-output smooth-L1; {memory_wording(rows[0])}; "
        f"{rows[0]['threads']} threads, load average {os.getloadavg()[0]:.1f} on "
        f"{os.cpu_count()} cores{bfloat16_note(rows)}"
    )
    print(table)
    for row in rows:
        if "features" in row:
            fig = row["features"]
            print(
                f"{row['preset']}, {row['precision']} {step_label(row)}: SDMNet's 2D features of both images alone "
                f"{fig['seconds']:.2f} s ({min(fig['seconds_all']):.2f}-{max(fig['seconds_all']):.2f}); PSMNet s / "
                f"features s = {row['psmnet']['seconds'] / fig['seconds']:.2f}x bounds the inference ratio of any "
                f"search window with this feature extractor"
            )
        if "features_train" in row:
            print(training_bound_line(row))
        if "perceptual_term" in row:
            fig, step = row["perceptual_term"], row["sdmnet"]["seconds"]
            rest = step - fig["seconds"]
            versus = f"{row['psmnet']['seconds'] / rest:.2f}x" if rest > 0 else "- (the term took the whole step)"
            print(
                f"{row['preset']}, {row['precision']} {step_label(row)}: SDMNet's perceptual "
                f"term alone (VGG16 over both views, forward and backward) {fig['seconds']:.2f} s "
                f"({min(fig['seconds_all']):.2f}-{max(fig['seconds_all']):.2f}) of its {step:.2f} s step; "
                f"PSMNet s / (SDMNet s - term s) = {versus}"
            )
    if out:
        atomic_write_json(out, {"rows": rows, "table": table})
    return table


if __name__ == "__main__":
    print(json.dumps(worker(worker_parser().parse_args())))
