"""A command's results folder is replaced whole, never topped up: no file of an earlier run stays among new ones.

Run twice into one ``--out`` (``sdmnet eval --limit 3`` after a full run, ``compare`` with fewer methods, ``render``
of another seed), a command that writes into the folder as it is would leave the earlier run's other files beside
its own: maps of samples it no longer scored, a method it no longer compared, meshes of another phantom. ``pool``
then reads the mixture as one run. So :func:`set_aside` moves an earlier result out of the way before the command
runs, :func:`restore` puts it back if the command fails or is interrupted (and empties or removes a folder the run
found empty or absent), and :func:`finish` records what the folder holds (:data:`RECORD_FILE`) and removes the
earlier result once the new one is complete.

A run killed outright (SIGKILL) leaves its aside behind; the next run into the same ``--out`` puts it back or
removes it where the state tells which is right (:func:`recover`), and otherwise names it in its refusal.

Only a folder this same command filled, holding nothing else (no other file, folder or link), is set aside. Anything
else in a non-empty ``--out`` (a dataset, a training run, the user's own files, another command's results, an input
of this very run) is refused in one line before the command runs, so nothing of the user's is moved or lost.
"""

from __future__ import annotations

import json
import logging
import os
import re
import secrets
import shutil
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from phantom.common.files import OutputPathError, atomic_write_json, given_path

log = logging.getLogger("veinstereo")

RECORD_FILE = ".veinstereo-output.json"
"""What a results folder holds: ``{"command": ..., "files": [relative paths]}``, written when the command ends."""
ASIDE_TAG = ".previous-"


@dataclass(frozen=True)
class Aside:
    """Where an earlier result went (``path``, None if there was none) and what ``out`` was before the run."""

    out: Path
    path: Path | None
    existed: bool


def _entries(folder: Path) -> tuple[set[str], set[str]]:
    """(files, everything else: folders and links) under ``folder``, relative, without following links."""
    files, others = set(), set()
    for top, dirs, names in os.walk(folder):
        base = Path(top)
        for name in dirs:
            others.add((base / name).relative_to(folder).as_posix())
        for name in names:
            path = base / name
            (others if path.is_symlink() else files).add(path.relative_to(folder).as_posix())
    return files - {RECORD_FILE}, others


def recorded_command(folder: Path) -> str | None:
    """The command that the record of ``folder`` names (``sdmnet eval``); None without a readable record."""
    try:
        record = json.loads((folder / RECORD_FILE).read_text())
    except (OSError, ValueError):
        return None
    command = record.get("command") if isinstance(record, dict) else None
    return None if command is None else str(command)


def write_record(folder: Path, command: str) -> None:
    """Record that ``folder`` holds ``command``'s results: the command and the files it holds now."""
    atomic_write_json(folder / RECORD_FILE, {"command": command, "files": sorted(_entries(folder)[0])})


