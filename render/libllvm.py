"""Find a libLLVM for Dr.Jit and choose Mitsuba's variant, without importing Dr.Jit or Mitsuba.

``llvm_ad_mono`` where a usable libLLVM exists, else ``scalar_rgb``. Dr.Jit's LLVM backend aborts the whole
process (``Cannot select: fminimum``) with LLVM 15 and older, so the library is found and its version read BEFORE
Dr.Jit is imported. Order of the search:

1. ``DRJIT_LIBLLVM_PATH`` if it is set (the user's choice is respected, but its version is still checked);
2. ``/usr/lib/*-linux-gnu/libLLVM*.so*``, ``/usr/lib/llvm-*/lib/libLLVM*.so*``, ``/usr/lib64/libLLVM*.so*``,
   ``/usr/local/lib/libLLVM*.so*`` and the environment's own ``llvm/usr/lib/*-linux-gnu/libLLVM*.so*`` (where
   ``render/libllvm.sh`` unpacks Debian's package without root), newest version first, the system's first
   among equal versions.

The first library of version 16 or newer is exported as ``DRJIT_LIBLLVM_PATH`` so Dr.Jit loads exactly that one;
:func:`render.variant.set_variant` does that (:func:`export_libllvm`) before Mitsuba is first imported. A library
whose version cannot be read from its (resolved) file name is tried in a child process first. Where none is usable
the renderer falls back to ``scalar_rgb`` (there is no ``scalar_mono`` in the wheels) with equal RGB coefficients.
"""

from __future__ import annotations

import glob
import os
import re
import subprocess
import sys
import sysconfig
from dataclasses import dataclass
from functools import cache
from pathlib import Path

MONO_VARIANT = "llvm_ad_mono"
STARTUP_HOOK = "veinstereo-libllvm.pth"
FALLBACK_VARIANT = "scalar_rgb"
MIN_LLVM = 16
INSTALL_HINT = f"install libLLVM {MIN_LLVM} or newer (e.g. apt-get install libllvm19) or set DRJIT_LIBLLVM_PATH to it"
_PATTERNS = (
    "/usr/lib/*-linux-gnu/libLLVM*.so*",
    "/usr/lib/llvm-*/lib/libLLVM*.so*",
    "/usr/lib64/libLLVM*.so*",
    "/usr/local/lib/libLLVM*.so*",
)


@dataclass(frozen=True)
class VariantChoice:
    """The chosen variant, the libLLVM it uses (or None) and why."""

    variant: str
    libllvm: str | None
    llvm_major: int | None
    reason: str

    @property
    def is_mono(self) -> bool:
        """True for a monochrome variant (one channel); False for the RGB fallback (three equal channels)."""
        return "mono" in self.variant


def llvm_major_version(path: str | Path) -> int | None:
    """The LLVM major version a library's file name (or the file it links to) carries, e.g. 19; None if unknown."""
    for name in (Path(path).name, Path(os.path.realpath(path)).name, str(path)):
        match = re.search(r"libLLVM-(\d+)", name) or re.search(r"libLLVM\.so\.(\d+)", name)
        if match is None:
            match = re.search(r"llvm-(\d+)", name)
        if match is not None:
            return int(match.group(1))
    return None


def local_llvm_dir() -> Path:
    """The folder of this environment where ``render/libllvm.sh`` unpacks libLLVM without root: ``sys.prefix/llvm``."""
    return Path(sys.prefix) / "llvm"


def candidate_libraries() -> list[str]:
    """libLLVM files found on the system and in :func:`local_llvm_dir`, highest version first (unknown last)."""
    found: dict[str, int] = {}
    for pattern in (*_PATTERNS, str(local_llvm_dir() / "usr/lib/*-linux-gnu/libLLVM*.so*")):
        for path in glob.glob(pattern):
            if os.path.isfile(path):
                found[path] = llvm_major_version(path) or -1
    local = str(local_llvm_dir()) + os.sep
    return sorted(found, key=lambda p: (-found[p], p.startswith(local), len(p)))


def renders_with(path: str) -> bool:
    """Load ``llvm_ad_mono`` with ``path`` and evaluate one kernel in a child process (a crash there is harmless)."""
    code = "import drjit as dr, mitsuba as mi; mi.set_variant('llvm_ad_mono'); dr.eval(dr.minimum(mi.Float(1, 2), 1.5))"
    env = dict(os.environ, DRJIT_LIBLLVM_PATH=path)
    try:
        result = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return result.returncode == 0


