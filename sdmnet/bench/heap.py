"""What the C heap does with freed memory while a network runs: keep it for reuse, or hand it back.

glibc's malloc serves each block above its mmap threshold (128 KiB at first, at most 32 MiB) with a mapping of
its own and unmaps it on free, and gives the heap's free top back to the system past 128 KiB. A step of a
network allocates and frees the same large tensors every time, so under that policy every step asks the kernel
for fresh pages again, and the kernel zeroes each one on its first touch: system time and page faults that grow
with a network's largest transient tensors, not with its arithmetic, so they charge two networks unequally.

``keep`` tells glibc to serve every block from its heap (``mallopt(M_MMAP_MAX, 0)``) and never to trim it on
its own (``M_TRIM_THRESHOLD`` at its maximum), so a step reuses the blocks the step before freed, as a caching
allocator does; the arithmetic and the results are the same. It costs memory: glibc reuses a freed block only
after a few steps of growth, and the resident set then stays at its high-water mark, above ``system``'s peak.
``sdmnet bench`` times both networks under ``keep`` unless told otherwise, so that its ratio compares the
networks, not what glibc's policy charges each; ``sdmnet train`` runs under ``system`` (a little slower, less
memory). Elsewhere than glibc (macOS, musl) both are the system's policy.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging

log = logging.getLogger("veinstereo.sdmnet")

HEAP_POLICIES = ("keep", "system")
M_TRIM_THRESHOLD = -1  # glibc <malloc.h>
M_MMAP_MAX = -4
INT_MAX = 2**31 - 1


def _glibc() -> ctypes.CDLL | None:
    """glibc, when this process runs on it (``gnu_get_libc_version`` is glibc's own); else None."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.gnu_get_libc_version  # noqa: B018 (an AttributeError off glibc)
    except (OSError, AttributeError):
        return None
    return libc


def set_heap_policy(policy: str) -> str:
    """Apply ``policy`` (:data:`HEAP_POLICIES`) to this process's heap from now on; returns what took effect.

    ``keep`` cannot be undone in the same process (blocks already taken stay in the heap), so a comparison of
    the two policies runs each in a fresh process, as ``sdmnet bench --heap keep system`` does.
    """
    if policy not in HEAP_POLICIES:
        raise ValueError(f"heap policy {policy!r}: allowed {', '.join(HEAP_POLICIES)}")
    if policy == "system":
        return "system"
    libc = _glibc()
    if libc is None or not (libc.mallopt(M_MMAP_MAX, 0) and libc.mallopt(M_TRIM_THRESHOLD, INT_MAX)):
        log.info("heap: freed memory is the system's to keep or return (no glibc mallopt here)")
        return "system"
    return "keep"


def trim_heap() -> None:
    """Give the heap's free pages back to the system now (glibc ``malloc_trim(0)``, under either policy)."""
    libc = _glibc()
    if libc is not None:
        libc.malloc_trim(0)
