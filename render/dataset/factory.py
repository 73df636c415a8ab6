"""The dataset factory: many stereo samples from one scene preset, reproducible, resumable, on one core or many.

Layout of a dataset folder::

    DIR/manifest.json            format version, resolved scene/rig/quality, dataset seed, software versions,
                                 the renderer every sample shares (variant, denoiser that ran, versions), and
                                 every sample with its split, seed, status and the sha256 of each file
    DIR/{train,val,test}/NNNNN/  one Middlebury-layout sample each (see :mod:`render.formats`)
    DIR/kitti/...                the KITTI 2015 layout of the same samples, with ``--format kitti``
    DIR/shards/I-of-N.json       progress of each ``--shard I/N`` job (merged into manifest.json when complete)

Sample ``k`` gets the seed ``SeedSequence([dataset_seed, k])`` and the folder ``{split}/{k:05d}``, fixed before
any work starts, so the files of a sample never depend on the worker that rendered it nor on the order in
which samples finish: any subset (a shard, a rerun of one sample) reproduces the same files.

Never losing work: a sample is rendered into ``DIR/.work/NNNNN.TOKEN`` and renamed into place when complete;
the manifest is rewritten atomically after each sample, and a sample counts as done only when its manifest
entry says so with checksums. Running the same command again after a crash or ``kill -9`` verifies the
checksums of finished samples, keeps them and redoes the rest.

A manifest that cannot be read or is gone is rebuilt from the sample folders' own ``checksums.json``
(:mod:`render.dataset.recovery`); the spec, sample plan and seeds are :mod:`render.dataset.spec`'s.

One renderer per folder: the manifest records the Mitsuba variant, the denoiser that ran and the package
versions, and a resume or a worker that would add samples of another record stops with one line
(:mod:`render.dataset.renderer`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import shutil
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from phantom.common.config import DatasetError, check_flags, is_count
from phantom.common.files import atomic_write_json, given_path
from phantom.common.versions import software_versions
from render.dataset import parallel
from render.dataset.job import SampleFn, SampleJob, run_job
from render.dataset.recovery import RECOVERY_FILE, existing_manifests, prepare_root
from render.dataset.renderer import RENDERER_KEY, manifest_renderer, settle_renderer
from render.dataset.spec import (
    DATASET_PACKAGES,
    FORMATS,
    SPLITS,
    DatasetSpec,
    config_identity,
    parse_shard,
    parse_split,
    plan_samples,
    resolve_spec,
    sample_seed,
)
from render.formats.manifest import (
    FORMAT_NAME,
    FORMAT_VERSION,
    config_digest,
    read_manifest,
    verify_entry,
)
from render.provenance import current_renderer

log = logging.getLogger("veinstereo.dataset")


def _shard_manifest_path(root: Path, shard: tuple[int, int]) -> Path:
    return root / "shards" / f"{shard[0]}-of-{shard[1]}.json"


# ---------------------------------------------------------------------------------------------- generation
@dataclass
class GenerateReport:
    """What one ``generate`` call did (for logs and the benchmark; not part of the dataset)."""

    root: Path
    planned: int
    kept: int
    rendered: int
    wall_s: float
    results: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    complete: bool = False
    recovery: dict[str, Any] | None = None  # what was rebuilt from the sample folders (recovery.json)


def _manifest(
    config: dict[str, Any],
    entries: Iterable[dict[str, Any]],
    shard: tuple[int, int] | None,
    renderer: dict[str, Any] | None,
) -> dict:
    return {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "config": config,
        "software": software_versions(DATASET_PACKAGES),
        RENDERER_KEY: renderer,
        "shard": None if shard is None else {"index": shard[0], "count": shard[1]},
        "samples": sorted(entries, key=lambda e: e["index"]),
    }


def generate(
    spec: DatasetSpec,
    out: str | Path,
    *,
    workers: int = 1,
    threads: int | None = None,
    backend: str = "local",
    address: str | None = None,
    shard: tuple[int, int] | None = None,
    overwrite: bool = False,
    progress: bool = True,
    sample_fn: SampleFn | None = None,
) -> GenerateReport:
    """Render (or finish) the dataset ``spec`` into ``out``.

    Args:
        spec: the dataset to make.
        out: the dataset folder; an existing one with the same configuration is resumed.
        workers: local worker processes, each rendering whole samples (``backend="local"``).
        threads: renderer threads per sample; default ``cores // workers`` locally, 1 per Ray task.
        backend: ``"local"`` or ``"ray"`` (an existing cluster; ``address`` to join it).
        shard: ``(i, N)`` renders only the samples whose index is ``i`` modulo ``N``.
        overwrite: replace an existing dataset made with another configuration (True or False only: a truthy
            ``"no"`` would remove the dataset).
        progress: show a tqdm bar (samples done, rate, time left); True or False.
        sample_fn: the per-sample renderer, ``render.sample_worker.render_sample`` unless given (tests inject cheap
            ones); it must be an importable module-level function so worker processes can load it.

    Returns:
        a :class:`GenerateReport`.

    Raises:
        UserError: a bad preset, a config that differs from the existing dataset, a bad backend, a resume or a
            worker that would add samples of another renderer (variant, denoiser, versions) than the dataset's.
        OSError: an unwritable or full output folder (finished samples stay recorded).
    """
    start = time.perf_counter()
    root = given_path(out, "out", "a dataset folder path").absolute()
    if not isinstance(spec, DatasetSpec):
        raise DatasetError(f"spec = {spec!r}: allowed: a render.dataset.spec.DatasetSpec")
    check_flags({"overwrite": overwrite, "progress": progress}, DatasetError)  # overwrite="no" removed the dataset
    if sample_fn is not None and not callable(sample_fn):  # it failed in the first job, after the folder was made
        raise DatasetError(f"sample_fn = {sample_fn!r}: allowed: None (render_sample) or a module-level function")
    _check_counts(workers, threads, shard)
    if shard is not None and shard[0] >= spec.n:  # a job array wider than the dataset: its last jobs are idle
        log.warning("--shard %d/%d holds no sample of the dataset's %d: nothing to render", shard[0], shard[1], spec.n)
    config = resolve_spec(spec)
    threads = _check_backend(backend, workers, threads, address)
    reopened = prepare_root(root, config, spec, overwrite)
    recovery = reopened.recovery
    done = {e["index"]: e for e in reopened.done}
    mine, entries, kept = _plan_entries(root, spec, done, shard)
    manifest_path = root / "manifest.json" if shard is None else _shard_manifest_path(root, shard)

    todo = [entries[e["index"]] for e in mine if entries[e["index"]]["status"] != "done"]
    kept_entries = [entries[e["index"]] for e in mine if entries[e["index"]]["status"] == "done"]
    if todo:  # new samples must share the kept ones' noise rule; a finished folder is only verified
        for entry in kept_entries:
            _check_render_rule(root / entry["path"] / "meta.json", entry["index"])
    denoise = str(config["quality"]["resolved"]["denoise"])
    renderer = settle_renderer(
        root,
        reopened.renderer,
        kept_entries,
        lambda: current_renderer(denoise),
        adds_samples=bool(todo),
        check_here=backend == "local",
    )

    def write_manifest() -> None:
        recorded = entries.values() if shard is None else [entries[e["index"]] for e in mine]
        atomic_write_json(manifest_path, _manifest(config, recorded, shard, renderer))

    reopened.commit()  # what a rebuild from the sample folders writes, once every check has passed
    root.mkdir(parents=True, exist_ok=True)
    write_manifest()
    _clear_unfinished(root, todo)
    jobs = [
        SampleJob(
            root=str(root),
            entry=entry,
            scene=config["scene"]["path"],
            rig=spec.rig,
            quality=spec.quality,
            threads=threads,
            keep_meshes=spec.keep_meshes,
            kitti="kitti" in spec.formats,
            kitti_grey=spec.kitti_grey,
            sample_fn=sample_fn,
            config_sha256=config_digest(config_identity(config)),
            renderer=renderer,
            denoise=denoise,
            dataset_file=str(manifest_path),
        )
        for entry in todo
    ]
    if kept:
        log.info("%s: %d finished samples verified and kept, %d to render", root, kept, len(jobs))
    report = GenerateReport(root=root, planned=len(mine), kept=kept, rendered=0, wall_s=0.0, recovery=recovery)

    def record(result: dict[str, Any]) -> None:
        entry = entries[result["index"]]
        entry.update(status="done", files=result["files"])
        if result["kitti"]:
            entry["kitti"] = result["kitti"]
        write_manifest()
        report.results.append(result)
        report.rendered += 1

    try:
        options = {"backend": backend, "workers": workers, "threads": threads, "address": address}
        _run_with_progress(jobs, record, total=len(mine), kept=kept, progress=progress, options=options)
    finally:
        report.wall_s = time.perf_counter() - start
    if shard is not None:
        report.complete = _merge_shards(root, config)
        return report
    if (root / ".work").is_dir() and not any((root / ".work").iterdir()):
        (root / ".work").rmdir()
    report.complete = all(e["status"] == "done" for e in entries.values())
    return report


def _check_counts(workers: Any, threads: Any, shard: Any) -> None:
    """One line for a worker count, thread count or shard that the command line's types would have refused."""
    if not is_count(workers, 1):
        raise DatasetError(f"workers = {workers!r}: allowed: an integer >= 1")
    if threads is not None and not is_count(threads, 1):
        raise DatasetError(f"threads = {threads!r}: allowed: None (the backend's default) or an integer >= 1")
    if shard is not None and not (
        isinstance(shard, tuple)
        and len(shard) == 2
        and is_count(shard[1], 1)
        and is_count(shard[0], 0)
        and shard[0] < shard[1]
    ):
        raise DatasetError(f"shard = {shard!r}: allowed: None or (i, n) with integers 0 <= i < n (see parse_shard)")


