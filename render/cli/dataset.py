"""``vein-factory dataset``, ``preview``, ``validate``, ``stats`` and ``bench dataset``: over the factory."""

from __future__ import annotations

import argparse
import logging

from phantom.common.cli import SEED, add_command, float_range, int_range, path_arguments
from phantom.common.files import check_output_path
from render.cli.options import add_quality, add_rig, add_scene, add_threads

DATASET = "a folder made by vein-factory dataset"  # what an empty dir argument is refused with (path_arguments)

log = logging.getLogger("veinstereo.dataset")


def default_split(n: int) -> tuple[int, int, int]:
    """The paper's 40/4/4 proportions for ``n`` pairs: val = test = round(n / 12), train the rest."""
    held = round(n / 12)
    return n - 2 * held, held, held


def dataset_command(args: argparse.Namespace) -> int:
    """Make (or finish) a dataset and print where it is and what was done."""
    from render.dataset.factory import generate
    from render.dataset.spec import DatasetSpec, parse_shard, parse_split

    split = parse_split(args.split) if args.split else default_split(args.n)
    formats = ("middlebury", "kitti") if args.format == "kitti" else ("middlebury",)
    spec = DatasetSpec(
        scene=args.scene,
        rig=args.rig,
        quality=args.quality,
        n=args.n,
        split=split,
        seed=args.seed,
        formats=formats,
        kitti_grey=args.kitti_grey,
        keep_meshes=args.keep_meshes,
    )
    report = generate(
        spec,
        args.out,
        workers=args.workers,
        threads=args.threads,
        backend=args.backend,
        address=args.address,
        shard=parse_shard(args.shard),
        overwrite=args.overwrite,
        progress=not args.no_progress,
    )
    if report.recovery is not None:
        rec = report.recovery
        print(
            f"{report.root}: manifest rebuilt from the sample folders ({rec['reason']}): {len(rec['kept'])} samples "
            f"verified by their checksums.json and kept, {len(rec['rendered_again'])} rendered again; details in "
            "recovery.json"
        )
    state = "complete" if report.complete else "not complete yet (other shards pending)"
    print(
        f"{report.root}: {report.planned} samples in this job ({report.rendered} rendered, {report.kept} kept) "
        f"in {report.wall_s:.1f} s; dataset {state}"
    )
    return 0


def preview_command(args: argparse.Namespace) -> int:
    """Write the contact sheet of a dataset."""
    from render.dataset.preview import check_sheet_path, is_sheet, write_preview

    check_sheet_path(args.out, "--out")
    check_output_path(args.out, "--out", kind="file", earlier=is_sheet)
    layout = write_preview(args.dir, args.out, count=args.count)
    lo, hi = layout.disparity_range
    print(f"{args.out}: {len(layout.samples)} samples, disparity {lo:.2f} .. {hi:.2f} px")
    return 0


def validate_command(args: argparse.Namespace) -> int:
    """Check a dataset; print each problem on its own line, then the summary; non-zero exit on any problem."""
    from render.dataset.validate import validate_dataset

    report = validate_dataset(
        args.dir,
        lr_tol_px=args.lr_tol,
        lr_max_fraction=args.lr_max_fraction / 100.0,
        depth_rtol=args.depth_tol / 100.0,
    )
    for problem in report.problems:
        print(f"problem: {problem}")
    print(report.summary())
    return 0 if report.ok else 1


def stats_command(args: argparse.Namespace) -> int:
    """Print the variety figures of a dataset: one line per finished sample, then the summary line."""
    from render.dataset.stats import dataset_stats, report

    print(report(dataset_stats(args.dir)))
    return 0


def bench_dataset_command(args: argparse.Namespace) -> int:
    """Pairs per minute with 1 and 2 workers, the factory's overhead over bare render_sample, peak memory."""
    from render.bench.dataset import bench_dataset

    return bench_dataset(args.scene, args.rig, args.quality, pairs=args.pairs, seed=args.seed)


def register(subparsers: argparse._SubParsersAction, bench_targets: argparse._SubParsersAction) -> None:
    """Add ``dataset``, ``preview``, ``validate`` and ``stats`` to ``vein-factory`` and ``dataset`` to its bench
    group."""
    _register_dataset(subparsers)
    _register_preview(subparsers)
    _register_validate(subparsers)
    _register_stats(subparsers)
    _register_bench_dataset(bench_targets)