def find_libllvm() -> tuple[str | None, int | None, str]:
    """A usable libLLVM (>= 16) as (path, major version, reason); (None, None, why not) if there is none."""
    env_path = os.environ.get("DRJIT_LIBLLVM_PATH")
    candidates = [env_path] if env_path else candidate_libraries()
    if env_path and not os.path.isfile(env_path):
        return None, None, f"DRJIT_LIBLLVM_PATH={env_path} does not exist"
    rejected = []
    for path in candidates:
        major = llvm_major_version(path)
        if major is None:
            if renders_with(path):
                return path, None, f"{path} (version unknown, probe passed)"
            rejected.append(f"{path} (probe failed)")
        elif major >= MIN_LLVM:
            return path, major, f"{path} (LLVM {major})"
        else:
            rejected.append(f"{Path(path).name} is LLVM {major}")
    if not candidates:
        return None, None, "no libLLVM found"
    return None, None, "only unusable libLLVM found: " + ", ".join(rejected)


@cache
def choose_variant() -> VariantChoice:
    """Decide the variant without importing Mitsuba (cached for the process)."""
    path, major, reason = find_libllvm()
    if path is None:
        return VariantChoice(FALLBACK_VARIANT, None, None, reason)
    return VariantChoice(MONO_VARIANT, path, major, reason)


def report_line(choice: VariantChoice) -> str:
    """One line on the variant a test run renders with, and, on the fallback, why and what to install.

    The render tests pass on the ``scalar_rgb`` fallback too, but its images are not ``llvm_ad_mono``'s (other
    samples) and it is slower, so a run there says so.
    """
    if choice.variant != FALLBACK_VARIANT:
        return f"render: Mitsuba variant {choice.variant}, {choice.reason}"
    return (
        f"render: Mitsuba variant {FALLBACK_VARIANT} (fallback: {choice.reason}); its images are not "
        f"{MONO_VARIANT}'s and it is slower: {INSTALL_HINT}"
    )


def export_libllvm() -> VariantChoice:
    """Export the chosen libLLVM as ``DRJIT_LIBLLVM_PATH`` (nothing on the fallback) and return the choice.

    Dr.Jit reads the variable when it is imported, and finds only the system's libraries by itself (not a copy in
    :func:`local_llvm_dir`), so :func:`render.variant.set_variant` runs this before it imports Mitsuba, and every
    module of ``render`` sets the variant before it imports Mitsuba or Dr.Jit. It imports neither of them.
    """
    choice = choose_variant()
    if choice.libllvm is not None:
        os.environ["DRJIT_LIBLLVM_PATH"] = choice.libllvm
    return choice


def startup_hook_line(path: str) -> str:
    """The line of :data:`STARTUP_HOOK`: at interpreter start, ``DRJIT_LIBLLVM_PATH=path`` unless the variable is
    already set or ``path`` is gone. Python's ``site`` runs a ``.pth`` line that begins with ``import``."""
    return (
        f"import os; p = {path!r}; os.path.isfile(p) and 'DRJIT_LIBLLVM_PATH' not in os.environ"
        " and os.environ.update(DRJIT_LIBLLVM_PATH=p)\n"
    )


def sync_startup_hook(chosen: str | None, site_dir: str | Path | None = None) -> Path | None:
    """Write :data:`STARTUP_HOOK` into the environment's site-packages if ``chosen`` lies in :func:`local_llvm_dir`,
    else remove it; the file written, or None.

    Dr.Jit finds a copy in :func:`local_llvm_dir` only through ``DRJIT_LIBLLVM_PATH``. The renderer sets it before
    it imports Mitsuba (:func:`export_libllvm`), but a user's script may import ``mitsuba`` first: the hook sets it
    for every Python of the environment. ``render/libllvm.sh`` removes it before it chooses and writes it after
    (atomically).
    """
    hook = Path(site_dir or sysconfig.get_paths()["purelib"]) / STARTUP_HOOK
    if chosen is None or not chosen.startswith(str(local_llvm_dir()) + os.sep):
        hook.unlink(missing_ok=True)
        return None
    tmp = hook.with_name(hook.name + ".tmp")  # not a .pth until renamed, so never read half-written
    tmp.write_text(startup_hook_line(chosen))
    tmp.replace(hook)
    return hook
