"""The dataset manifest: ``manifest.json`` of a dataset folder, its format name and version, file checksums.

A manifest holds ``format`` (:data:`FORMAT_NAME`), ``format_version``, the resolved configuration, the software
versions and one entry per sample (``path``, ``split``, ``seed``, ``status``, ``files`` with the sha256 of each
file, and ``kitti`` with those of its KITTI copies). :mod:`render.dataset` writes it; :mod:`render.validate`,
:mod:`render.preview`, :mod:`render.kitti` and ``sdmnet`` read it.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from phantom.common.config import DatasetError

FORMAT_NAME = "veinstereo-dataset"
FORMAT_VERSION = 1


def sha256_file(path: Path) -> str:
    """Hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def checksum_tree(folder: Path) -> dict[str, str]:
    """sha256 of every file below ``folder``, keyed by its relative POSIX path, sorted."""
    files = sorted(p for p in folder.rglob("*") if p.is_file())
    return {p.relative_to(folder).as_posix(): sha256_file(p) for p in files}


def read_manifest(path: Path) -> dict[str, Any]:
    """Read a manifest (or shard manifest); an unreadable one is a one-line :class:`DatasetError`."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{path}: cannot read the manifest ({exc})") from None
    if data.get("format") != FORMAT_NAME or not isinstance(data.get("samples"), list):
        raise DatasetError(f"{path}: not a {FORMAT_NAME} manifest")
    if data.get("format_version") != FORMAT_VERSION:
        raise DatasetError(
            f"{path}: format_version {data.get('format_version')!r} is not supported; allowed: {FORMAT_VERSION}"
        )
    return data


def verify_entry(root: Path, entry: dict[str, Any]) -> str | None:
    """``None`` if every file a done entry lists is there with its checksum, else why not (one line)."""
    listed = [(f"{entry['path']}/{name}", digest) for name, digest in entry.get("files", {}).items()]
    listed += list(entry.get("kitti", {}).items())  # KITTI copies are listed relative to the dataset root
    for name, digest in listed:
        file = root / name
        if not file.is_file():
            return f"{name} is missing"
        if sha256_file(file) != digest:
            return f"{name} does not match its checksum"
    return None
