"""The ``sdmnet bench`` measurements: training-step time, inference time, peak memory and parameters of SDMNet.

The command is :mod:`sdmnet.bench_cli`.

Each figure is measured in a fresh subprocess (``python -m sdmnet.bench --preset ... --mode ...``), so its peak resident
memory (``resource.getrusage(RUSAGE_SELF).ru_maxrss``, which sees torch's allocations, unlike tracemalloc)
belongs to that measurement alone. A training step is the full SDMNet step: both views through the network,
every loss term (perceptual on a seeded random VGG16, which costs the same as ImageNet weights), backward and
Adam. Inference is one left-view disparity. One untimed warm-up step precedes the timed ones (oneDNN builds
its kernels on the first call). ``--recompute`` overrides the preset's activation checkpointing
(``ModelConfig.recompute``), so the memory it saves and the time it costs can be read side by side. The
reference figures are the original PSMNet code (stacked hourglass,
maxdisp 160) run on the CPU of the 2-core development machine.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tqdm import tqdm

from phantom.common.files import atomic_write_json
from sdmnet.config import RECOMPUTE_CHOICES

PSMNET_REFERENCE = {"train_s": 24.0, "infer_s": 4.9, "peak_mb": 3300.0, "params_m": 5.2}
SHAPES = {"paper": (256, 512), "cpu": (128, 256)}


def worker(
    preset: str, mode: str, precision: str, steps: int, perceptual: str, threads: int, recompute: str = "preset"
) -> dict[str, Any]:
    """Measure one (preset, mode) in this process; returns seconds per step, peak RSS and parameters.

    ``recompute`` overrides the preset's activation checkpointing (``'preset'`` keeps it).
    """
    import resource

    import torch

    from sdmnet.config import load_run_config, with_overrides
    from sdmnet.losses import SelfSupervisedLoss
    from sdmnet.model import SDMNet, count_parameters
    from sdmnet.vgg import build_perceptual_network

    if threads > 0:
        torch.set_num_threads(threads)
    cfg = load_run_config(preset)
    recompute = cfg.model.recompute if recompute == "preset" else recompute
    cfg = with_overrides(cfg, model={"precision": precision, "recompute": recompute})
    h, w = SHAPES[preset]
    torch.manual_seed(0)
    model = SDMNet(cfg.model)
    model.aggregation.to(memory_format=torch.channels_last_3d)
    gen = torch.Generator().manual_seed(0)
    left, right = torch.rand(1, 1, h, w, generator=gen), torch.rand(1, 1, h, w, generator=gen)
    if mode == "train":
        vgg, _ = build_perceptual_network(perceptual, seed=0)
        bf16 = precision == "bfloat16"
        loss = SelfSupervisedLoss(cfg.loss, cfg.model.margin_px, float(cfg.model.max_disp), vgg, bf16)
        optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
        model.train()

        def run() -> None:
            disp_l, disp_r = model(left, right, both=True)
            total = loss(left, right, disp_l, disp_r)["total"]
            optimizer.zero_grad(set_to_none=True)
            total.backward()
            optimizer.step()

    else:
        model.eval()

        def run() -> None:
            with torch.inference_mode():
                model(left, right)

    setup_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    run()
    times, cpu_times = [], []
    for _ in range(steps):
        start, cpu_start = time.perf_counter(), time.process_time()
        run()
        times.append(time.perf_counter() - start)
        cpu_times.append(time.process_time() - cpu_start)
    return {
        "preset": preset,
        "mode": mode,
        "precision": precision,
        "recompute": recompute,
        "shape": [1, 1, h, w],
        "max_disp": cfg.model.max_disp,
        "seconds": min(times),
        "seconds_all": times,
        "cpu_seconds": min(cpu_times),
        "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "setup_mb": setup_mb,
        "params": count_parameters(model),
        "threads": torch.get_num_threads(),
    }


def measure(
    preset: str, mode: str, precision: str, steps: int, perceptual: str, threads: int, recompute: str = "preset"
) -> dict[str, Any]:
    """Run :func:`worker` in a fresh Python process and return its JSON result."""
    cmd = [sys.executable, "-m", "sdmnet.bench", "--preset", preset, "--mode", mode, "--precision", precision]
    cmd += ["--steps", str(steps), "--perceptual", perceptual, "--threads", str(threads), "--recompute", recompute]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        tail = (done.stderr.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"bench worker {preset}/{mode}/{precision} failed: {tail}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def format_table(rows: list[dict[str, Any]]) -> str:
    """The bench table, with PSMNet's reference figures and the speed-up against them for the paper shapes."""
    head = (
        "| preset | shape, D | precision, recompute | train step s (CPU s) | inference s (CPU s) "
        "| peak MB (train / infer) | params M |"
    )
    lines = [head, "|---|---|---|---|---|---|---|"]
    ref = PSMNET_REFERENCE
    for row in rows:
        h, w = row["shape"][2:]
        train, infer = row["train"], row["infer"]
        note = ""
        if row["preset"] == "paper":
            note = f" ({ref['train_s'] / train['seconds']:.1f}x / {ref['infer_s'] / infer['seconds']:.1f}x vs PSMNet)"
        lines.append(
            f"| {row['preset']} | 1x1x{h}x{w}, {train['max_disp']} | {row['precision']}, {train['recompute']} | "
            f"{train['seconds']:.2f} "
            f"({train['cpu_seconds']:.1f}) | {infer['seconds']:.2f} ({infer['cpu_seconds']:.1f}){note} | "
            f"{train['peak_mb']:.0f} / {infer['peak_mb']:.0f} | "
            f"{train['params'] / 1e6:.2f} |"
        )
    lines.append(
        f"| PSMNet (reference) | 1x1x256x512, 160 | float32 | {ref['train_s']:.1f} | {ref['infer_s']:.1f} | "
        f"{ref['peak_mb']:.0f} | {ref['params_m']:.1f} |"
    )
    return "\n".join(lines)


