"""Atomic file output: write under a temporary name in the same folder, then rename.

A crash, a kill or a full disk never leaves a half-written file under the final name, and never damages a
file that was already there.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from phantom.common.config import UserError

_UMASK = os.umask(0)
os.umask(_UMASK)


NOT_REGULAR = "is not a regular file (a device, a pipe or a socket), which a written file would replace"


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success it is fsynced and renamed onto ``path``.

    On any exception the temporary file is removed and ``path`` is left as it was. A ``path`` that is not a path
    (:func:`given_path`), an existing folder or other non-regular file, or one under a regular file is one
    :class:`OutputPathError` line before anything is made (the rename onto a folder was ``IsADirectoryError`` after
    the file was written; the rename onto ``/dev/null``, as root, replaced the device with a regular file).
    """
    path = given_path(path, "path", "a file path")
    if path.is_dir():
        raise OutputPathError(f"{path}: is a folder; allowed: a file path (a new file, or a file to replace)")
    if path.exists() and not path.is_file():
        raise OutputPathError(f"{path}: {NOT_REGULAR}; allowed: a file path (a new file, or a file to replace)")
    blocked = next((p for p in path.parents if p.exists() and not p.is_dir()), None)
    if blocked is not None:
        raise OutputPathError(
            f"{path}: {blocked} is a regular file, so nothing can be created under it; allowed: a path whose "
            "existing part is a folder"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + path.suffix, dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600 files; give outputs the usual permissions
    try:
        yield tmp
        with tmp.open("rb+") as handle:
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        if exc.filename is None:  # name the file the user asked for (a full disk raises without a name)
            raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from exc
        raise
    finally:
        if tmp.exists():
            tmp.unlink()


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically and return ``path``."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically and return ``path``."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | Path, payload: Any) -> Path:
    """Write ``payload`` as indented JSON atomically (inf and nan are refused: JSON has no such numbers)."""
    return atomic_write_text(path, json.dumps(payload, indent=2, sort_keys=False, allow_nan=False) + "\n")


def write_report(out: str | Path, stem: str, table: str, payload: Any) -> tuple[Path, Path]:
    """Create the folder ``out``, then write ``out/stem.md`` (``table``) and ``out/stem.json`` atomically."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    return atomic_write_text(out / f"{stem}.md", table), atomic_write_json(out / f"{stem}.json", payload)


def atomic_write_with(path: str | Path, writer: Callable[[Path], Any]) -> Path:
    """Call ``writer(tmp_path)`` (e.g. ``mesh.export``) and rename the result onto ``path``."""
    with atomic_path(path) as tmp:
        writer(tmp)
    return Path(path)


class OutputPathError(UserError, OSError):
    """An output path that cannot be created (a regular file on the way, an unwritable folder), as one line."""


class EmptyPathError(UserError, ValueError):
    """An empty string given for a path: it would name the working folder, or a bare file in it."""


class PathTypeError(UserError, TypeError):
    """A path argument that is neither a str nor an ``os.PathLike`` (None, a number), as one line."""


def empty_path_text(option: str, allowed: str) -> str:
    """The one line of an empty path given for ``option`` (``--out ''``, ``--preset ''``, ``CMP ''``)."""
    return f"{option} '': an empty path names the working folder; allowed: {allowed}"


def given_path(path: str | os.PathLike[str], what: str, allowed: str) -> Path:
    """``path`` as a Path, refusing a value that is not a path and the empty string, which ``Path`` reads as ``.``.

    The commands refuse an empty path before they run (``phantom.common.cli.path_arguments``); this is the same
    line for a caller of the Python API, where ``what`` names the argument (``root``, ``preset``). None or a
    number is :class:`PathTypeError` rather than ``Path``'s TypeError, the empty string :class:`EmptyPathError`.
    """
    text = os.fspath(path) if isinstance(path, str | os.PathLike) else None
    if not isinstance(text, str):  # bytes paths included: every path of the project is text
        raise PathTypeError(f"{what} = {path!r}: allowed: {allowed} (a str or os.PathLike)")
    if not text:
        raise EmptyPathError(empty_path_text(what, allowed))
    return Path(text)


# What a command's ``--out`` names: a folder it writes into, a single file, or a dataset the factory makes or resumes.
OUT_KINDS = ("folder", "file", "dataset")
# The files that mark a folder as a dataset's root or one of its samples (render.formats.manifest writes them under
# these names, which it takes from here).
MANIFEST_FILE = "manifest.json"
SAMPLE_CHECKSUMS_FILE = "checksums.json"
DATASET_MARKERS = {MANIFEST_FILE: "a dataset's root", SAMPLE_CHECKSUMS_FILE: "a sample of a dataset"}
DATASET_FORMAT = "veinstereo-dataset"  # the manifest's "format" (render.formats.manifest.FORMAT_NAME)


def dataset_holding(path: str | Path) -> Path | None:
    """The root of the dataset that ``path`` is or lies in (``path`` or a folder above it with a veinstereo
    ``manifest.json``), or None. A manifest that does not parse still marks a dataset where sample folders lie
    beside it (the factory rebuilds such a manifest from them); another program's ``manifest.json`` does not."""
    path = Path(path).resolve()  # through links: a link to a split folder lies in that dataset
    for parent in (path, *path.parents):
        manifest = parent / MANIFEST_FILE
        if not manifest.is_file():
            continue
        try:
            data = json.loads(manifest.read_text())
        except (OSError, ValueError):
            if any(parent.glob(f"*/*/{SAMPLE_CHECKSUMS_FILE}")):
                return parent
            continue
        if isinstance(data, dict) and data.get("format") == DATASET_FORMAT:
            return parent
    return None


