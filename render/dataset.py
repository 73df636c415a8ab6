"""The dataset factory: many stereo samples from one scene preset, reproducible, resumable, on one core or many.

Layout of a dataset folder::

    DIR/manifest.json            format version, resolved scene/rig/quality, dataset seed, software versions,
                                 and every sample with its split, seed, status and the sha256 of each file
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

A manifest that cannot be read (cut short, garbage) or is gone is rebuilt from the sample folders: each one
carries its own ``checksums.json`` (its index, seed, the digest of the dataset configuration and the sha256 of
its files). Samples that verify against it are kept, the others are rendered again; the unreadable manifest is
kept as ``manifest.json.damaged`` and ``DIR/recovery.json`` says what was rebuilt.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import shutil
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from phantom.common.config import (
    DatasetError,
    first_difference,
    load_toml,
    param,
    resolve_preset,
    to_dict,
    validate,
)
from phantom.common.files import atomic_write_json
from phantom.common.versions import software_versions
from render import parallel
from render.dataset_job import SampleFn, SampleJob, export_kitti, run_job
from render.formats.manifest import (
    FORMAT_NAME,
    FORMAT_VERSION,
    ManifestUnreadableError,
    config_digest,
    read_manifest,
    read_sample_checksums,
    verify_entry,
    verify_files,
)

log = logging.getLogger("veinstereo.dataset")

SPLITS = ("train", "val", "test")
RECOVERY_FILE = "recovery.json"
DAMAGED_SUFFIX = ".damaged"
# What a dataset folder may hold besides its manifest (a folder holding only these can be recovered).
DATASET_ENTRIES = (*SPLITS, ".work", "kitti", "shards", RECOVERY_FILE, "manifest.json" + DAMAGED_SUFFIX)
FORMATS = ("middlebury", "kitti")
# The packages whose versions shape a dataset's files (read without importing them).
DATASET_PACKAGES = ("veinstereo", "mitsuba", "drjit", "numpy", "trimesh", "opencv-python-headless")


@dataclass(frozen=True)
class DatasetSpec:
    """What a dataset is made of; two runs with equal specs make byte-identical labels."""

    scene: str = param("acrylic", help="scene preset: a TOML file or a name in scenes/")
    rig: str = param("paper", help="rig preset in scenes/rigs.toml (or a TOML file)")
    quality: str = param("final", help="render quality preset in scenes/quality.toml")
    n: int = param(48, ge=1, le=10_000_000, help="number of stereo pairs")
    split: tuple[int, int, int] = param((40, 4, 4), ge=0, help="train/val/test counts, summing to n")
    seed: int = param(1, ge=0, help="dataset seed; sample k is seeded with SeedSequence([seed, k])")
    formats: tuple[str, ...] = param(("middlebury",), choices=None, help="middlebury, plus kitti if asked")
    kitti_grey: bool = param(False, help="KITTI export as grey image_0/image_1 instead of image_2/image_3")
    keep_meshes: bool = param(False, help="also write each sample's PLY meshes")

    def __post_init__(self) -> None:
        validate(self)
        if sum(self.split) != self.n:
            raise DatasetError(
                f"--split {'/'.join(map(str, self.split))} adds up to {sum(self.split)}, but --n is {self.n}"
            )
        for name in self.formats:
            if name not in FORMATS:
                raise DatasetError(f"--format {name!r} is not known; allowed: {', '.join(FORMATS)}")


def parse_split(text: str) -> tuple[int, int, int]:
    """``"40/4/4"`` as ``(40, 4, 4)``; anything else is a one-line :class:`DatasetError`."""
    parts = text.split("/")
    try:
        values = tuple(int(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 3 or min(values) < 0:
        raise DatasetError(f"--split {text!r} must be three counts TRAIN/VAL/TEST, e.g. 40/4/4")
    return values  # type: ignore[return-value]


def parse_shard(text: str | None) -> tuple[int, int] | None:
    """``"i/N"`` (0 <= i < N) as ``(i, N)``: this job renders the samples whose index is ``i`` modulo ``N``."""
    if text is None:
        return None
    try:
        i, n = (int(p) for p in text.split("/"))
    except ValueError:
        raise DatasetError(f"--shard {text!r} must be I/N with 0 <= I < N, e.g. 0/4") from None
    if not 0 <= i < n:
        raise DatasetError(f"--shard {text!r} is out of range; allowed: I/N with 0 <= I < N")
    return i, n


def sample_seed(dataset_seed: int, index: int) -> int:
    """The seed of sample ``index``: the first 32-bit word of ``SeedSequence([dataset_seed, index])``."""
    return int(np.random.SeedSequence([dataset_seed, index]).generate_state(1, dtype=np.uint32)[0])


def plan_samples(spec: DatasetSpec) -> list[dict[str, Any]]:
    """Every sample's index, split, index inside its split, folder (relative to the dataset) and seed."""
    digits = max(5, len(str(spec.n - 1)))
    entries = []
    index = 0
    for split, count in zip(SPLITS, spec.split, strict=True):
        for local in range(count):
            entries.append(
                {
                    "index": index,
                    "split": split,
                    "split_index": local,
                    "path": f"{split}/{index:0{digits}d}",
                    "seed": sample_seed(spec.seed, index),
                    "status": "pending",
                }
            )
            index += 1
    return entries