def run_bench(
    presets: Sequence[str],
    precisions: Sequence[str],
    recomputes: Sequence[str],
    *,
    steps: int = 0,
    perceptual: str = "random",
    threads: int = 0,
) -> list[dict[str, Any]]:
    """Measure every (preset, precision, recompute): one training-step and one inference subprocess each.

    Args:
        presets, precisions, recomputes: the combinations to measure (see :func:`worker`).
        steps: timed steps (0: 1 at the paper shape, 2 at the cpu shape); inference times at least 2.
        perceptual: ``random`` or ``off``.
        threads: torch threads (0: torch's default).

    Returns:
        one row per combination with its ``train`` and ``infer`` figures.
    """
    jobs = [(p, prec, rc) for p in presets for prec in precisions for rc in recomputes]
    rows = []
    for preset, precision, recompute in tqdm(jobs, desc="sdmnet bench", disable=not sys.stderr.isatty()):
        n = steps if steps else (1 if preset == "paper" else 2)
        train = measure(preset, "train", precision, n, perceptual, threads, recompute)
        infer = measure(preset, "infer", precision, max(n, 2), perceptual, threads, recompute)
        rows.append({"preset": preset, "precision": precision, "shape": train["shape"], "train": train, "infer": infer})
    return rows


def report(rows: list[dict[str, Any]], perceptual: str, out: str | Path | None = None) -> str:
    """Print the header line and the table of ``rows`` (and write them as JSON to ``out``); returns the table."""
    table = format_table(rows)
    print(
        f"SDMNet bench: full training step (both views, all losses, perceptual={perceptual}), "
        f"{rows[0]['train']['threads']} threads; best timed step after one warm-up (wall s, process CPU s); "
        f"peak = max RSS of a fresh process; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )
    print(table)
    if out:
        atomic_write_json(out, {"rows": rows, "psmnet_reference": PSMNET_REFERENCE, "table": table})
    return table


def worker_main(argv: Sequence[str] | None = None) -> int:
    """``python -m sdmnet.bench --preset P --mode M ...``: run :func:`worker` and print its JSON line."""
    parser = argparse.ArgumentParser(prog="python -m sdmnet.bench", description="one sdmnet bench measurement")
    parser.add_argument("--preset", required=True, choices=sorted(SHAPES))
    parser.add_argument("--mode", required=True, choices=["train", "infer"])
    parser.add_argument("--precision", required=True, choices=["float32", "bfloat16"])
    parser.add_argument("--steps", type=int, required=True)
    parser.add_argument("--perceptual", required=True, choices=["random", "off"])
    parser.add_argument("--threads", type=int, required=True)
    parser.add_argument("--recompute", default="preset", choices=["preset", *RECOMPUTE_CHOICES])
    a = parser.parse_args(argv)
    print(json.dumps(worker(a.preset, a.mode, a.precision, a.steps, a.perceptual, a.threads, a.recompute)))
    return 0


if __name__ == "__main__":
    raise SystemExit(worker_main())
