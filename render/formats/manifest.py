"""The dataset manifest: ``manifest.json`` of a dataset folder, its format name and version, file checksums.

A manifest holds ``format`` (:data:`FORMAT_NAME`), ``format_version``, the resolved configuration, the software
versions and one entry per sample (``path``, ``split``, ``seed``, ``status``, ``files`` with the sha256 of each
file, and ``kitti`` with those of its KITTI copies). :mod:`render.dataset.factory` writes it;
:mod:`render.dataset.validate`, :mod:`render.dataset.preview`, :mod:`render.dataset.kitti_export` and ``sdmnet`` read
it.

Every finished sample folder also carries its own record, ``checksums.json`` (:data:`SAMPLE_CHECKSUMS`): the
sample's index, split, seed, the sha256 of the dataset configuration it belongs to and the sha256 of each of its
other files. It is written atomically as the sample's last file, so a sample can be verified without the
manifest, and a dataset whose manifest is lost or unreadable can be rebuilt from its sample folders.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from phantom.common.config import DatasetError
from phantom.common.files import DATASET_FORMAT, SAMPLE_CHECKSUMS_FILE, given_path

FORMAT_NAME = DATASET_FORMAT
FORMAT_VERSION = 1
SAMPLE_CHECKSUMS = SAMPLE_CHECKSUMS_FILE
SAMPLE_CHECKSUMS_FORMAT = "veinstereo-sample-checksums"


class ManifestUnreadableError(DatasetError):
    """A manifest that cannot be parsed at all (truncated, garbage, not a manifest): recoverable from samples."""


def sha256_file(path: str | Path) -> str:
    """Hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with given_path(path, "path", "a file path").open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def checksum_tree(folder: str | Path) -> dict[str, str]:
    """sha256 of every file below ``folder``, keyed by its relative POSIX path, sorted.

    A missing folder, or a file, is a one-line :class:`DatasetError`: it has no files, and an empty record of it
    would read as a folder that holds nothing.
    """
    folder = given_path(folder, "folder", "a folder path")
    if not folder.is_dir():
        what = "is a file, not a folder" if folder.exists() else "folder not found"
        raise DatasetError(f"{folder}: {what}; allowed: an existing folder to checksum")
    files = sorted(p for p in folder.rglob("*") if p.is_file())
    return {p.relative_to(folder).as_posix(): sha256_file(p) for p in files}


def check_dataset_folder(root: str | Path) -> Path:
    """Refuse, in one line, a ``root`` that is not a dataset's root folder; return it as a Path.

    What ``validate``, ``preview`` and ``stats`` say when they are pointed at the wrong path, before any other
    reading: a value that is not a path (None), an empty argument (which would name the working folder), a path
    that is missing or a file, a split folder (``DATA/val``) or a sample folder (``DATA/val/00012``) of a dataset,
    whose root is what they read, and a folder that holds neither a manifest nor a sample folder.
    """
    allowed = "allowed: a folder made by vein-factory dataset"
    if isinstance(root, str) and not root:
        raise DatasetError(f"dataset folder '': an empty path; {allowed} (give its path)")
    root = given_path(root, "dataset folder", "a folder made by vein-factory dataset")
    if root.is_file():
        raise DatasetError(f"{root}: is a file, not a dataset folder; {allowed}")
    if not root.is_dir():
        raise DatasetError(f"{root}: dataset folder not found; {allowed}")
    if (root / "manifest.json").exists():
        return root
    if (root / SAMPLE_CHECKSUMS).is_file():
        raise DatasetError(
            f"{root}: is a sample folder of a dataset ({SAMPLE_CHECKSUMS}), not the dataset's root; allowed: the "
            f"dataset's root, the folder with manifest.json{_root_hint(root.absolute().parent.parent)}"
        )
    if any(root.glob(f"*/{SAMPLE_CHECKSUMS}")):
        raise DatasetError(
            f"{root}: is a split folder of a dataset (its sample folders hold {SAMPLE_CHECKSUMS}), not the "
            f"dataset's root; allowed: the dataset's root, the folder with manifest.json"
            f"{_root_hint(root.absolute().parent)}"
        )
    if not any(root.glob(f"*/*/{SAMPLE_CHECKSUMS}")):
        for parent in root.absolute().parents[:2]:  # a split or sample folder without a finished sample yet
            if (parent / "manifest.json").is_file():
                raise DatasetError(
                    f"{root}: is a folder inside the dataset {parent}, not its root; allowed: the dataset's root, "
                    "the folder with manifest.json"
                )
        raise DatasetError(f"{root}: holds no manifest.json and no sample folders; {allowed}")
    return root


