"""Training pairs for self-supervision held in memory: the left and right images of a split, nothing else.

Pairs come from :func:`sdmnet.data.pairs.find_pairs` and are read with
:meth:`sdmnet.data.layouts.PairRef.load_images`, so the disparity, depth, vessel and occlusion files are never even
opened; a batch holds only the keys ``left`` and ``right``. Labels therefore cannot reach the loss.

This is the loader for small splits (every pair decoded once, kept as float32); :class:`sdmnet.data.loader.
StreamingPairs` reads on demand with bounded memory and gives the same batches (both draw them with
:func:`sdmnet.data.loader.crop_plan`: the batch of an iteration depends on nothing but the seed, the iteration
and the rank, which makes a resumed run see exactly the batches of an uninterrupted one and gives every DDP
process its own batches).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from sdmnet.data.loader import PairSource
from sdmnet.data.pairs import PairRef, find_pairs

BATCH_KEYS = ("left", "right")


class StereoPairs(PairSource):
    """The image pairs of a dataset split, as float32 (H, W) arrays in [0, 1], all in memory.

    Args:
        source: a dataset folder (any layout of :mod:`sdmnet.data.layouts`) or the pairs themselves.
        split: the split to read when ``source`` is a folder.
    """

    def __init__(self, source: str | Path | Sequence[PairRef], split: str = "train") -> None:
        self.refs = find_pairs(source, split).pairs if isinstance(source, str | Path) else list(source)
        self.pairs: list[tuple[np.ndarray, np.ndarray]] = [ref.load_images() for ref in self.refs]
        self.shapes = [left.shape for left, _ in self.pairs]

    def pair(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """Pair ``index``, decoded at construction."""
        return self.pairs[index]


def crop_size(shape: tuple[int, int], crop_height: int, crop_width: int) -> tuple[int, int]:
    """The crop actually used: the requested one, reduced to the smallest image (H, W) of the split."""
    return min(crop_height, shape[0]), min(crop_width, shape[1])


__all__ = ["BATCH_KEYS", "StereoPairs", "crop_size"]
