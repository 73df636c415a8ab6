"""The torch device a command names: shared by training, scoring and benchmarks, so each checks it the same way.

``--device`` takes ``cpu``, ``cuda`` or ``cuda:N``; a CUDA device on a machine without CUDA, or any other name,
is a one-line :class:`~phantom.common.config.UserError` before any work starts.
"""

from __future__ import annotations

import torch

from phantom.common.config import UserError

DEVICE_NAMES = "cpu, cuda, cuda:N"


def resolve_device(name: str) -> torch.device:
    """``cpu``, ``cuda`` or ``cuda:N``; CUDA that is not there is a one-line error."""
    if not isinstance(name, str):
        raise UserError(f"device = {name!r}: allowed: {DEVICE_NAMES} (a str)")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise UserError(f"--device {name}: CUDA is not available on this machine (use --device cpu)")
    if not (name == "cpu" or name.startswith("cuda")):
        raise UserError(f"--device {name}: allowed: {DEVICE_NAMES}")
    return torch.device(name)