def _check_backend(backend: str, workers: int, threads: int | None, address: str | None = None) -> int:
    """The renderer threads per sample (``threads`` or the backend's default); a bad backend, or an option of the
    other backend (which would be ignored), is one line."""
    if backend not in parallel.BACKENDS:
        raise parallel.BackendError(f"--backend {backend!r} is not known; allowed: {', '.join(parallel.BACKENDS)}")
    if backend == "local" and address is not None:
        raise parallel.BackendError(f"--address {address!r} joins a Ray cluster, which only --backend ray uses; add it")
    if backend == "ray" and workers != 1:
        raise parallel.BackendError(
            f"--workers {workers} sets local worker processes; with --backend ray each sample is a Ray task, and "
            "--threads sets the CPUs each task reserves"
        )
    if threads is None:
        threads = parallel.threads_per_worker(workers) if backend == "local" else 1
    if backend == "local" and workers * threads > parallel.available_cores():
        log.warning(
            "%d workers x %d threads oversubscribe the %d cores here", workers, threads, parallel.available_cores()
        )
    if backend == "ray":
        parallel.import_ray()
    return threads


def _plan_entries(
    root: Path, spec: DatasetSpec, done: dict[int, dict[str, Any]], shard: tuple[int, int] | None
) -> tuple[list[dict[str, Any]], dict[int, dict[str, Any]], int]:
    """This job's planned samples, every sample's entry (finished ones verified and kept) and the kept count."""
    planned = plan_samples(spec)
    mine = [e for e in planned if shard is None or e["index"] % shard[1] == shard[0]]
    entries = {e["index"]: dict(e) for e in planned}
    kept = 0
    for entry in mine:
        old = done.get(entry["index"])
        if old is None:
            continue
        problem = verify_entry(root, old)
        if problem is None:
            entries[entry["index"]] = old
            kept += 1
        else:
            log.warning("%s; rendering sample %d again", problem, entry["index"])
    for index, old in done.items():  # other shards' finished samples: recorded, verified by their own jobs
        if shard is not None and index % shard[1] != shard[0]:
            entries[index] = old
    return mine, entries, kept


