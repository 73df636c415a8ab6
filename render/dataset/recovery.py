"""Reopening a dataset folder: its manifests checked against the configuration, or rebuilt from the samples.

A manifest that cannot be read (cut short, garbage) or is gone is rebuilt from the sample folders: each one
carries its own ``checksums.json`` (its index, seed, the digest of the dataset configuration and the sha256 of
its files). Samples that verify against it are kept, the others are rendered again; the unreadable manifest is
kept as ``manifest.json.damaged`` and ``DIR/recovery.json`` says what was rebuilt. A manifest or sample record
of another configuration stops the command (nothing is thrown away), unless the folder holds no finished sample
at all (a first sample that failed on its scene); ``--overwrite`` clears the folder first,
files derived from the old images included (:data:`DERIVED_FILES`). What a rebuild writes waits for
:meth:`Reopened.commit`, so the checks the factory makes after reopening still stop it with nothing written.
"""

from __future__ import annotations

import logging
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from phantom.common.config import DatasetError, first_difference
from phantom.common.files import atomic_write_json
from phantom.common.versions import software_versions
from render.dataset.job import export_kitti
from render.dataset.renderer import RENDERER_KEY, manifest_renderer
from render.dataset.spec import DATASET_PACKAGES, SPLITS, DatasetSpec, config_identity, plan_samples
from render.formats.manifest import (
    ManifestUnreadableError,
    config_digest,
    read_manifest,
    read_sample_checksums,
    verify_files,
)

log = logging.getLogger("veinstereo.dataset")

RECOVERY_FILE = "recovery.json"
DAMAGED_SUFFIX = ".damaged"
# Files other commands store in a dataset folder that describe its images: SGBM parameters tuned on its val split
# (``sdmnet eval|compare --store-tuning``). They belong to the images they were made from, so --overwrite removes them.
DERIVED_FILES = ("sgbm_params.json",)
# What a dataset folder may hold besides its manifest (a folder holding only these can be recovered).
DATASET_ENTRIES = (
    *SPLITS,
    ".work",
    "kitti",
    "shards",
    RECOVERY_FILE,
    "manifest.json" + DAMAGED_SUFFIX,
    *DERIVED_FILES,
)


@dataclass
class Reopened:
    """What an existing dataset folder holds: its done entries (not yet verified), what was rebuilt, its renderer.

    ``renderer`` is ``(manifest path, record)`` of the renderer its manifests record (None: none does); a rebuild
    from the sample folders (``recovery``) writes nothing until :meth:`commit`.
    """

    done: list[dict[str, Any]] = field(default_factory=list)
    recovery: dict[str, Any] | None = None
    renderer: tuple[Path, dict[str, Any]] | None = None
    _pending: list[Any] = field(default_factory=list)

    def commit(self) -> None:
        """Write what a rebuild found: the kept samples' KITTI copies, damaged manifests set aside, recovery.json."""
        for write in self._pending:
            write()
        self._pending.clear()


def _there_now(diff: tuple[str, Any, Any]) -> str:
    key, old, new = diff
    return f"{key}: {old!r} there, {new!r} now"


def existing_manifests(root: Path) -> list[Path]:
    """``root/manifest.json`` if it is there, then every shard's progress file ``root/shards/I-of-N.json``."""
    paths = [root / "manifest.json"] if (root / "manifest.json").exists() else []
    return paths + sorted((root / "shards").glob("*-of-*.json"))


def prepare_root(root: Path, config: dict[str, Any], spec: DatasetSpec, overwrite: bool) -> Reopened:
    """Check an existing dataset folder against ``config``, clear it (``overwrite``) or rebuild its manifest.

    Args:
        root: the dataset folder (need not exist); config: the resolved configuration (:func:`resolve_spec`).
        spec: the dataset's spec (its sample plan and formats, for a rebuild); overwrite: remove what is there,
            the files derived from its images (:data:`DERIVED_FILES`) included.

    Returns:
        a :class:`Reopened`: its done entries (not yet verified), what was recovered (None when the manifests were
        readable; written by ``commit``), the renderer its manifests record.
    """
    manifests = existing_manifests(root) if root.exists() else []
    if root.exists() and not root.is_dir():
        raise DatasetError(f"{root}: exists and is not a folder")
    for name in (*SPLITS, ".work", "shards"):  # folders the factory writes into, found before any render
        if (root / name).exists() and not (root / name).is_dir() and not overwrite:
            raise DatasetError(
                f"{root / name}: is a file where the dataset keeps a folder; move it away, or --overwrite to replace it"
            )
    if not manifests:
        if root.exists() and any(root.iterdir()):
            if not overwrite and _looks_like_dataset(root):
                return _recover(root, config, spec, [], f"{root / 'manifest.json'} is missing")
            if not overwrite or not _looks_like_dataset(root):
                raise DatasetError(f"{root}: folder is not empty and holds no manifest.json; choose a new --out")
        else:
            return Reopened()
    if overwrite:
        _clear(root)
        log.info("%s: --overwrite: removed the previous dataset and the files derived from it", root)
        return Reopened()
    done: dict[int, dict[str, Any]] = {}
    unreadable: list[tuple[Path, str]] = []
    renderers: list[tuple[Path, Any]] = []
    for path in manifests:
        try:
            data = read_manifest(path)
        except ManifestUnreadableError as exc:
            unreadable.append((path, str(exc)))
            continue
        diff = first_difference(config_identity(data["config"]), config_identity(config))
        if diff and _nothing_finished(root, manifests):
            log.warning(
                "%s: no sample of the configuration it records was finished (%s); starting this one in its place",
                path,
                _there_now(diff),
            )
            _clear(root)
            return Reopened()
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
        renderers.append((path, data.get(RENDERER_KEY)))
        for entry in data["samples"]:
            if entry.get("status") == "done":
                done.setdefault(entry["index"], entry)
    renderer = manifest_renderer(renderers)
    if unreadable:
        reason = "; ".join(why for _, why in unreadable)
        if not _looks_like_dataset(root):
            raise DatasetError(
                f"{reason}, and no sample folder carries a checksums.json to rebuild it from; use another --out, "
                "or --overwrite to replace the folder"
            )
        reopened = _recover(root, config, spec, [p for p, _ in unreadable], reason)
        reopened.renderer = renderer
        return reopened
    return Reopened(list(done.values()), None, renderer)