def _register_dataset(subparsers: argparse._SubParsersAction) -> None:
    parser = add_command(
        subparsers,
        "dataset",
        dataset_command,
        help="render a dataset of stereo pairs (resumable; local workers, Ray or shards)",
        example="vein-factory dataset --scene scenes/acrylic.toml --rig paper --quality final --n 48 "
        "--split 40/4/4 --seed 1 --out data/acrylic",
        keeps_partial_output=True,
        out_kind="dataset",
    )
    add_scene(parser, "acrylic")
    add_rig(parser, "paper")
    add_quality(parser, "final")
    parser.add_argument("--n", type=int_range(1, 10_000_000), default=48, help="number of stereo pairs")
    parser.add_argument(
        "--split", default=None, help="TRAIN/VAL/TEST counts summing to --n (default: the paper's 40/4/4 shares of --n)"
    )
    parser.add_argument("--seed", type=SEED, default=1, help="dataset seed (sample k gets SeedSequence([seed, k]))")
    parser.add_argument("--out", required=True, help="dataset folder (an existing one is resumed)")
    parser.add_argument("--format", choices=("middlebury", "kitti"), default="middlebury", help="kitti adds KITTI 2015")
    parser.add_argument("--kitti-grey", action="store_true", help="KITTI images as grey image_0/image_1")
    parser.add_argument("--keep-meshes", action="store_true", help="also write each sample's PLY meshes")
    parser.add_argument(
        "--workers", type=int_range(1, 1024), default=1, help="local worker processes, each rendering whole samples"
    )
    add_threads(parser, help="renderer threads per sample (default: cores // workers; 1 per Ray task)")
    parser.add_argument("--backend", choices=("local", "ray"), default="local", help="where samples render")
    parser.add_argument("--address", default=None, help="Ray cluster to join (auto, HOST:PORT, ray://HOST:PORT)")
    parser.add_argument("--shard", default=None, help="I/N: render only samples with index = I mod N (job arrays)")
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="replace a dataset made with another configuration or renderer, and the files derived from its images "
        "(sgbm_params.json)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _register_preview(subparsers: argparse._SubParsersAction) -> None:
    parser = add_command(
        subparsers,
        "preview",
        preview_command,
        help="contact sheet of a few samples: left, right, colour disparity with scale bar, vessels, occlusion",
        example="vein-factory preview data/acrylic --out sheet.png",
        out_kind="file",
    )
    parser.add_argument("dir", help="dataset folder")
    path_arguments(parser, dir=DATASET)
    parser.add_argument("--out", required=True, help="PNG to write")
    parser.add_argument("--count", type=int_range(1, 1000), default=4, help="number of samples shown")


def _register_validate(subparsers: argparse._SubParsersAction) -> None:
    parser = add_command(
        subparsers,
        "validate",
        validate_command,
        help="re-read every sample: files, checksums, label ranges, left-right consistency, calib; summary",
        example="vein-factory validate data/acrylic",
    )
    parser.add_argument("dir", help="dataset folder")
    path_arguments(parser, dir=DATASET)
    parser.add_argument("--lr-tol", type=float_range(0.0), default=0.1, help="left-right consistency tolerance, px")
    parser.add_argument(
        "--lr-max-fraction",
        type=float_range(0.0, 100.0),
        default=1.0,
        help="percent of visible pixels allowed beyond --lr-tol",
    )
    parser.add_argument(
        "--depth-tol",
        type=float_range(0.0),
        default=5.0,
        help="percent depth may differ from f*b/(disp+doffs) (refraction)",
    )


def _register_stats(subparsers: argparse._SubParsersAction) -> None:
    parser = add_command(
        subparsers,
        "stats",
        stats_command,
        help="how varied a dataset is: disparity range, relief beyond a plane, vessel contrast, render time per pair",
        example="vein-factory stats data/acrylic_varied",
    )
    parser.add_argument("dir", help="dataset folder (with manifest.json)")
    path_arguments(parser, dir=DATASET)


def _register_bench_dataset(bench_targets: argparse._SubParsersAction) -> None:
    parser = add_command(
        bench_targets,
        "dataset",
        bench_dataset_command,
        help="pairs per minute with --workers 1 and 2, factory overhead vs bare render_sample, peak memory",
        example="vein-factory bench dataset --rig cpu --quality draft --pairs 4",
    )
    add_scene(parser, "acrylic")
    add_rig(parser, "cpu")
    add_quality(parser, "draft")
    parser.add_argument(
        "--pairs", type=int_range(1, 10_000), default=4, help="pairs per measurement (keep it small and even)"
    )
    parser.add_argument("--seed", type=SEED, default=1, help="dataset seed of the measured pairs")


__all__ = [
    "bench_dataset_command",
    "dataset_command",
    "default_split",
    "preview_command",
    "register",
    "stats_command",
]
