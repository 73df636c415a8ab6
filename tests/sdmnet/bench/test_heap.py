"""The C heap's policy for freed memory (:mod:`sdmnet.bench.heap`), checked by the page faults a fresh block costs.

A 64 MiB tensor is 16384 pages of 4 KiB. Under glibc's own policy it is a mapping of its own, unmapped when the
tensor is freed, so every next one faults all its pages in again (at least one fault per 2 MiB even where the
kernel hands out huge pages). Under ``keep`` the heap grows for a few tensors (glibc sorts a freed block into
its bins before it reuses it), then a new tensor takes a freed block and faults nothing, and the resident set
stops growing. Each policy runs in a fresh process, since ``keep`` cannot be undone.
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys

import pytest

from sdmnet.bench import heap

SCRIPT = """
import resource, sys
from sdmnet.bench.heap import set_heap_policy
applied = set_heap_policy(sys.argv[1])
import torch
faults = []
for _ in range(24):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    torch.ones(16 << 20, dtype=torch.float32)  # 64 MiB written, then freed
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
print(applied, *faults)
"""


def _faults(policy: str) -> tuple[str, list[int]]:
    done = subprocess.run([sys.executable, "-c", SCRIPT, policy], capture_output=True, text=True, check=True)
    applied, *faults = done.stdout.split()
    return applied, [int(f) for f in faults]


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="the policies differ only under glibc")
def test_keep_reuses_freed_blocks_where_the_system_policy_faults_them_in_again() -> None:
    pages = (64 << 20) // os.sysconf("SC_PAGE_SIZE")
    applied, system = _faults("system")
    assert applied == "system"
    assert min(system) >= (64 << 20) // (2 << 20)  # every new block faults again: at least once per 2 MiB
    assert max(system) <= pages + 64  # and never more than once per page (a few for Python's own objects)
    applied, keep = _faults("keep")
    assert applied == "keep"
    assert keep[0] == pytest.approx(system[0], rel=0.1)  # the first block is fresh memory either way
    grown = sum(f > pages // 2 for f in keep)  # blocks the heap grew by before it reused one
    assert 1 <= grown <= 12
    assert max(keep[-8:]) <= 16  # from then on a freed block is reused: no page of it faults again


def test_unknown_policy_and_a_libc_without_mallopt(monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(ValueError, match="heap policy 'trim': allowed keep, system"):
        heap.set_heap_policy("trim")
    monkeypatch.setattr(heap, "_glibc", lambda: None)
    assert heap.set_heap_policy("keep") == "system"
    assert heap.set_heap_policy("system") == "system"
