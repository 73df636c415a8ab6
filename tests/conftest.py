"""Suite-wide hooks: a run on Mitsuba's fallback variant ends with a line that says so and what to install."""

from __future__ import annotations

import pytest

from render.libllvm import FALLBACK_VARIANT, choose_variant, report_line


def pytest_report_header() -> str:
    """The variant and the libLLVM it uses, or why the run falls back (without importing Mitsuba)."""
    return report_line(choose_variant())


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    """Repeat the fallback line after the results, where ``-q`` (as in test.sh) still shows it."""
    choice = choose_variant()
    if choice.variant == FALLBACK_VARIANT:
        terminalreporter.write_line(report_line(choice), yellow=True)