def _clear(root: Path) -> None:
    """Remove the manifest and everything else the factory or the commands deriving from it store in ``root``."""
    for name in ("manifest.json", *DATASET_ENTRIES):
        target = root / name
        if target.is_dir():
            shutil.rmtree(target)
        elif target.exists():
            target.unlink()


def _nothing_finished(root: Path, manifests: list[Path]) -> bool:
    """True when a folder's one manifest records no finished sample and the folder holds no sample or derived file.

    That is what a run leaves when its first sample fails on the scene itself (a phantom that cannot be placed, or
    one outside the field of view), which no key check can tell before rendering: nothing in it was rendered, so
    the corrected scene may start in its place rather than be refused as another configuration. Shard progress
    files are never taken over (another shard's job may still be running with them).
    """
    if manifests != [root / "manifest.json"]:
        return False
    if not {p.name for p in root.iterdir()} <= {"manifest.json", ".work", *SPLITS}:
        return False
    if any((root / split).is_dir() and any((root / split).iterdir()) for split in SPLITS):
        return False
    try:
        samples = read_manifest(root / "manifest.json")["samples"]
    except ManifestUnreadableError:
        return False
    return not any(entry.get("status") == "done" for entry in samples)


def _looks_like_dataset(root: Path) -> bool:
    """True when a folder holds nothing but what the factory writes, with at least one sample record."""
    names = {p.name for p in root.iterdir()} - {"manifest.json"}
    if not names <= set(DATASET_ENTRIES):
        return False
    return any((root / split).is_dir() and any((root / split).glob("*/checksums.json")) for split in SPLITS)


def _recover(root: Path, config: dict[str, Any], spec: DatasetSpec, damaged: list[Path], reason: str) -> Reopened:
    """Rebuild the done entries from the sample folders' own ``checksums.json``; set the damaged manifests aside.

    A sample counts as done when its record names this dataset's configuration, its index and seed, and every
    file it lists has its checksum; others are rendered again. A record of another configuration stops the
    command (nothing is thrown away). The KITTI copies, the damaged manifests' new names and recovery.json are
    written by :meth:`Reopened.commit`.
    """
    digest = config_digest(config_identity(config))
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
        kept.append({**entry, "status": "done", "files": record["files"]})
    copies = [path.with_name(path.name + DAMAGED_SUFFIX) for path in damaged]
    recovery = {
        "reason": reason,
        "damaged_copies": [str(copy.relative_to(root)) for copy in copies],
        "kept": [e["path"] for e in kept],
        "rendered_again": again,
    }

    def write() -> None:
        if "kitti" in spec.formats:
            for done in kept:  # the same entries the factory records
                done["kitti"] = export_kitti(root, done, spec.kitti_grey)
        for path, copy in zip(damaged, copies, strict=True):
            os.replace(path, copy)
        atomic_write_json(root / RECOVERY_FILE, recovery)
        log.warning(
            "%s; manifest rebuilt from the sample folders: %d samples verified by their checksums.json and kept, "
            "%d to render again%s",
            reason,
            len(kept),
            len(again),
            f" ({'; '.join(again)})" if again else "",
        )

    return Reopened(kept, recovery, None, [write])


def _sample_problem(folder: Path, entry: dict[str, Any], record: dict[str, Any] | None) -> str | None:
    """Why a sample folder cannot be verified by its own record (None when it can)."""
    if record is None:
        return "no readable checksums.json"
    if record.get("index") != entry["index"] or record.get("seed") != entry["seed"]:
        return f"checksums.json is of sample {record.get('index')} seed {record.get('seed')}"
    return verify_files(folder, record["files"])
