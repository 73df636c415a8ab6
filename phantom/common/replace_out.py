"""A command's results folder is replaced whole, never topped up: no file of an earlier run stays among new ones.

Run twice into one ``--out`` (``sdmnet eval --limit 3`` after a full run, ``compare`` with fewer methods, ``render``
of another seed), a command that writes into the folder as it is would leave the earlier run's other files beside
its own: maps of samples it no longer scored, a method it no longer compared, meshes of another phantom. ``pool``
then reads the mixture as one run. So :func:`set_aside` moves an earlier result out of the way before the command
runs, :func:`restore` puts it back if the command fails or is interrupted, and :func:`finish` removes it once the
new result is complete and records what the folder holds (:data:`RECORD_FILE`).

Only a folder this same command filled, and that holds nothing else, is set aside: anything else in a non-empty
``--out`` (a dataset, a training run, the user's own files, another command's results) is refused in one line
before the command runs, so nothing of the user's is moved or lost.
"""

from __future__ import annotations

import json
import secrets
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from phantom.common.files import OutputPathError, atomic_write_json

RECORD_FILE = ".veinstereo-output.json"
"""What a results folder holds: ``{"command": ..., "files": [relative paths]}``, written when the command ends."""


def _files(folder: Path) -> set[str]:
    return {p.relative_to(folder).as_posix() for p in folder.rglob("*") if not p.is_dir()} - {RECORD_FILE}


def _record(folder: Path) -> dict | None:
    try:
        record = json.loads((folder / RECORD_FILE).read_text())
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) and isinstance(record.get("files"), list) else None


def set_aside(out: Path, command: str) -> Path | None:
    """Move an earlier result of ``command`` in ``out`` to a hidden sibling; None where ``out`` is new or empty.

    Raises:
        OutputPathError: ``out`` holds files that are not all of one earlier run of ``command`` (one line naming
            a file), before anything is moved.
    """
    if not out.is_dir() or not any(out.iterdir()):
        return None
    if out.resolve() in (Path.cwd(), *Path.cwd().parents):  # moving it would move the working folder with it
        raise OutputPathError(f"--out {out}: is the working folder or one above it; allowed: a folder of its own")
    record, present = _record(out), _files(out)
    if record is None or record.get("command") != command or not present <= set(record["files"]):
        foreign = sorted(present - set(record["files"])) if record and record.get("command") == command else None
        example = (foreign or sorted(present) or [RECORD_FILE])[0]
        raise OutputPathError(
            f"--out {out}: holds files that no earlier run of this command wrote there (e.g. {example}); "
            "allowed: a new or empty folder, or an earlier --out of the same command, which is then replaced whole"
        )
    aside = out.with_name(f".{out.name}.previous-{secrets.token_hex(3)}")
    out.rename(aside)
    return aside


def restore(out: Path, aside: Path | None) -> None:
    """After a failed or interrupted run: remove what it wrote into ``out`` and put the earlier result back."""
    if aside is None:
        return
    if out.exists():
        shutil.rmtree(out, ignore_errors=True)
    aside.rename(out)


def finish(out: Path, command: str, aside: Path | None) -> None:
    """After a complete run: remove the earlier result and record what ``out`` now holds."""
    if aside is not None:
        shutil.rmtree(aside, ignore_errors=True)
    if out.is_dir():
        atomic_write_json(out / RECORD_FILE, {"command": command, "files": sorted(_files(out))})


@contextmanager
def replaced(out: str | Path, command: str) -> Iterator[Path]:
    """``with replaced(out, "sdmnet eval"):`` the Python calls' form of what the command line does around a
    command (:func:`set_aside`, then :func:`finish`, or :func:`restore` on any exception)."""
    out = Path(out)
    aside = set_aside(out, command)
    try:
        yield out
    except BaseException:
        restore(out, aside)
        raise
    finish(out, command, aside)


__all__ = ["RECORD_FILE", "finish", "replaced", "restore", "set_aside"]
