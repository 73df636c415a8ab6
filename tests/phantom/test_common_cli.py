"""The shared CLI plumbing of ``phantom.common.cli``: typed ranges and the one-line error text.

The commands' own error tables live beside each package: ``tests/phantom/test_cli.py``,
``tests/render/test_cli.py`` and ``tests/sdmnet/cli/test_errors.py``.
"""

from __future__ import annotations

import argparse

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
