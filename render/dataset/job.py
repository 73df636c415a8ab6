"""One job of the dataset factory: render one sample into a temporary folder, checksum it, rename it into place.

A :class:`SampleJob` is picklable, so the same :func:`run_job` runs in this process, in spawned local workers
or as a Ray task (:mod:`render.dataset.parallel`). Nothing of a sample is visible at its final path until it is
complete. A job carries its dataset's renderer record: a worker whose install would render with another one stops
before it writes anything, and a sample whose ``meta.json`` records another one is not put in place
(:mod:`render.dataset.renderer`).
"""

from __future__ import annotations

import contextlib
import errno
import os
import resource
import secrets
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from render.dataset import kitti_export as kitti
from render.dataset.renderer import check_rendered, check_worker
from render.formats.manifest import checksum_tree, sha256_file, write_sample_checksums

SampleFn = Callable[..., dict]


def peak_memory_mib() -> float:
    """Peak resident memory of this process in MiB.

    Linux's ``VmHWM`` of the process's own address space; ``ru_maxrss`` is not used where ``VmHWM`` exists
    because it survives ``exec``, so a spawned worker would report the RSS its parent had when it forked.
    """
    with contextlib.suppress(OSError):  # no /proc (not Linux): fall back to ru_maxrss below
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


@dataclass(frozen=True)
class SampleJob:
    """Everything a worker needs to render one sample into place (picklable)."""

    root: str
    entry: dict[str, Any]
    scene: str
    rig: str
    quality: str
    threads: int
    keep_meshes: bool
    kitti: bool
    kitti_grey: bool
    sample_fn: SampleFn | None = None
    config_sha256: str = ""  # render.formats.config_digest of the dataset, recorded in the sample's checksums.json
    renderer: dict[str, Any] | None = None  # the dataset's renderer record (None: not checked)
    denoise: str = "none"  # the quality preset's requested denoiser (what runs may be its fallback)
    dataset_file: str = ""  # the manifest that holds the renderer record, named in a refusal


def _default_sample_fn() -> SampleFn:
    from render.sample_worker import render_sample

    return render_sample


def _rename_into_place(tmp: Path, final: Path) -> None:
    """Rename a finished sample folder onto its place, replacing an unfinished one left there."""
    for attempt in range(3):
        if final.exists():
            shutil.rmtree(final, ignore_errors=True)
        try:
            os.rename(tmp, final)
            return
        except OSError as exc:  # another process put a folder there in between: replace it again
            if attempt == 2 or exc.errno not in (errno.ENOTEMPTY, errno.EEXIST):
                raise


def export_kitti(root: Path, entry: dict[str, Any], grey: bool) -> dict[str, str]:
    """Write the KITTI copy of a finished sample; its files' sha256 keyed by path relative to ``root``."""
    written = kitti.export_sample(
        root / entry["path"], root / "kitti" / entry["split"], entry["split_index"], grey=grey
    )
    return {p.relative_to(root).as_posix(): sha256_file(p) for p in written}


def run_job(job: SampleJob) -> dict[str, Any]:
    """Render one sample into a temporary folder, checksum it, rename it into place and export it.

    Returns:
        the sample's files and KITTI files with their sha256, the render and job times in s, and this
        process's peak resident memory in MiB and its pid.

    Raises:
        RendererMismatchError: this worker would render, or rendered, with another renderer than the dataset's
            (nothing of the sample is kept).
    """
    start = time.perf_counter()
    root = Path(job.root)
    entry = job.entry
    check_worker(job.renderer, job.denoise, job.dataset_file, entry["index"])  # before anything is written
    sample_fn = job.sample_fn or _default_sample_fn()
    work = root / ".work"
    work.mkdir(parents=True, exist_ok=True)
    tmp = work / f"{entry['index']:05d}.{secrets.token_hex(4)}"
    try:
        t0 = time.perf_counter()
        meta = sample_fn(
            job.scene, job.rig, job.quality, entry["seed"], tmp, threads=job.threads, keep_meshes=job.keep_meshes
        )
        render_s = time.perf_counter() - t0
        check_rendered(job.renderer, meta, job.dataset_file, entry["index"])  # tmp is removed below
        files = checksum_tree(tmp)
        write_sample_checksums(tmp, entry, files, job.config_sha256)  # the last file: the sample is complete
        final = root / entry["path"]
        final.parent.mkdir(parents=True, exist_ok=True)
        _rename_into_place(tmp, final)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    kitti_files = export_kitti(root, entry, job.kitti_grey) if job.kitti else {}
    maxrss = peak_memory_mib()
    return {
        "index": entry["index"],
        "files": files,
        "kitti": kitti_files,
        "render_s": render_s,
        "job_s": time.perf_counter() - start,
        "maxrss_mib": maxrss,
        "pid": os.getpid(),
    }
