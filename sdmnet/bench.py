"""``sdmnet bench``: training-step time, inference time, peak memory and parameter count of SDMNet.

Each figure is measured in a fresh subprocess (``python -m sdmnet.bench --worker ...``), so its peak resident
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
from typing import Any

from phantom.common.cli import add_command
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
    cmd = [sys.executable, "-m", "sdmnet.bench", "--worker", preset, mode, precision, str(steps), perceptual]
    cmd += [str(threads), recompute]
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


def bench_command(args: argparse.Namespace) -> int:
    """``sdmnet bench``: measure and print the table (and write it as JSON with ``--out``)."""
    from tqdm import tqdm

    jobs = [(p, prec, rc) for p in args.presets for prec in args.precision for rc in args.recompute]
    rows = []
    for preset, precision, recompute in tqdm(jobs, desc="sdmnet bench", disable=not sys.stderr.isatty()):
        steps = args.steps if args.steps else (1 if preset == "paper" else 2)
        train = measure(preset, "train", precision, steps, args.perceptual, args.threads, recompute)
        infer = measure(preset, "infer", precision, max(steps, 2), args.perceptual, args.threads, recompute)
        rows.append({"preset": preset, "precision": precision, "shape": train["shape"], "train": train, "infer": infer})
    table = format_table(rows)
    print(
        f"SDMNet bench: full training step (both views, all losses, perceptual={args.perceptual}), "
        f"{rows[0]['train']['threads']} threads; best timed step after one warm-up (wall s, process CPU s); "
        f"peak = max RSS of a fresh process; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )
    print(table)
    if args.out:
        from phantom.common.files import atomic_write_json

        atomic_write_json(args.out, {"rows": rows, "psmnet_reference": PSMNET_REFERENCE, "table": table})
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Register ``sdmnet bench``."""
    parser = add_command(
        subparsers,
        "bench",
        bench_command,
        help="time a training step and an inference, and measure peak memory and parameters, at paper and cpu shapes",
        example="sdmnet bench --presets paper cpu --precision float32 bfloat16",
    )
    parser.add_argument("--presets", nargs="+", default=["paper", "cpu"], choices=sorted(SHAPES))
    parser.add_argument(
        "--precision", nargs="+", default=["bfloat16"], choices=["float32", "bfloat16"], help="autocast dtype"
    )
    parser.add_argument(
        "--recompute",
        nargs="+",
        default=["preset"],
        choices=["preset", *RECOMPUTE_CHOICES],
        help="activation checkpointing in training ('preset': the preset's own setting)",
    )
    parser.add_argument("--steps", type=int, default=0, help="timed steps (0: 1 at paper shape, 2 at cpu shape)")
    parser.add_argument("--perceptual", default="random", choices=["random", "off"], help="perceptual network")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--out", default="", help="also write the figures as JSON here")


if __name__ == "__main__":
    if len(sys.argv) == 9 and sys.argv[1] == "--worker":
        _, _, p, m, prec, n, perc, thr, rc = sys.argv
        print(json.dumps(worker(p, m, prec, int(n), perc, int(thr), rc)))
    else:
        usage = "usage: python -m sdmnet.bench --worker PRESET MODE PRECISION STEPS PERCEPTUAL THREADS RECOMPUTE"
        print(usage, file=sys.stderr)
        raise SystemExit(2)
