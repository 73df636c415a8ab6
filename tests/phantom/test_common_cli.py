"""The shared CLI plumbing of ``phantom.common.cli``: typed ranges, the one-line error text, the help's defaults.

The commands' own error tables live beside each package: ``tests/phantom/test_cli.py``,
``tests/render/test_cli.py`` and ``tests/sdmnet/cli/test_errors.py``.
"""

from __future__ import annotations

import argparse
import re

import pytest

from phantom.common.cli import error_text, float_range, int_range


def test_typed_ranges_and_error_text() -> None:
    seed = int_range(0)
    assert seed("7") == 7
    with pytest.raises(argparse.ArgumentTypeError) as caught:
        seed("-5")
    assert all(fact in str(caught.value) for fact in ("-5", "out of range", ">= 0")), caught.value
    with pytest.raises(argparse.ArgumentTypeError, match="out of range"):
        seed(str(2**63))
    tol = float_range(0.0, 100.0)
    assert tol("2.5") == 2.5
    for bad in ("nan", "inf", "-0.1", "100.5"):
        with pytest.raises(argparse.ArgumentTypeError):
            tol(bad)
    assert error_text(OSError(28, "No space left on device", "/d/x")).startswith("/d/x: No space left on device")
    assert error_text(FileNotFoundError(2, "No such file or directory", "a.png")) == "a.png: No such file or directory"


def _every_parser(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    found = [parser]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                found += _every_parser(sub)
    return found


def test_every_option_states_one_default_in_help() -> None:
    import render.cli
    import sdmnet.cli

    parsers = _every_parser(render.cli.build_parser()) + _every_parser(sdmnet.cli.build_parser())
    assert len(parsers) > 20
    worded = required = 0
    for parser in parsers:
        text = " ".join(parser.format_help().split())
        assert not re.search(r"\(default: [^)]*\) \(default:", text), parser.prog
        for action in parser._actions:
            shown = action.help and " ".join(action.help.replace("%%", "%").split())
            if action.required and action.option_strings and shown:
                required += 1
                assert f"{shown} (default:" not in text, (parser.prog, action.dest)  # nothing to default to
            if shown and "(default:" in shown:
                worded += 1
                assert shown in text and f"{shown} (default:" not in text, (parser.prog, action.dest)
    assert worded >= 5  # the options whose help says its default in words, e.g. --threads (default: all cores)
    assert required >= 10  # e.g. sdmnet eval --out, vein-factory dataset --out
