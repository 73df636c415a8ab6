"""The autocast precision of a run: ``precision = "auto"`` takes bfloat16 only where the hardware computes it.

bfloat16 autocast pays on devices with bfloat16 arithmetic: CPUs with AMX or AVX512-BF16 (oneDNN's bfloat16
kernels), CUDA GPUs that report native bfloat16. On other CPUs with AVX-512, oneDNN still accepts bfloat16 but
converts through float32, and PyTorch's own bfloat16 kernels (batch norm, the 3D transposed convolutions at batch
1) run scalar code, so there a bfloat16 step is slower than a float32 one (``sdmnet bench --precision float32
bfloat16`` times both on a machine).

``auto`` resolves once per run, when training starts on its device; the checkpoint stores the concrete value, so
evaluation and a resumed run use the precision the weights were trained at.

float32 means IEEE float32 on every device: PyTorch lets cuDNN run float32 convolutions in TF32 (10 of float32's
23 mantissa bits) on GPUs of compute capability 8.0 and newer unless ``torch.backends.cudnn.allow_tf32`` is
turned off, and :func:`exact_float32` turns it off for a run on CUDA.
"""

from __future__ import annotations

import functools
import logging
from pathlib import Path

import torch

from sdmnet.config import PRECISION_CHOICES

log = logging.getLogger("veinstereo.sdmnet")

PRECISIONS = tuple(p for p in PRECISION_CHOICES if p != "auto")
CPUINFO = Path("/proc/cpuinfo")


def _cpuinfo_flags(path: Path | None = None) -> set[str]:
    """The CPU flags the kernel lists in ``path`` (default ``/proc/cpuinfo``; an empty set where there is none)."""
    try:
        text = (path or CPUINFO).read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.partition(":")[2].split())
    return set()


@functools.lru_cache(maxsize=1)
def cpu_bfloat16_units() -> tuple[str, ...]:
    """The bfloat16 units of this CPU that oneDNN uses: ``("AMX", "AVX512-BF16")``, one of them, or ``()``.

    PyTorch's own CPU capability query when it has one (``torch.cpu._is_amx_tile_supported``,
    ``_is_avx512_bf16_supported``), else the kernel's ``/proc/cpuinfo`` flags.
    """
    amx = getattr(torch.cpu, "_is_amx_tile_supported", None)
    avx = getattr(torch.cpu, "_is_avx512_bf16_supported", None)
    if amx is not None and avx is not None:
        found = {"amx_tile": bool(amx()), "avx512_bf16": bool(avx())}
    else:
        flags = _cpuinfo_flags()
        found = {"amx_tile": "amx_tile" in flags and "amx_bf16" in flags, "avx512_bf16": "avx512_bf16" in flags}
    return tuple(name for key, name in (("amx_tile", "AMX"), ("avx512_bf16", "AVX512-BF16")) if found[key])


def native_bfloat16(device: torch.device | str) -> tuple[bool, str]:
    """Whether ``device`` computes bfloat16 natively, and a phrase that says why (for the log)."""
    dev = torch.device(device)
    if dev.type == "cuda":
        name = torch.cuda.get_device_name(dev)
        if torch.cuda.is_bf16_supported(including_emulation=False):
            return True, f"{name} has bfloat16 arithmetic"
        return False, f"{name} emulates bfloat16"
    if dev.type != "cpu":
        return False, f"no bfloat16 check for device type '{dev.type}'"
    units = cpu_bfloat16_units()
    if units:
        return True, f"this CPU has {' and '.join(units)}"
    return False, "this CPU has neither AMX nor AVX512-BF16: bfloat16 would be emulated through float32"


def resolve_precision(precision: str, device: torch.device | str) -> str:
    """``float32`` or ``bfloat16``: the value itself, or for ``auto`` bfloat16 exactly where it is native.

    Raises:
        ValueError: a value outside :data:`PRECISION_CHOICES`.
    """
    if precision in PRECISIONS:
        return precision
    if precision != "auto":
        raise ValueError(f"precision {precision!r}: allowed {', '.join(PRECISION_CHOICES)}")
    return "bfloat16" if native_bfloat16(device)[0] else "float32"


def autocast(precision: str, device_type: str) -> torch.autocast:
    """bfloat16 autocast on ``device_type`` when ``precision`` resolves to bfloat16 there, else a disabled one."""
    enabled = resolve_precision(precision, device_type) == "bfloat16"
    return torch.autocast(device_type, dtype=torch.bfloat16, enabled=enabled)


def exact_float32(device: torch.device | str) -> bool:
    """Make what runs in float32 on ``device`` IEEE float32 for this process; True where that changed a setting.

    On CUDA, cuDNN's float32 convolutions (``torch.backends.cudnn.allow_tf32``, on by PyTorch's default) and
    float32 matrix products (``torch.backends.cuda.matmul.allow_tf32``) may otherwise use TF32 tensor cores on GPUs
    of compute capability 8.0 and newer, and a float32 run would neither match the CPU's to float rounding nor be
    the precision its config names. The settings are the process's: the backward pass runs outside any context a
    forward pass could open. bfloat16 autocast is not affected (its convolutions run in bfloat16). On the CPU
    there is nothing to change.
    """
    if torch.device(device).type != "cuda":
        return False
    changed = torch.backends.cudnn.allow_tf32 or torch.backends.cuda.matmul.allow_tf32
    torch.backends.cudnn.allow_tf32 = False
    torch.backends.cuda.matmul.allow_tf32 = False
    if changed:
        log.info("%s: TF32 off, float32 convolutions and matrix products in IEEE float32", device)
    return bool(changed)


__all__ = [
    "PRECISIONS",
    "PRECISION_CHOICES",
    "autocast",
    "cpu_bfloat16_units",
    "exact_float32",
    "native_bfloat16",
    "resolve_precision",
]
