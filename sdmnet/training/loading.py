"""Which loader feeds training: every pair decoded once in memory, or pairs streamed from disk on demand.

``memory`` (:class:`sdmnet.data.memory.StereoPairs`) decodes the training pairs up front; ``stream``
(:class:`sdmnet.data.loader.StreamingPairs`) reads them as batches need them, with bounded memory and optional
worker processes. ``auto`` picks ``memory`` when the pairs' float32 size, from the image headers, is under
:data:`MEMORY_LOADER_BYTES`. Both give the same batches for the same seed.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

from phantom.common.config import UserError
from sdmnet.data.loader import StreamingPairs
from sdmnet.data.memory import StereoPairs
from sdmnet.data.pairs import PairRef

log = logging.getLogger("veinstereo.sdmnet")

LOADERS = ("auto", "stream", "memory")
MEMORY_LOADER_BYTES = 2 * 1024**3  # ``auto`` decodes every pair up front below this float32 size


def check_loader(loader: str) -> None:
    """A one-line :class:`UserError` unless ``loader`` is one of :data:`LOADERS`."""
    if loader not in LOADERS:
        raise UserError(f"--loader {loader}: allowed: {', '.join(LOADERS)}")


def choose_loader(pairs: Sequence[PairRef], limit: int = MEMORY_LOADER_BYTES) -> str:
    """``memory`` when decoding every pair fits comfortably in memory, else ``stream`` (logged).

    Args:
        pairs: the training pairs, with their (H, W) from the image headers.
        limit: the float32 size in bytes (both views) below which the pairs are decoded up front.

    Returns:
        ``memory`` or ``stream``.
    """
    size = sum(2 * 4 * h * w for h, w in (ref.shape for ref in pairs))
    choice = "memory" if size < limit else "stream"
    log.info(
        "loader: %s (%d pairs, %.2f GiB as float32; in memory below %.2f GiB; --loader names one)",
        choice,
        len(pairs),
        size / 2**30,
        limit / 2**30,
    )
    return choice


def open_pairs(
    pairs: Sequence[PairRef], loader: str, cache_pairs: int, workers: int
) -> tuple[str, StreamingPairs | StereoPairs]:
    """The loader ``loader`` names (``auto`` resolved by :func:`choose_loader`) over ``pairs``, and its name.

    Args:
        pairs: the training pairs.
        loader: ``auto``, ``stream`` or ``memory`` (checked by :func:`check_loader`).
        cache_pairs: decoded pairs the streaming loader keeps per process.
        workers: worker processes of the streaming loader (0 = read in the training process).
    """
    name = choose_loader(pairs) if loader == "auto" else loader
    if name == "stream":
        return name, StreamingPairs(pairs, cache_pairs=cache_pairs, workers=workers)
    return name, StereoPairs(pairs)
