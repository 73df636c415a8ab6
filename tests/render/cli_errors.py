"""The shared check of the CLI error tables: bad input gives one line on stderr, exit 2, and leaves nothing.

Each table (``tests/phantom/test_cli.py``, ``tests/render/test_cli.py``, ``tests/sdmnet/cli/test_errors.py``)
runs its commands in-process through ``main(argv)``, a few also as a real process, on each kind of bad input that
applies: missing and unreadable files, damaged images and labels, out-of-range numbers, unknown names, an output
path under a regular file (tests run as root, where ``chmod`` does not stop writes). Each must print exactly one
line, ``PROG[ COMMAND]: error: ...``, holding the facts the case names (the file, the key, the value, the allowed
range), exit with 2, and leave the work folder and the inputs as they were.
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def truncate(path: Path, keep: float = 0.5) -> None:
    """Cut a file to ``keep`` of its bytes (a damaged download)."""
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


def common_inputs(root: Path) -> dict[str, Path]:
    """The bad inputs every table uses: an empty folder, a regular file, a broken TOML, a number too big for int64."""
    paths = {"empty": root / "empty", "file": root / "notes.txt", "bad_toml": root / "bad.toml"}
    paths["empty"].mkdir()
    paths["file"].write_text("a regular file\n")
    paths["bad_toml"].write_text('[phantom]\nscene = "acrylic"\n[phantom.vessels\ncount = ')
    paths["huge"] = Path(str(2**70))  # only its text is used
    return paths


def files_under(folder: Path) -> list[str]:
    """Every path under ``folder``, relative to it, sorted."""
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def console(module: str, argv: Sequence[str], cwd: Path) -> subprocess.CompletedProcess:
    """Run a CLI as a real process (``python -m MODULE``) with this tree on the path."""
    env = {"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"}
    return subprocess.run(
        [sys.executable, "-m", module, *argv], capture_output=True, text=True, cwd=cwd, env=env, timeout=120
    )


def check_one_line_error(
    main: Callable[[list[str]], int],
    prog: str,
    line: str,
    facts: Sequence[str],
    world: dict[str, str],
    work: Path,
    capsys: pytest.CaptureFixture,
    *,
    module: str | None = None,
) -> str:
    """Run ``PROG LINE`` in ``work`` and check the one error line; returns it.

    ``line`` and ``facts`` may hold ``{placeholders}``: the inputs of ``world``, ``{out}`` (a new path in ``work``),
    ``{missing}`` (a path that does not exist) and ``{blank}`` (an empty argument, ``''`` on a shell's line).
    With ``module`` the command also runs as a real process (``python -m MODULE``): the same one line and exit 2
    on the console, and the traceback only with ``--debug``.
    """
    names = {**world, "out": str(work / "out"), "missing": str(work / "missing"), "blank": ""}
    argv = [part.format(**names) for part in line.split()]
    before = {name: files_under(Path(path)) for name, path in world.items() if Path(path).is_dir()}
    code = main(argv)
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert "Traceback" not in err, err
    assert code == 2 and len(lines) == 1, err
    assert lines[0].startswith(prog) and ": error: " in lines[0], lines[0]
    missing = [fact.format(**names) for fact in facts if fact.format(**names) not in lines[0]]
    assert missing == [], lines[0]
    assert files_under(work) == [], files_under(work)  # no partial output
    assert {name: files_under(Path(path)) for name, path in world.items() if Path(path).is_dir()} == before
    if module is not None:
        proc = console(module, argv, work)
        assert proc.returncode == 2 and proc.stderr.strip().splitlines() == lines, proc.stderr
        assert files_under(work) == []
        debug = console(module, ["--debug", *argv], work)  # the traceback, only when asked for
        assert debug.returncode != 0 and "Traceback" in debug.stderr, debug.stderr
    print(f"{prog} | {line} | {lines[0]}")  # the table of the closing note (pytest -rP shows it)
    return lines[0]


def check_case(
    main: Callable[[list[str]], int],
    prog: str,
    line: str,
    facts: Sequence[str],
    world: dict[str, str],
    tmp_path: Path,
    capsys: pytest.CaptureFixture,
    monkeypatch: pytest.MonkeyPatch,
    *,
    console_lines: set[str],
    module: str,
) -> str:
    """One case of a CLI's error table, run from a fresh working folder (``module`` runs it as a process too when
    ``line`` is in ``console_lines``); see :func:`check_one_line_error`."""
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    return check_one_line_error(
        main, prog, line, facts, world, work, capsys, module=module if line in console_lines else None
    )
