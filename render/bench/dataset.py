"""``vein-factory bench dataset``: pairs per minute with 1 and 2 workers, the factory's overhead, peak memory.

The same pairs are rendered three ways side by side in one run: a bare :func:`render.sample_worker.render_sample` loop,
the factory with ``--workers 1`` (in this process) and with ``--workers 2`` (spawned processes).
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

from render.dataset.factory import GenerateReport, generate
from render.dataset.parallel import available_cores
from render.dataset.spec import DatasetSpec, resolve_spec, sample_seed
from render.sample_worker import render_sample


def bench_dataset(scene: str, rig: str, quality: str, *, pairs: int = 4, seed: int = 1) -> int:
    """Render ``pairs`` pairs bare, with 1 and with 2 workers, and print the figures; returns 0.

    Args:
        scene, rig, quality: the presets.
        pairs: pairs per measurement.
        seed: dataset seed of the measured pairs.
    """
    cores = available_cores()
    spec = DatasetSpec(scene=scene, rig=rig, quality=quality, n=pairs, split=(pairs, 0, 0), seed=seed)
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
    print_figures(Path(scene).name, spec, cores, bare_s, one, two)
    return 0


def print_figures(
    scene_name: str, spec: DatasetSpec, cores: int, bare_s: float, one: GenerateReport, two: GenerateReport
) -> None:
    """Print the benchmark's lines from the bare loop's seconds and the two factory runs' reports."""
    pairs = spec.n
    render_one = sum(r["render_s"] for r in one.results)
    peak_two: dict[int, float] = {}
    for r in two.results:
        peak_two[r["pid"]] = max(peak_two.get(r["pid"], 0.0), r["maxrss_mib"])
    # what the two workers spent outside their jobs: process start-up (imports, variant, kernels) and waiting
    idle_two = 2 * two.wall_s - sum(r["job_s"] for r in two.results)
    lines = [
        f"bench dataset: scene {scene_name}, rig {spec.rig}, quality {spec.quality}, {pairs} pairs, {cores} cores",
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
