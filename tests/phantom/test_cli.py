"""``vein-factory phantom`` on bad input: one line on stderr naming the file, key or value, exit 2, nothing left.

The shared check is :func:`cli_errors.check_one_line_error`; the phantom command runs through the
``vein-factory`` console script.
"""

from __future__ import annotations

import pytest
from cli_errors import check_case, common_inputs

from render.cli import main

PROG = "vein-factory"


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """The inputs the table names, made once."""
    return {name: str(path) for name, path in common_inputs(tmp_path_factory.mktemp("inputs")).items()}


# (command line with {placeholders}, the facts the one error line must hold)
CASES: list[tuple[str, tuple[str, ...]]] = [
    ("phantom --scene nosuch --out {out}", ("nosuch", "not found", "scenes")),
    ("phantom --scene {bad_toml} --out {out}", ("{bad_toml}", "TOML", "line 3")),
    ("phantom --scene {empty} --out {out}", ("{empty}",)),
    ("phantom --scene acrylic --seed -5 --out {out}", ("--seed", "-5", ">= 0")),
    ("phantom --scene acrylic --seed {huge} --out {out}", ("--seed", "{huge}", "<= 9223372036854775807")),
    ("phantom --scene acrylic --seed 1.5 --out {out}", ("--seed", "'1.5'", "integer")),
    ("phantom --scene acrylic --out {file}/sub", ("--out {file}/sub", "{file} is a regular file")),
]
# These also run as real processes, to see the console's exit code and stderr, and the traceback with --debug.
CONSOLE = {"phantom --scene nosuch --out {out}"}


@pytest.mark.parametrize(
    ("line", "facts"), CASES, ids=[line.split(" -")[0] + f" {k}" for k, (line, _) in enumerate(CASES)]
)
def test_bad_input_is_one_line_exit_2_and_leaves_nothing(line, facts, world, tmp_path, capsys, monkeypatch) -> None:
    check_case(
        main, PROG, line, facts, world, tmp_path, capsys, monkeypatch, console_lines=CONSOLE, module="render.cli"
    )