# ------------------------------------------------------------------------------------------ configuration
def _resolve_quality(name: str) -> dict[str, Any]:
    from render.quality import load_quality

    return to_dict(load_quality(name))


def resolve_spec(spec: DatasetSpec) -> dict[str, Any]:
    """The dataset's resolved configuration as written into the manifest (raises on a bad preset)."""
    from render.rig import load_rig

    scene_path = resolve_preset(spec.scene).resolve()
    rig = load_rig(spec.rig)
    return {
        "scene": {"path": str(scene_path), "resolved": load_toml(scene_path)},
        "rig": {"name": spec.rig, "resolved": to_dict(rig)},
        "quality": {"name": spec.quality, "resolved": _resolve_quality(spec.quality)},
        "n": spec.n,
        "split": dict(zip(SPLITS, spec.split, strict=True)),
        "seed": spec.seed,
        "formats": list(spec.formats),
        "kitti_grey": spec.kitti_grey,
        "keep_meshes": spec.keep_meshes,
    }


def _config_identity(config: dict[str, Any]) -> dict[str, Any]:
    """The parts of the config that decide the files (the scene's content, not where the file lies)."""
    ident = dict(config)
    ident["scene"] = config["scene"]["resolved"]
    return ident


def _there_now(diff: tuple[str, Any, Any]) -> str:
    key, old, new = diff
    return f"{key}: {old!r} there, {new!r} now"


def _shard_manifest_path(root: Path, shard: tuple[int, int]) -> Path:
    return root / "shards" / f"{shard[0]}-of-{shard[1]}.json"


def _existing_manifests(root: Path) -> list[Path]:
    paths = [root / "manifest.json"] if (root / "manifest.json").exists() else []
    return paths + sorted((root / "shards").glob("*-of-*.json"))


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


def _prepare_root(
    root: Path, config: dict[str, Any], spec: DatasetSpec, overwrite: bool
) -> tuple[list[dict[str, Any]], dict[str, Any] | None]:
    """Check an existing dataset folder against ``config``.

    Returns:
        its done entries (not yet verified), and what was recovered (None when the manifests were readable).
    """
    manifests = _existing_manifests(root) if root.exists() else []
    if root.exists() and not root.is_dir():
        raise DatasetError(f"{root}: exists and is not a folder")
    if not manifests:
        if root.exists() and any(root.iterdir()):
            if not overwrite and _looks_like_dataset(root):
                return _recover(root, config, spec, [], f"{root / 'manifest.json'} is missing")
            if not overwrite or not _looks_like_dataset(root):
                raise DatasetError(f"{root}: folder is not empty and holds no manifest.json; choose a new --out")
        else:
            return [], None
    if overwrite:
        for name in ("manifest.json", *DATASET_ENTRIES):
            target = root / name
            if target.is_dir():
                shutil.rmtree(target)
            elif target.exists():
                target.unlink()
        log.info("%s: --overwrite: removed the previous dataset", root)
        return [], None
    done: dict[int, dict[str, Any]] = {}
    unreadable: list[tuple[Path, str]] = []
    for path in manifests:
        try:
            data = read_manifest(path)
        except ManifestUnreadableError as exc:
            unreadable.append((path, str(exc)))
            continue
        diff = first_difference(_config_identity(data["config"]), _config_identity(config))
        if diff:
            raise DatasetError(
                f"{path}: this folder holds a dataset made with another configuration ({_there_now(diff)}); "
                "use another --out, or --overwrite to replace it"
            )
        changed = first_difference(data.get("software", {}), software_versions(DATASET_PACKAGES))
        if changed:
            log.warning(
                "%s: software changed since these samples were made (%s); new ones may differ",
                path,
                _there_now(changed),
            )
        for entry in data["samples"]:
            if entry.get("status") == "done":
                done.setdefault(entry["index"], entry)
    if unreadable:
        reason = "; ".join(why for _, why in unreadable)
        if not _looks_like_dataset(root):
            raise DatasetError(
                f"{reason}, and no sample folder carries a checksums.json to rebuild it from; use another --out, "
                "or --overwrite to replace the folder"
            )
        return _recover(root, config, spec, [p for p, _ in unreadable], reason)
    return list(done.values()), None


def _looks_like_dataset(root: Path) -> bool:
    """True when a folder holds nothing but what the factory writes, with at least one sample record."""
    names = {p.name for p in root.iterdir()} - {"manifest.json"}
    if not names <= set(DATASET_ENTRIES):
        return False
    return any((root / split).is_dir() and any((root / split).glob("*/checksums.json")) for split in SPLITS)


