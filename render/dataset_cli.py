"""``vein-factory dataset``, ``preview``, ``validate`` and ``bench dataset``: thin commands over the factory."""

from __future__ import annotations

import argparse
import logging
import shutil
import tempfile
import time
from pathlib import Path

from phantom.common.cli import add_command

log = logging.getLogger("veinstereo.dataset")


def default_split(n: int) -> tuple[int, int, int]:
    """The paper's 40/4/4 proportions for ``n`` pairs: val = test = round(n / 12), train the rest."""
    held = round(n / 12)
    return n - 2 * held, held, held


def dataset_command(args: argparse.Namespace) -> int:
    """Make (or finish) a dataset and print where it is and what was done."""
    from render.dataset import DatasetSpec, generate, parse_shard, parse_split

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
    state = "complete" if report.complete else "not complete yet (other shards pending)"
    print(
        f"{report.root}: {report.planned} samples in this job ({report.rendered} rendered, {report.kept} kept) "
        f"in {report.wall_s:.1f} s; dataset {state}"
    )
    return 0


def preview_command(args: argparse.Namespace) -> int:
    """Write the contact sheet of a dataset."""
    from render.preview import write_preview

    layout = write_preview(args.dir, args.out, count=args.count)
    lo, hi = layout.disparity_range
    print(f"{args.out}: {len(layout.samples)} samples, disparity {lo:.2f} .. {hi:.2f} px")
    return 0


def validate_command(args: argparse.Namespace) -> int:
    """Check a dataset; print each problem on its own line, then the summary; non-zero exit on any problem."""
    from render.validate import validate_dataset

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


def bench_dataset_command(args: argparse.Namespace) -> int:
    """Pairs per minute with 1 and 2 workers, the factory's overhead over bare render_sample, peak memory."""
    from render.dataset import DatasetSpec, generate, resolve_spec, sample_seed
    from render.parallel import available_cores
    from render.sample import render_sample

    pairs, cores, seed = args.pairs, available_cores(), args.seed
    spec = DatasetSpec(scene=args.scene, rig=args.rig, quality=args.quality, n=pairs, split=(pairs, 0, 0), seed=seed)
    scene = resolve_spec(spec)["scene"]["path"]
    work = Path(tempfile.mkdtemp(prefix="vein-bench-dataset-"))
    try:
        # One pair first, not counted: loads the variant and compiles the kernels, as any long run does once.
        render_sample(scene, spec.rig, spec.quality, sample_seed(seed, pairs), work / "warm", threads=cores)
        start = time.perf_counter()
        for k in range(pairs):
            render_sample(scene, spec.rig, spec.quality, sample_seed(seed, k), work / f"bare{k}", threads=cores)
        bare_s = time.perf_counter() - start
        one = generate(spec, work / "w1", workers=1, progress=False)
        two = generate(spec, work / "w2", workers=2, progress=False)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    render_one = sum(r["render_s"] for r in one.results)
    peak_two: dict[int, float] = {}
    for r in two.results:
        peak_two[r["pid"]] = max(peak_two.get(r["pid"], 0.0), r["maxrss_mib"])
    # what the two workers spent outside their jobs: process start-up (imports, variant, kernels) and waiting
    idle_two = 2 * two.wall_s - sum(r["job_s"] for r in two.results)
    lines = [
        f"bench dataset: scene {Path(scene).name}, rig {spec.rig}, quality {spec.quality}, "
        f"{pairs} pairs, {cores} cores",
        f"  bare render_sample loop : {bare_s:7.1f} s  {60 * pairs / bare_s:6.2f} pairs/min  ({cores} threads)",
        f"  --workers 1             : {one.wall_s:7.1f} s  {60 * pairs / one.wall_s:6.2f} pairs/min  "
        f"({cores} threads, in this process)",
        f"  --workers 2             : {two.wall_s:7.1f} s  {60 * pairs / two.wall_s:6.2f} pairs/min  "
        f"({max(1, cores // 2)} threads each, spawned processes, start-up included)",
        f"  factory overhead (--workers 1): {100 * (one.wall_s - render_one) / render_one:.2f} % of the run spent "
        f"outside render_sample (target < 5 %); wall time vs the bare loop "
        f"{100 * (one.wall_s - bare_s) / bare_s:+.1f} %",
        f"  --workers 2: {idle_two:.1f} s of worker time outside jobs (start-up, waiting); "
        f"mean render_sample {sum(r['render_s'] for r in two.results) / len(two.results):.1f} s per pair",
        f"  peak memory per worker (VmHWM): --workers 1 {one.results[-1]['maxrss_mib']:.0f} MiB (this process, "
        "which also ran the bare loop); --workers 2 " + ", ".join(f"{m:.0f}" for m in peak_two.values()) + " MiB",
    ]
    print("\n".join(lines))
    return 0