def json_with_keys(*keys: str) -> Callable[[Path], bool]:
    """A test of ``check_output_path(..., earlier=)``: a file holding a JSON object with all of ``keys`` (what the
    command writes), so that an earlier output of it may be replaced and nothing else is."""

    def test(path: Path) -> bool:
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError):
            return False
        return isinstance(data, dict) and all(key in data for key in keys)

    return test


def check_output_path(
    path: str | Path, what: str = "--out", kind: str = "folder", earlier: Callable[[Path], bool] | None = None
) -> None:
    """Refuse, before any work, an output path that cannot be created or is of the wrong kind.

    The first part of ``path`` that exists must be ``path`` itself or a writable folder (a regular file on the
    way, e.g. ``--out notes.txt/run``, stops everything; root passes ``os.access``, so that check only helps
    other users). An existing ``path`` must be a folder where ``kind`` is a folder or a dataset, and must not be
    one where it is a file. A ``folder`` output must not be a dataset's root or sample folder: a sample rendered
    there overwrites files the dataset's checksums record, and a run's files there make the folder one the factory
    no longer recognises as its own. No output may lie inside a sample folder either, and no ``file`` output
    inside a dataset at all (``--out DATA/manifest.json`` replaced the manifest; :func:`dataset_holding`).

    Args:
        path, what, kind: the output, how messages name it (``--out``), and one of :data:`OUT_KINDS`.
        earlier: for a ``file`` output, a test that an existing file at ``path`` is an earlier output of the same
            command (e.g. :func:`json_with_keys`); any other existing file is refused rather than replaced.

    Raises:
        OutputPathError: one line naming the path, the obstacle and what is allowed.
    """
    path = given_path(path, what, "a file path" if kind == "file" else "a folder path")
    if path.exists():
        _check_existing_output(path, what, kind)
    for parent in path.resolve().parents:  # a sample folder holds its own files only (a link to one included)
        if (parent / SAMPLE_CHECKSUMS_FILE).is_file() and (parent / "im0.png").is_file():
            raise OutputPathError(
                f"{what} {path}: is inside {parent}, a sample of a dataset ({SAMPLE_CHECKSUMS_FILE}); choose "
                f"another {what}, outside the sample folders"
            )
    root = dataset_holding(path) if kind == "file" else None
    if root is not None:
        raise OutputPathError(
            f"{what} {path}: is inside {root}, a dataset ({MANIFEST_FILE}); choose another {what}, outside the "
            "dataset, so that none of its files is replaced"
        )
    if kind == "file" and earlier is not None and path.is_file() and not earlier(path):
        raise OutputPathError(
            f"{what} {path}: exists and is not an earlier output of this command, so it is not replaced; "
            f"allowed: a new file, or an earlier {what} of the same command"
        )
    for existing in (path, *path.absolute().parents):
        if existing.exists():
            break
    else:  # pragma: no cover - the root folder always exists
        return
    if existing == path:
        return
    if not existing.is_dir():
        raise OutputPathError(
            f"{what} {path}: {existing} is a regular file, so nothing can be created under it; "
            "allowed: a path whose existing part is a folder"
        )
    if not os.access(existing, os.W_OK | os.X_OK):
        raise OutputPathError(f"{what} {path}: folder {existing} is not writable; allowed: a writable folder")


def _check_existing_output(path: Path, what: str, kind: str) -> None:
    if kind == "file":
        if path.is_dir():
            raise OutputPathError(f"{what} {path}: is a folder; allowed: a file name (new, or a file to replace)")
        if not path.is_file():
            raise OutputPathError(f"{what} {path}: {NOT_REGULAR}; allowed: a file name (new, or a file to replace)")
        return
    if not path.is_dir():
        raise OutputPathError(f"{what} {path}: exists and is not a folder; allowed: a folder, or a new path")
    if kind == "folder":
        for marker, what_it_is in DATASET_MARKERS.items():
            if (path / marker).is_file():
                raise OutputPathError(
                    f"{what} {path}: is {what_it_is} ({marker}); choose another {what}, so that nothing is "
                    "written among the dataset's files"
                )
