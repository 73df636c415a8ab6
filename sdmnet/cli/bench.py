"""``sdmnet bench``: declares the command's arguments and calls :func:`sdmnet.bench.run.run_bench`."""

from __future__ import annotations

import argparse

from phantom.common.cli import add_command, int_range
from phantom.common.config import UserError
from sdmnet.bench.heap import HEAP_POLICIES
from sdmnet.bench.report import REPORT_KEYS, report
from sdmnet.bench.run import bench_precisions, run_bench
from sdmnet.cli.options import add_perceptual_argument, add_preset_argument
from sdmnet.config import MIRROR_CHOICES, RECOMPUTE_CHOICES

MAX_SHAPE_PX = 4096  # a cost volume of 4096 x 4096 px already needs far more memory than these machines have


def parse_shape(text: str) -> tuple[int, int]:
    """``HxW`` (e.g. ``256x512``) as (H, W); one line for anything else."""
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.isdigit() and 16 <= int(p) <= MAX_SHAPE_PX for p in parts):
        raise UserError(f"--shape {text!r}: give HxW in px, both >= 16 and <= {MAX_SHAPE_PX} (e.g. 256x512)")
    return int(parts[0]), int(parts[1])


def bench_command(args: argparse.Namespace) -> int:
    """``sdmnet bench``: measure and print the table (and write it as JSON with ``--out``)."""
    from phantom.common.files import check_output_path, json_with_keys
    from sdmnet.nn.device import resolve_device

    if args.out:  # an existing file is replaced only where it is an earlier --out of this command
        check_output_path(args.out, "--out", kind="file", earlier=json_with_keys(*REPORT_KEYS))
    device = str(resolve_device(args.device))  # no CUDA here is one line before any worker starts
    rows = run_bench(
        args.presets,
        bench_precisions(args.precision, device),
        args.recompute,
        mirrors=args.mirror,
        heaps=args.heap,
        shape=parse_shape(args.shape) if args.shape else None,
        steps=args.steps,
        perceptual=args.perceptual,
        psmnet_max_disp=args.psmnet_max_disp,
        threads=args.threads,
        device=device,
    )
    report(rows, args.steps, args.perceptual, args.out or None)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Register ``sdmnet bench``."""
    parser = add_command(
        subparsers,
        "bench",
        bench_command,
        help="time SDMNet's training step and inference beside a PSMNet reference in the same run, with peak memory",
        example="sdmnet bench --presets paper --precision float32 bfloat16 --steps 3",
        out_kind="file",
    )
    add_preset_argument(parser, "'paper', 'cpu', 'cpu_paper' or preset TOML files", default=("paper", "cpu"), many=True)
    parser.add_argument(
        "--precision",
        nargs="+",
        default=None,
        choices=["float32", "bfloat16"],
        help="autocast dtype of both networks (default: float32, and bfloat16 where the device computes it "
        "natively: a GPU that has it, a CPU with AMX or AVX512-BF16)",
    )
    parser.add_argument(
        "--recompute",
        nargs="+",
        default=["preset"],
        choices=["preset", *RECOMPUTE_CHOICES],
        help="SDMNet's activation checkpointing in training ('preset': the preset's own setting)",
    )
    parser.add_argument(
        "--mirror",
        nargs="+",
        default=["preset"],
        choices=["preset", *MIRROR_CHOICES],
        help="how SDMNet's training step matches the right view ('preset': the preset's own setting)",
    )
    parser.add_argument(
        "--steps",
        type=int_range(1, 100_000),
        default=3,
        help="timed training rounds, one step of each network per round (inference: 4x as many)",
    )
    parser.add_argument(
        "--shape", default="", help="HxW instead of the preset's crop (paper 256x512, cpu 64x256, cpu_paper 128x256)"
    )
    parser.add_argument(
        "--psmnet-max-disp",
        type=int_range(0, MAX_SHAPE_PX),
        default=0,
        help="PSMNet's D, a multiple of 4 up to the bench images' width (0: the preset rig's ndisp: paper 160, cpu 48)",
    )
    add_perceptual_argument(parser, ("random", "off"), "perceptual network", default="random")
    parser.add_argument("--threads", type=int_range(0, 4096), default=0, help="torch threads (0: torch's default)")
    parser.add_argument(
        "--heap",
        nargs="+",
        default=["keep"],
        choices=list(HEAP_POLICIES),
        help="what the C heap does with freed memory, the same for both networks: keep it for reuse, or "
        "the system's default, which sdmnet train runs under (glibc: each step faults its large tensors' pages in "
        "afresh)",
    )
    parser.add_argument(
        "--device",
        default="cpu",
        help="torch device of both networks: cpu, cuda or cuda:N (timed steps synchronised, memory from CUDA's "
        "allocator)",
    )
    parser.add_argument("--out", help="also write the figures as JSON here")