def _root_hint(folder: Path) -> str:
    """`` (here: FOLDER)`` where ``folder`` holds a manifest, so the refusal names the path to give instead."""
    return f" (here: {folder})" if (folder / "manifest.json").is_file() else ""


def sample_folder(root: Path, entry: dict[str, Any]) -> Path:
    """The folder of a sample the manifest lists as finished; one line where it is gone.

    A finished sample whose folder was removed (or never copied) makes the dataset unfinished, which the factory
    mends: a rerun of the same ``vein-factory dataset`` command renders it again. Readers say so, as ``sdmnet``'s
    do, rather than that a path is "not a sample folder".

    Raises:
        DatasetError: the folder is missing.
    """
    folder = root / entry["path"]
    if not folder.is_dir():
        raise DatasetError(
            f"{root}: sample {entry['path']} is missing, though the manifest lists it as finished: the dataset is "
            "unfinished (run the same vein-factory dataset command again to render it; vein-factory validate "
            f"{root} lists every problem)"
        )
    return folder


def read_manifest(path: str | Path) -> dict[str, Any]:
    """Read a manifest (or shard manifest); an unreadable one is a one-line :class:`DatasetError`.

    Besides its format and version, every entry of ``samples`` is checked for what the readers of a manifest take
    from it (:func:`check_entry`), so that a damaged entry is one line naming it rather than a traceback deep in
    ``validate``, ``preview``, ``stats`` or the factory; such a manifest is unreadable, as one cut short is (the
    factory rebuilds it from the sample folders).
    """
    path = given_path(path, "path", "a manifest.json path")
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ManifestUnreadableError(f"{path}: cannot read the manifest ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT_NAME or not isinstance(data.get("samples"), list):
        raise ManifestUnreadableError(f"{path}: not a {FORMAT_NAME} manifest")
    if data.get("format_version") != FORMAT_VERSION:
        raise DatasetError(
            f"{path}: format_version {data.get('format_version')!r} is not supported; allowed: {FORMAT_VERSION}"
        )
    for number, entry in enumerate(data["samples"]):
        check_entry(entry, f"{path}: samples[{number}]")
    return data


ENTRY_KEYS = {"index": "an integer >= 0", "split": "a split name (str)", "status": "a str ('pending', 'done')"}
"""What every sample entry of a manifest holds (the plan of the factory: every planned sample has one)."""
DONE_KEYS = {
    "path": "the sample folder relative to the dataset (a str)",
    "split_index": "an integer >= 0",
    "seed": "an integer >= 0",
    "files": "an object of file name: sha256 (str: str)",
}
"""What an entry whose ``status`` is ``done`` holds besides :data:`ENTRY_KEYS` (and optionally ``kitti``, an
object of path: sha256 of its KITTI copies)."""


def check_entry(entry: object, where: str) -> None:
    """Refuse in one :class:`ManifestUnreadableError` line a manifest entry without the keys and types of
    :data:`ENTRY_KEYS` (and of :data:`DONE_KEYS` once done); ``where`` names it (``FILE: samples[3]``)."""
    if not isinstance(entry, dict):
        raise ManifestUnreadableError(
            f"{where} = {_shown(entry)} is not an object; allowed: an object with {', '.join(ENTRY_KEYS)} (and "
            f"{', '.join(DONE_KEYS)} once done)"
        )
    keys = {**ENTRY_KEYS, **(DONE_KEYS if entry.get("status") == "done" else {})}
    if "kitti" in entry:
        keys["kitti"] = "an object of path: sha256 (str: str)"
    if isinstance(entry.get("path"), str):
        where = f"{where} ({entry['path']})"
    for key, allowed in keys.items():
        if key not in entry:
            raise ManifestUnreadableError(f"{where}: key '{key}' is missing; allowed: {allowed}")
        if not _entry_value_ok(key, entry[key]):
            raise ManifestUnreadableError(f"{where}: key '{key}' = {_shown(entry[key])}; allowed: {allowed}")


def _shown(value: Any) -> str:
    """``repr(value)``, cut to 60 characters for a one-line message."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _entry_value_ok(key: str, value: Any) -> bool:
    if key in ("index", "split_index", "seed"):
        return isinstance(value, int) and not isinstance(value, bool) and value >= 0
    if key in ("files", "kitti"):
        return isinstance(value, dict) and all(isinstance(k, str) and isinstance(v, str) for k, v in value.items())
    if key == "path":
        return (
            isinstance(value, str) and bool(value) and not Path(value).is_absolute() and ".." not in Path(value).parts
        )
    return isinstance(value, str)


def config_digest(identity: dict[str, Any]) -> str:
    """sha256 of a dataset configuration (canonical JSON), the tie between a sample folder and its dataset."""
    return hashlib.sha256(json.dumps(identity, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def write_sample_checksums(
    folder: str | Path, entry: dict[str, Any], files: dict[str, str], config_sha256: str
) -> Path:
    """Write a sample folder's own record (:data:`SAMPLE_CHECKSUMS`) atomically; call it after every other file.

    Args:
        folder: the sample folder.
        entry: its manifest entry (``index``, ``split``, ``split_index``, ``path``, ``seed``).
        files: sha256 of each of its files, by name relative to ``folder``.
        config_sha256: :func:`config_digest` of the dataset configuration.
    """
    from phantom.common.files import atomic_write_json

    record = {
        "format": SAMPLE_CHECKSUMS_FORMAT,
        "format_version": FORMAT_VERSION,
        **{key: entry[key] for key in ("index", "split", "split_index", "path", "seed")},
        "config_sha256": config_sha256,
        "files": files,
    }
    return atomic_write_json(given_path(folder, "folder", "a sample folder") / SAMPLE_CHECKSUMS, record)


def read_sample_checksums(folder: str | Path) -> dict[str, Any] | None:
    """A sample folder's own record, or None where it is missing or unreadable (the sample cannot be verified)."""
    folder = given_path(folder, "folder", "a sample folder")
    try:
        record = json.loads((folder / SAMPLE_CHECKSUMS).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or record.get("format") != SAMPLE_CHECKSUMS_FORMAT:
        return None
    if not isinstance(record.get("files"), dict) or not isinstance(record.get("index"), int):
        return None
    return record


def verify_files(base: str | Path, files: dict[str, str]) -> str | None:
    """``None`` if every file (path relative to ``base``: sha256) is there with its checksum, else why not."""
    base = given_path(base, "base", "a folder path")
    for name, digest in files.items():
        file = base / name
        if not file.is_file():
            return f"{name} is missing"
        if sha256_file(file) != digest:
            return f"{name} does not match its checksum"
    return None


def verify_entry(root: str | Path, entry: dict[str, Any]) -> str | None:
    """``None`` if every file a done entry lists is there with its checksum, else why not (one line)."""
    root = given_path(root, "root", "a dataset folder")
    listed = {f"{entry['path']}/{name}": digest for name, digest in entry.get("files", {}).items()}
    listed.update(entry.get("kitti", {}))  # KITTI copies are listed relative to the dataset root
    return verify_files(root, listed)
