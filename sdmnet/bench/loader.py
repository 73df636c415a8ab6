"""``sdmnet bench-loader``: peak memory of the training loaders against the number of pairs, and training speed.

Generated pairs (a smooth random texture, shifted by a few px, one 8-bit grey PNG per view, KITTI's 1242 x 375
by default) are written once into a folder, checked when kept and costed before they exist
(:mod:`sdmnet.bench.loader_pairs`); every figure is then measured in a fresh subprocess
(``python -m sdmnet.bench.loader --worker ...``), so its peak resident memory belongs to that measurement alone:
``ru_maxrss`` of the process (``RUSAGE_SELF``) and of its largest worker (``RUSAGE_CHILDREN``, once the workers
have exited), beside the process's resident memory after the imports (torch alone), so the loader's own share
reads as the difference. The loaders' batches are the same (``sdmnet.data.loader``), so the figures compare the
memory and time of the same work.

- memory: ``find_pairs`` plus ``--batches`` batches of the run's crop, for every loader and pair count;
- speed: ``--iterations`` training iterations of the preset (perceptual term on a seeded random VGG16, the
  same cost as ImageNet weights), one untimed warm-up iteration first; the rounds alternate between the two
  loaders, so a machine whose load drifts slows both alike; the median seconds per iteration is reported,
  and the set-up time (the in-memory loader decodes every pair there) separately.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from phantom.common.config import UserError
from sdmnet.bench.loader_pairs import check_loader_resources, damaged, write_pairs

EXIT_BAD_PAIRS = 3  # a worker's exit status where its pairs do not read (the readers' FormatError, ReaderError)
RESULT_KEYS = ("memory", "speed")  # the figures :func:`bench_loaders` returns (the JSON of --json)


def rss_mib() -> float:
    """This process's resident memory now, MiB (``/proc/self/statm``)."""
    import os

    pages = int(Path("/proc/self/statm").read_text().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def memory_worker(data: str, loader: str, workers: int, batches: int, crop: tuple[int, int]) -> dict[str, Any]:
    """Peak memory of one loader over ``batches`` batches of ``crop`` (run in a fresh process)."""
    import resource

    import torch  # noqa: F401  (imported before the baseline: it is in every training process)

    from sdmnet.data.loader import BatchPlan, StreamingPairs
    from sdmnet.data.memory import StereoPairs
    from sdmnet.data.pairs import find_pairs

    baseline = rss_mib()
    start = time.perf_counter()
    refs = find_pairs(data, skip_hint=False).pairs
    source = StereoPairs(refs) if loader == "memory" else StreamingPairs(refs, workers=workers)
    setup_s = time.perf_counter() - start
    plan = BatchPlan(seed=0, batch_size=1, crop=crop)
    start = time.perf_counter()
    for batch in source.batches(0, batches, plan):
        assert batch["left"].shape[-2:] == crop
    loop_s = time.perf_counter() - start
    del source
    return {
        "pairs": len(refs),
        "baseline_mib": baseline,
        "peak_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "worker_peak_mib": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024,
        "setup_s": setup_s,
        "batches_per_s": batches / loop_s,
    }


def speed_worker(data: str, loader: str, workers: int, preset: str, iterations: int, out: str) -> dict[str, Any]:
    """Seconds per training iteration of the preset with one loader (run in a fresh process)."""
    import logging

    from sdmnet.config import load_run_config, with_overrides
    from sdmnet.training.train import Trainer

    logging.disable(logging.WARNING)
    cfg = load_run_config(preset)
    cfg = with_overrides(
        cfg, loss={"perceptual": "random"}, train={"iterations": iterations + 1, "val_every": 0, "val_fraction": 0.0}
    )
    start = time.perf_counter()
    trainer = Trainer(cfg, data, out, progress=False, loader=loader, workers=workers)
    setup_s = time.perf_counter() - start
    trainer.train(stop_at=1)  # warm-up: oneDNN builds its kernels on the first call
    start = time.perf_counter()
    trainer.train()
    return {"setup_s": setup_s, "s_per_iteration": (time.perf_counter() - start) / iterations}


def run_worker(kind: str, **kwargs: Any) -> dict[str, Any]:
    """Run one measurement in a fresh interpreter and return its figures.

    Raises:
        DamagedPairsError: the worker could not read its pairs (its one line, :data:`EXIT_BAD_PAIRS`).
        RuntimeError: any other failure, with the worker's last line of stderr.
    """
    cmd = [sys.executable, "-m", "sdmnet.bench.loader", "--worker", json.dumps({"kind": kind, **kwargs})]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    last = (done.stderr.strip().splitlines() or ["no output"])[-1]
    if done.returncode == EXIT_BAD_PAIRS:  # the pairs on disk, not the code: no traceback, and no --skip-bad here
        raise damaged(Path(kwargs["data"]), last.split("; --skip-bad")[0])
    if done.returncode != 0:
        raise RuntimeError(f"bench worker failed: {last}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def check_loader_bench(height: int, width: int, crop: tuple[int, int], preset: str) -> None:
    """Refuse, before anything is generated or measured, a crop larger than the pairs or a preset that cannot load
    or cannot train on them.

    The speed workers load the preset only after the memory measurement, minutes in; a bad one is one line here.
    They train at the preset's own crop, reduced to the pairs' size as ``sdmnet train`` does, so a preset whose
    region margin (min_disp + max_disp) is as wide as that crop has nothing left to train on.

    Raises:
        UserError: one line naming the option and what is allowed.
    """
    from sdmnet.config import load_run_config

    if crop[0] > height or crop[1] > width:
        raise UserError(
            f"--crop {crop[0]} {crop[1]}: larger than the generated pairs ({height} x {width} px); allowed: a crop "
            "height <= --height and width <= --width"
        )
    cfg = load_run_config(preset)
    trained = min(cfg.train.crop_width, width)
    if cfg.loss.region and cfg.model.margin_px >= trained:
        raise UserError(
            f"--preset {preset}: its training crop on the generated pairs is {trained} px wide, which leaves nothing "
            f"after its region margin of {cfg.model.margin_px} px (min_disp + max_disp); allowed: --width > "
            f"{cfg.model.margin_px} with a preset crop as wide, or a preset with a smaller window (e.g. cpu)"
        )


def bench_loaders(
    folder: Path | None,
    pair_counts: list[int],
    *,
    height: int,
    width: int,
    crop: tuple[int, int],
    workers: int,
    batches: int,
    preset: str,
    iterations: int,
    rounds: int,
) -> dict[str, Any]:
    """Every figure of the module docstring; prints them as it goes.

    ``folder`` receives the generated pairs (None: a new temporary folder, made once the arguments are checked).

    Raises:
        UserError: a crop larger than the generated pairs, or a bad preset (:func:`check_loader_bench`); more pairs
            than memory or disk can hold (:func:`check_loader_resources`).
        DamagedPairsError: pairs kept in ``folder`` by an earlier run that no longer read (:func:`write_pairs`).
    """
    check_loader_bench(height, width, crop, preset)
    check_loader_resources(folder, pair_counts, height, width)
    folder = Path(tempfile.mkdtemp(prefix="sdmnet-bench-loader-")) if folder is None else folder
    results: dict[str, Any] = {"memory": [], "speed": {}}
    print(f"pairs of {width} x {height} px (8-bit grey PNG), crop {crop[1]} x {crop[0]}, {workers} workers")
    print(
        f"{'loader':<10}{'pairs':>7}{'after imports MiB':>19}{'peak MiB':>10}{'worker peak MiB':>17}"
        f"{'setup s':>9}{'batches/s':>11}"
    )
    for count in pair_counts:
        data = write_pairs(folder / f"pairs{count}", count, height, width)
        for loader in ("stream", "memory"):
            fig = run_worker("memory", data=str(data), loader=loader, workers=workers, batches=batches, crop=crop)
            results["memory"].append({"loader": loader, **fig})
            print(
                f"{loader:<10}{fig['pairs']:>7}{fig['baseline_mib']:>19.0f}{fig['peak_mib']:>10.0f}"
                f"{fig['worker_peak_mib']:>17.0f}{fig['setup_s']:>9.2f}{fig['batches_per_s']:>11.1f}"
            )
    data = folder / f"pairs{pair_counts[0]}"
    times: dict[str, list[float]] = {"memory": [], "stream": []}
    setups: dict[str, list[float]] = {"memory": [], "stream": []}
    for k in range(rounds):
        for loader in ("memory", "stream") if k % 2 == 0 else ("stream", "memory"):
            with tempfile.TemporaryDirectory() as run:
                fig = run_worker(
                    "speed",
                    data=str(data),
                    loader=loader,
                    workers=workers,
                    preset=preset,
                    iterations=iterations,
                    out=str(Path(run) / "run"),
                )
            times[loader].append(fig["s_per_iteration"])
            setups[loader].append(fig["setup_s"])
    for loader in ("memory", "stream"):
        results["speed"][loader] = {
            "s_per_iteration": statistics.median(times[loader]),
            "setup_s": statistics.median(setups[loader]),
            "all_s_per_iteration": times[loader],
        }
    ratio = results["speed"]["memory"]["s_per_iteration"] / results["speed"]["stream"]["s_per_iteration"]
    results["speed"]["stream_speed_vs_memory"] = ratio
    print(
        f"\ntraining, preset '{preset}', {pair_counts[0]} pairs, {iterations} iterations x {rounds} rounds "
        "(median s per iteration; set-up: finding and, in memory, decoding the pairs)"
    )
    for loader in ("memory", "stream"):
        s = results["speed"][loader]
        print(f"{loader:<10}{s['s_per_iteration']:>8.3f} s/iteration   set-up {s['setup_s']:.2f} s")
    print(f"streaming loader speed / in-memory loader speed: {ratio:.3f}")
    return results


def _main(argv: list[str]) -> int:
    """The worker's entry: ``--worker JSON``, one measurement's job; prints its figures as one JSON line."""
    if len(argv) != 2 or argv[0] != "--worker":
        print(
            "usage: python -m sdmnet.bench.loader --worker JOB_JSON (one sdmnet bench-loader measurement)",
            file=sys.stderr,
        )
        return 2
    try:
        job = json.loads(argv[1])
    except json.JSONDecodeError as exc:
        print(f"sdmnet.bench.loader: the worker job is not JSON ({exc.msg}): {argv[1]!r}", file=sys.stderr)
        return 2
    if not isinstance(job, dict) or job.get("kind") not in ("memory", "speed"):
        print(
            f"sdmnet.bench.loader: the worker job needs a 'kind' of 'memory' or 'speed': {argv[1]!r}", file=sys.stderr
        )
        return 2
    from render.formats.images import FormatError
    from sdmnet.data.readers import ReaderError

    kind = job.pop("kind")
    try:
        if kind == "memory":
            job["crop"] = tuple(job["crop"])
            print(json.dumps(memory_worker(**job)))
        else:
            print(json.dumps(speed_worker(**job)))
    except (FormatError, ReaderError) as exc:  # a pair that does not read: one line for the parent (run_worker)
        print(" ".join(str(exc).split()), file=sys.stderr)
        return EXIT_BAD_PAIRS
    return 0


if __name__ == "__main__":
    raise SystemExit(_main(sys.argv[1:]))