def register(subparsers: argparse._SubParsersAction, bench_targets: argparse._SubParsersAction) -> None:
    """Add ``dataset``, ``preview`` and ``validate`` to ``vein-factory`` and ``dataset`` to its bench group."""
    parser = add_command(
        subparsers,
        "dataset",
        dataset_command,
        help="render a dataset of stereo pairs (resumable; local workers, Ray or shards)",
        example="vein-factory dataset --scene scenes/acrylic.toml --rig paper --quality final --n 48 "
        "--split 40/4/4 --seed 1 --out data/acrylic",
    )
    parser.add_argument("--scene", default="acrylic", help="scene preset (a TOML file or a name in scenes/)")
    parser.add_argument("--rig", default="paper", help="rig preset in scenes/rigs.toml: paper, cpu, tiny")
    parser.add_argument("--quality", default="final", help="quality preset in scenes/quality.toml: test, draft, final")
    parser.add_argument("--n", type=int, default=48, help="number of stereo pairs")
    parser.add_argument(
        "--split", default=None, help="TRAIN/VAL/TEST counts summing to --n; None: the paper's 40/4/4 shares of --n"
    )
    parser.add_argument("--seed", type=int, default=1, help="dataset seed (sample k gets SeedSequence([seed, k]))")
    parser.add_argument("--out", required=True, help="dataset folder (an existing one is resumed)")
    parser.add_argument("--format", choices=("middlebury", "kitti"), default="middlebury", help="kitti adds KITTI 2015")
    parser.add_argument("--kitti-grey", action="store_true", help="KITTI images as grey image_0/image_1")
    parser.add_argument("--keep-meshes", action="store_true", help="also write each sample's PLY meshes")
    parser.add_argument("--workers", type=int, default=1, help="local worker processes, each rendering whole samples")
    parser.add_argument(
        "--threads", type=int, default=None, help="renderer threads per sample; None: cores // workers (1 per Ray task)"
    )
    parser.add_argument("--backend", choices=("local", "ray"), default="local", help="where samples render")
    parser.add_argument("--address", default=None, help="Ray cluster to join (auto, HOST:PORT, ray://HOST:PORT)")
    parser.add_argument("--shard", default=None, help="I/N: render only samples with index = I mod N (job arrays)")
    parser.add_argument("--overwrite", action="store_true", help="replace a dataset made with another configuration")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")

    parser = add_command(
        subparsers,
        "preview",
        preview_command,
        help="contact sheet of a few samples: left, right, colour disparity with scale bar, vessels, occlusion",
        example="vein-factory preview data/acrylic --out sheet.png",
    )
    parser.add_argument("dir", help="dataset folder")
    parser.add_argument("--out", required=True, help="PNG to write")
    parser.add_argument("--count", type=int, default=4, help="number of samples shown")

    parser = add_command(
        subparsers,
        "validate",
        validate_command,
        help="re-read every sample: files, checksums, label ranges, left-right consistency, calib; summary",
        example="vein-factory validate data/acrylic",
    )
    parser.add_argument("dir", help="dataset folder")
    parser.add_argument("--lr-tol", type=float, default=0.1, help="left-right consistency tolerance, px")
    parser.add_argument(
        "--lr-max-fraction", type=float, default=1.0, help="percent of visible pixels allowed beyond --lr-tol"
    )

    parser.add_argument(
        "--depth-tol", type=float, default=5.0, help="percent depth may differ from f*b/(disp+doffs) (refraction)"
    )

    parser = add_command(
        bench_targets,
        "dataset",
        bench_dataset_command,
        help="pairs per minute with --workers 1 and 2, factory overhead vs bare render_sample, peak memory",
        example="vein-factory bench dataset --rig cpu --quality draft --pairs 4",
    )
    parser.add_argument("--scene", default="acrylic", help="scene preset")
    parser.add_argument("--rig", default="cpu", help="rig preset")
    parser.add_argument("--quality", default="draft", help="quality preset")
    parser.add_argument("--pairs", type=int, default=4, help="pairs per measurement (keep it small and even)")
    parser.add_argument("--seed", type=int, default=1, help="dataset seed of the measured pairs")


__all__ = ["bench_dataset_command", "dataset_command", "default_split", "preview_command", "register"]