def _recover(
    root: Path, config: dict[str, Any], spec: DatasetSpec, damaged: list[Path], reason: str
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Rebuild the done entries from the sample folders' own ``checksums.json``; set the damaged manifests aside.

    A sample counts as done when its record names this dataset's configuration, its index and seed, and every
    file it lists has its checksum; others are rendered again. A record of another configuration stops the
    command (nothing is thrown away).
    """
    digest = config_digest(_config_identity(config))
    kept: list[dict[str, Any]] = []
    again: list[str] = []
    for entry in plan_samples(spec):
        folder = root / entry["path"]
        if not folder.is_dir():
            continue
        record = read_sample_checksums(folder)
        if record is not None and record.get("config_sha256") != digest:
            raise DatasetError(
                f"{folder / 'checksums.json'}: this sample was made with another configuration (config sha256 "
                f"{str(record.get('config_sha256'))[:12]}... there, {digest[:12]}... now); use another --out, "
                "or --overwrite to replace it"
            )
        problem = _sample_problem(folder, entry, record)
        if problem:
            again.append(f"{entry['path']}: {problem}")
            continue
        done = {**entry, "status": "done", "files": record["files"]}
        if "kitti" in spec.formats:
            done["kitti"] = export_kitti(root, done, spec.kitti_grey)
        kept.append(done)
    copies = []
    for path in damaged:
        copy = path.with_name(path.name + DAMAGED_SUFFIX)
        os.replace(path, copy)
        copies.append(str(copy.relative_to(root)))
    recovery = {
        "reason": reason,
        "damaged_copies": copies,
        "kept": [e["path"] for e in kept],
        "rendered_again": again,
    }
    atomic_write_json(root / RECOVERY_FILE, recovery)
    log.warning(
        "%s; manifest rebuilt from the sample folders: %d samples verified by their checksums.json and kept, "
        "%d to render again%s",
        reason,
        len(kept),
        len(again),
        f" ({'; '.join(again)})" if again else "",
    )
    return kept, recovery


def _sample_problem(folder: Path, entry: dict[str, Any], record: dict[str, Any] | None) -> str | None:
    """Why a sample folder cannot be verified by its own record (None when it can)."""
    if record is None:
        return "no readable checksums.json"
    if record.get("index") != entry["index"] or record.get("seed") != entry["seed"]:
        return f"checksums.json is of sample {record.get('index')} seed {record.get('seed')}"
    return verify_files(folder, record["files"])


def _manifest(config: dict[str, Any], entries: Iterable[dict[str, Any]], shard: tuple[int, int] | None) -> dict:
    return {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "config": config,
        "software": software_versions(DATASET_PACKAGES),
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
        overwrite: replace an existing dataset made with another configuration.
        progress: show a tqdm bar (samples done, rate, time left).
        sample_fn: the per-sample renderer, ``render.sample.render_sample`` unless given (tests inject cheap
            ones); it must be an importable module-level function so worker processes can load it.

    Returns:
        a :class:`GenerateReport`.

    Raises:
        UserError: a bad preset, a config that differs from the existing dataset, a bad backend.
        OSError: an unwritable or full output folder (finished samples stay recorded).
    """
    start = time.perf_counter()
    root = Path(out).absolute()
    config = resolve_spec(spec)
    threads = _check_backend(backend, workers, threads)
    done_entries, recovery = _prepare_root(root, config, spec, overwrite)
    done = {e["index"]: e for e in done_entries}
    mine, entries, kept = _plan_entries(root, spec, done, shard)
    manifest_path = root / "manifest.json" if shard is None else _shard_manifest_path(root, shard)

    def write_manifest() -> None:
        recorded = entries.values() if shard is None else [entries[e["index"]] for e in mine]
        atomic_write_json(manifest_path, _manifest(config, recorded, shard))

    root.mkdir(parents=True, exist_ok=True)
    write_manifest()
    todo = [entries[e["index"]] for e in mine if entries[e["index"]]["status"] != "done"]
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
            config_sha256=config_digest(_config_identity(config)),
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


def _check_backend(backend: str, workers: int, threads: int | None) -> int:
    """The renderer threads per sample (``threads`` or the backend's default); a bad backend is one line."""
    if threads is None:
        threads = parallel.threads_per_worker(workers) if backend == "local" else 1
    if backend == "local" and workers * threads > parallel.available_cores():
        log.warning(
            "%d workers x %d threads oversubscribe the %d cores here", workers, threads, parallel.available_cores()
        )
    if backend not in parallel.BACKENDS:
        raise parallel.BackendError(f"--backend {backend!r} is not known; allowed: {', '.join(parallel.BACKENDS)}")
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
    """Write manifest.json once the shard manifests together hold every sample as done."""
    done: dict[int, dict[str, Any]] = {}
    for path in _existing_manifests(root):
        for entry in read_manifest(path)["samples"]:
            if entry.get("status") == "done":
                done.setdefault(entry["index"], entry)
    if len(done) < config["n"]:
        log.info("%s: %d of %d samples done over all shards", root, len(done), config["n"])
        return False
    atomic_write_json(root / "manifest.json", _manifest(config, done.values(), None))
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
