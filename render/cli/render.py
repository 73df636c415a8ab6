"""``vein-factory render`` (one sample) and ``vein-factory bench render``: arguments, then the library call.

The benchmark itself is :mod:`render.bench.render`; the sample is :func:`render.sample_worker.render_sample`.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from phantom.common.cli import SEED, add_command, int_range
from render.cli.options import add_quality, add_rig, add_scene, add_threads

log = logging.getLogger("veinstereo.render")


def render_command(args: argparse.Namespace) -> int:
    """``vein-factory render``: one Middlebury sample into ``--out``."""
    from render.sample_worker import render_sample

    meta = render_sample(
        args.scene,
        args.rig,
        args.quality,
        args.seed,
        Path(args.out),
        threads=args.threads,
        keep_meshes=args.keep_meshes,
    )
    t = meta["timings_s"]
    log.info("render %.1f s, labels %.2f s, total %.1f s", t["render0"] + t["render1"], t["labels"], t["total"])
    print(args.out)
    return 0


def bench_render_command(args: argparse.Namespace) -> int:
    """``vein-factory bench render``: seconds per pair, spp, PSNR/SSIM against a cached reference, label cost."""
    from render.bench.render import bench_render

    return bench_render(
        args.scene,
        args.rig,
        args.quality,
        seed=args.seed,
        spp=args.spp,
        max_depth=args.max_depth,
        ref_spp=args.ref_spp,
        crop_text=args.crop,
        repeat=args.repeat,
        threads=args.threads,
    )


def register(subparsers: argparse._SubParsersAction, bench_targets: argparse._SubParsersAction) -> None:
    """Register ``render`` and ``bench render``."""
    parser = add_command(
        subparsers,
        "render",
        render_command,
        help="render one stereo sample (images, exact labels, calib, meta) in the Middlebury 2014 layout",
        example="vein-factory render --scene scenes/acrylic.toml --rig paper --seed 7 --quality draft --out runs/s7",
    )
    add_scene(parser)
    add_rig(parser, "paper")
    parser.add_argument("--seed", type=SEED, default=0, help="seed of the phantom, render and sensor noise")
    add_quality(parser, "draft")
    parser.add_argument("--out", required=True, help="output sample folder")
    add_threads(parser)
    parser.add_argument("--keep-meshes", action="store_true", help="also write the phantom's PLY meshes")

    bench = add_command(
        bench_targets,
        "render",
        bench_render_command,
        help="time a stereo pair and score it (PSNR, SSIM) against a cached converged reference crop",
        example="vein-factory bench render --scene scenes/acrylic.toml --rig paper",
    )
    add_scene(bench)
    add_rig(bench, "paper")
    bench.add_argument("--seed", type=SEED, default=0, help="phantom seed")
    add_quality(bench, ["draft"], nargs="+")
    bench.add_argument("--spp", type=int_range(2, 1_048_576), default=None, help="override the presets' spp")
    bench.add_argument("--max-depth", type=int_range(2, 1024), default=None, help="override the presets' max_depth")
    bench.add_argument(
        "--ref-spp",
        type=int_range(2048, 1 << 24),
        default=65536,
        help="samples per pixel of the reference crop, a multiple of 2048 (an even number of 1024-spp passes)",
    )
    bench.add_argument("--crop", default="64x32", help="size of the central reference crop, WxH")
    bench.add_argument("--repeat", action="store_true", help="time a second pair (kernels already compiled)")
    add_threads(bench)
