"""Run a test of this suite again in a child process on Mitsuba's ``scalar_rgb`` fallback.

The child is pointed at a libLLVM that does not exist (``DRJIT_LIBLLVM_PATH``), so :mod:`render.libllvm` falls
back to ``scalar_rgb`` there whatever this machine has installed; its report header proves that it did.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from render.libllvm import FALLBACK_VARIANT, choose_variant

MISSING_LIBLLVM = "/nonexistent/libLLVM-99.so"
ROOT = Path(__file__).resolve().parents[2]


def rerun_on_fallback(test_file: str, name: str, timeout_s: float = 600.0) -> None:
    """Run ``test_file::name`` on the fallback; fail with the child's output unless it ran there and passed."""
    if choose_variant().variant == FALLBACK_VARIANT:
        pytest.skip("this run is on the fallback already: the test itself ran on it")
    env = dict(os.environ, DRJIT_LIBLLVM_PATH=MISSING_LIBLLVM)
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", f"{test_file}::{name}"]
    result = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout_s)
    output = result.stdout + result.stderr
    assert f"render: Mitsuba variant {FALLBACK_VARIANT} (fallback: DRJIT_LIBLLVM_PATH={MISSING_LIBLLVM}" in output
    assert result.returncode == 0, output[-4000:]
    assert "1 passed" in output, output[-4000:]