def _check_render_rule(meta_path: Path, index: int) -> None:
    """Stop (:class:`DatasetError`) when a kept sample was rendered by another pass and seed rule.

    The same seed gives other noise draws under another rule (renders before passes of
    :data:`render.sample_worker.PASS_SPP` samples recorded ``render.render_seeds``), so finishing such a folder would
    mix two draws in one dataset. A ``meta.json`` without a ``render`` record (not Mitsuba's) is not checked.
    """
    from render.sample_worker import pass_record

    meta = json.loads(meta_path.read_text())
    record = meta.get("render")
    if not isinstance(record, dict):
        return
    there = record.get("render_passes")
    now = pass_record(int(meta["quality"]["spp"]) // 2)
    if there == now:
        return
    if there is None:
        what = "one render call per half view, recorded as render.render_seeds, before renders in passes"
    else:
        what = f"render.render_passes: {there!r} there, {now!r} now"
    raise DatasetError(
        f"{meta_path}: sample {index} was rendered with another pass and seed rule ({what}): the same seed "
        "gives other noise now, so resuming would mix two draws; finish this folder with the veinstereo that "
        "began it, use another --out, or --overwrite to render it again"
    )


def _clear_unfinished(root: Path, todo: Iterable[dict[str, Any]]) -> None:
    """Remove what a killed run left of each sample to render: its work folders and its unfinished folder."""
    for entry in todo:
        for stale in (root / ".work").glob(f"{entry['index']:05d}.*"):
            shutil.rmtree(stale, ignore_errors=True)
        if (root / entry["path"]).exists():
            shutil.rmtree(root / entry["path"])


def _run_with_progress(
    jobs: list[SampleJob],
    record: Callable[[dict[str, Any]], None],
    *,
    total: int,
    kept: int,
    progress: bool,
    options: dict[str, Any],
) -> None:
    """Run the jobs (``options``: backend, workers, threads, address of ``parallel.run_jobs``); ``record`` each."""
    from tqdm import tqdm
    from tqdm.contrib.logging import logging_redirect_tqdm

    bar = tqdm(total=total, initial=kept, unit="pair", desc="dataset", disable=not progress, smoothing=0.1)
    redirect = logging_redirect_tqdm() if progress else contextlib.nullcontext()
    with redirect:
        try:
            for result in parallel.run_jobs(run_job, jobs, **options):
                record(result)
                bar.update(1)
        finally:
            bar.close()


def _merge_shards(root: Path, config: dict[str, Any]) -> bool:
    """Write manifest.json once the shard manifests together hold every sample as done (of one renderer)."""
    done: dict[int, dict[str, Any]] = {}
    renderers = []
    for path in existing_manifests(root):
        data = read_manifest(path)
        renderers.append((path, data.get(RENDERER_KEY)))
        for entry in data["samples"]:
            if entry.get("status") == "done":
                done.setdefault(entry["index"], entry)
    if len(done) < config["n"]:
        log.info("%s: %d of %d samples done over all shards", root, len(done), config["n"])
        return False
    recorded = manifest_renderer(renderers)  # shards begun at once each recorded their own: they must agree
    renderer = None if recorded is None else recorded[1]
    atomic_write_json(root / "manifest.json", _manifest(config, done.values(), None, renderer))
    log.info("%s: every shard is done; manifest.json written", root)
    return True


__all__ = [
    "FORMATS",
    "RECOVERY_FILE",
    "SPLITS",
    "DatasetError",
    "DatasetSpec",
    "GenerateReport",
    "generate",
    "parse_shard",
    "parse_split",
    "plan_samples",
    "resolve_spec",
    "sample_seed",
]
