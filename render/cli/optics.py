"""The ``vein-factory bench optics`` command: its arguments, and the library calls of :mod:`render.optics.bench`."""

from __future__ import annotations

import argparse
from pathlib import Path


def bench_optics_command(args: argparse.Namespace) -> int:
    """``vein-factory bench optics``: the table of every case, the plate's blur, a JSON file and a figure."""
    from render.optics.bench import default_plate_roughness, parse_size, run_optics_bench
    from render.optics.report import header_lines, mc_lines, plate_lines, write_report
    from render.variant import set_variant

    if not args.no_cache:
        check_cache_dir(args.cache_dir)
    choice = set_variant()
    if args.threads is not None:
        import drjit as dr

        dr.set_thread_count(args.threads)
    size = parse_size(args.size)
    ref_spp = args.ref_spp if args.ref_spp is not None else (2048 if size is not None else 4096)
    for line in header_lines(args.rig, size, choice.variant, ref_spp, args.ref_rows, args.render_seeds):
        print(line)
    roughness = args.plate_roughness
    if roughness is None:
        roughness = default_plate_roughness(args.scene)
    results = run_optics_bench(
        args.scene,
        args.rig,
        args.quality,
        depths=args.depths,
        plate_depths=args.plate_depths,
        roughness=roughness,
        size=size,
        ref_spp=ref_spp,
        ref_rows=args.ref_rows,
        seed=args.seed,
        cache_dir=None if args.no_cache else Path(args.cache_dir),
        all_plates=args.all_plates,
        views_dir=Path(args.out) / "views",
        render_seeds=args.render_seeds,
    )
    if args.mc_photons > 0:
        for line in mc_lines(results, args.mc_photons):
            print(line)
    for line in plate_lines(results, args.plate_depths):
        print(line)
    json_path, png_path = write_report(results, Path(args.out), args.rig, args.size, variant=choice.variant)
    print(f"  written: {json_path}, {png_path}")
    return 0


def check_cache_dir(path: str) -> None:
    """Refuse, before anything renders, a ``--cache-dir`` the references cannot be written to.

    The references are written there only once rendered, minutes in; an empty path would put them in the working
    folder, and a file in the way failed as ``file.txt: File exists``, without naming the option.

    Raises:
        OutputPathError: one line naming ``--cache-dir``, the path and what is allowed.
    """
    from phantom.common.files import OutputPathError, check_output_path, empty_path_text

    if path == "":
        raise OutputPathError(empty_path_text("--cache-dir", "a folder path, or --no-cache"))
    check_output_path(path, "--cache-dir", kind="folder")


def register(bench_targets: argparse._SubParsersAction) -> None:
    """Register ``bench optics``."""
    from phantom.common.cli import SEED, add_command, int_range
    from render.cli.options import add_quality, add_rig, add_scene, add_threads

    bench = add_command(
        bench_targets,
        "optics",
        bench_optics_command,
        help="one vessel's contrast, width and edge rise per depth, each quality preset against a converged reference",
        example="vein-factory bench optics --scene hand acrylic --rig cpu --quality draft final --out runs/optics",
    )
    add_scene(bench, ["hand", "acrylic"], nargs="+")
    add_rig(bench, "cpu")
    add_quality(bench, ["draft", "final"], nargs="*")
    bench.add_argument(
        "--depths", nargs="+", type=float, default=[0.5, 1.0, 2.0, 3.0], help="hand: vessel top under the skin, mm"
    )
    bench.add_argument(
        "--plate-depths", nargs="+", type=float, default=[1.0, 3.0], help="acrylic: tube top behind the plate, mm"
    )
    bench.add_argument(
        "--plate-roughness",
        nargs="+",
        type=float,
        default=None,
        help="acrylic: GGX alpha of the plate's faces (default: 0, the scene's slab_roughness and the two ends of "
        "its slab_roughness_range)",
    )
    bench.add_argument("--mc-photons", type=int_range(0), default=0, help="also run the photon Monte Carlo (0 = off)")
    bench.add_argument("--all-plates", action="store_true", help="run the presets at every plate roughness")
    bench.add_argument("--size", default="full", help="full (the rig), tiny (a 64x8 strip on the vessel) or WxH")
    bench.add_argument(
        "--ref-spp", type=int_range(1), default=None, help="reference samples per pixel (default 4096; tiny 2048)"
    )
    bench.add_argument(
        "--ref-rows",
        type=int_range(0),
        default=0,
        help="central rows of the reference crop, on which the presets are measured too (0: every row of the view)",
    )
    bench.add_argument("--seed", type=SEED, default=0, help="render seed")
    bench.add_argument(
        "--render-seeds",
        type=int_range(1, 64),
        default=1,
        help="pairs per preset (seeds SEED ..), measured on their mean views: a bias below one render's noise",
    )
    bench.add_argument("--out", default="runs/optics", help="folder for optics_bench.json and optics_bench.png")
    bench.add_argument("--cache-dir", default=str(Path.home() / ".cache" / "veinstereo"), help="reference cache")
    bench.add_argument("--no-cache", action="store_true", help="render the references again, write no cache")
    add_threads(bench)