def _recorded(folder: Path, command: str) -> set[str] | None:
    """The files an earlier run of ``command`` recorded in ``folder``; None without a usable record of it."""
    try:
        record = json.loads((folder / RECORD_FILE).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or record.get("command") != command:
        return None
    files = record.get("files")
    if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
        return None
    return set(files)


def _left_aside(out: Path) -> list[Path]:
    """The hidden siblings ``.NAME.previous-XXXXXX`` (six hex digits, as :func:`set_aside` names them) that runs
    into ``out`` killed before their end left: folders only, matched by name exactly (no glob of ``NAME``)."""
    if not out.name or not out.parent.is_dir():
        return []
    pattern = re.compile(rf"\.{re.escape(out.name)}{re.escape(ASIDE_TAG)}[0-9a-f]{{6}}")
    found = [path for path in out.parent.iterdir() if pattern.fullmatch(path.name)]
    return sorted(path for path in found if path.is_dir() and not path.is_symlink())


def _whole(folder: Path, command: str) -> bool:
    """Whether ``folder`` holds a record of ``command`` and every file it lists (not an aside half removed)."""
    recorded = _recorded(folder, command)
    return recorded is not None and recorded <= _entries(folder)[0]


def recover(out: Path, command: str) -> None:
    """Undo what a run of ``command`` killed outright (SIGKILL, a power cut) left beside ``out``; call it before
    the run looks at ``out`` (the command line does so before it notes which outputs are new).

    Killed after it set the earlier result aside and before it wrote anything, it left ``out`` absent or empty:
    the one aside holding a whole result of ``command`` is renamed back, so this run replaces it as usual (and
    restores it if it fails). Killed while removing the earlier result after its own was recorded complete, it
    left a part of that aside: with ``out`` a whole result of ``command``, the asides that still hold a record of
    ``command`` are older results and are removed. Anything else (a half-written ``out``, an aside of another
    command or without a record, a user's folder of a similar name) is left alone; a refusal names such an aside.
    """
    asides = _left_aside(out)
    if not asides or out.is_symlink():
        return
    try:
        if not out.exists() or (out.is_dir() and not any(out.iterdir())):
            earlier = [path for path in asides if _whole(path, command)]
            if len(earlier) == 1:
                if out.exists():
                    out.rmdir()
                earlier[0].rename(out)
                log.warning("%s: put back the earlier result that a killed run had set aside in %s", out, earlier[0])
        elif out.is_dir() and _whole(out, command):
            for path in asides:
                if _recorded(path, command) is not None:
                    shutil.rmtree(path, ignore_errors=True)
                    log.warning("%s: removed %s, an earlier result a killed run had not finished removing", out, path)
    except OSError as exc:  # nothing is lost: the aside stays where it is, and a refusal names it
        log.warning("%s: could not undo what a killed run left (%s)", out, exc)


def set_aside(out: Path, command: str, inputs: Iterable[str | Path] = (), what: str = "--out") -> Aside:
    """Move an earlier result of ``command`` in ``out`` to a hidden sibling, after checking that it may be moved.

    Args:
        out: the results folder.
        command: the command as the command line spells it (``sdmnet eval``): only its own folders are replaced.
        inputs: paths the run reads; none that exists may lie inside a folder that is set aside.
        what: how the messages name ``out`` (``--out``; the Python calls: ``out``).

    Raises:
        OutputPathError: ``out`` holds anything that is not one earlier run of ``command``, is a symbolic link, the
            working folder or one above it, holds one of ``inputs``, or cannot be renamed (one line), before
            anything is moved.
    """

    def refuse(why: str) -> OutputPathError:
        earlier = _left_aside(out)
        note = ""
        if earlier:
            note = (
                f"; an earlier result set aside by a run that was killed is in {earlier[0]} (if {out} is only what "
                "that run began, remove it and rename the earlier result back)"
            )
        return OutputPathError(f"{what} {out}: {why}{note}")

    if not out.is_dir() or not any(out.iterdir()):
        return Aside(out, None, out.is_dir())
    if out.is_symlink():
        raise refuse(f"is a link to {out.resolve()}; allowed: the folder itself (give that path)")
    where = out.resolve()
    if where in (Path.cwd(), *Path.cwd().parents):  # moving it would move the working folder with it
        raise refuse("is the working folder or one above it; allowed: a folder of its own")
    files, others = _entries(out)
    recorded = _recorded(out, command)
    if recorded is None:
        example = sorted(files | others)[0] if files | others else RECORD_FILE
        raise refuse(
            f"holds files that no earlier run of this command wrote there (e.g. {example}); allowed: a new or empty "
            "folder, or an earlier --out of the same command, which is then replaced whole",
        )
    folders = {parent.as_posix() for f in recorded for parent in Path(f).parents if parent != Path(".")}
    foreign = sorted((files - recorded) | (others - folders))
    if foreign:
        raise refuse(f"holds {foreign[0]}, which its earlier run did not write; move it out, or use a new --out")
    for path in inputs:
        if Path(path).exists() and Path(path).resolve().is_relative_to(where):
            raise refuse(f"holds {path}, an input of this run; allowed: inputs outside the folder it replaces")
    aside = out.with_name(f".{out.name}{ASIDE_TAG}{secrets.token_hex(3)}")
    try:
        out.rename(aside)
    except OSError as exc:
        raise refuse(
            f"cannot be set aside while the run replaces it ({exc.strerror or exc}: a mount point, or a parent "
            "folder that is not writable); allowed: a new folder, or empty this one first",
        ) from None
    return Aside(out, aside, True)


def restore(aside: Aside) -> None:
    """After a failed or interrupted run: remove what it wrote and put ``out`` back as it was before the run."""
    out = aside.out
    if aside.path is not None or not aside.existed:
        if out.is_dir() and not out.is_symlink():
            shutil.rmtree(out, ignore_errors=True)
    elif out.is_dir():  # an empty folder: empty again
        for child in out.iterdir():
            if child.is_dir() and not child.is_symlink():
                shutil.rmtree(child, ignore_errors=True)
            else:
                child.unlink()
    if aside.path is not None:
        aside.path.rename(out)


def finish(aside: Aside, command: str) -> None:
    """After a complete run: record what ``out`` now holds, then remove the earlier result."""
    if aside.out.is_dir():
        write_record(aside.out, command)
    if aside.path is not None:
        shutil.rmtree(aside.path, ignore_errors=True)
        if aside.path.exists():
            log.warning("%s: the earlier result could not be removed completely; remove it by hand", aside.path)


@contextmanager
def replaced(out: str | Path, command: str, what: str = "out") -> Iterator[Path]:
    """``with replaced(out, "sdmnet eval"):`` the Python calls' form of what the command line does around a
    command (:func:`set_aside`, then :func:`finish`, or :func:`restore` on any exception); ``out`` must be a
    non-empty path (:func:`given_path`), so that None or ``""`` is one line rather than a TypeError or ``.``."""
    out = given_path(out, what, "a folder path")
    recover(out, command)
    aside = set_aside(out, command, what=what)
    try:
        yield out
    except BaseException:
        restore(aside)
        raise
    finish(aside, command)


__all__ = [
    "RECORD_FILE",
    "Aside",
    "finish",
    "recorded_command",
    "recover",
    "replaced",
    "restore",
    "set_aside",
    "write_record",
]
