"""Training batches read on demand: worker processes decode the pairs of the next iterations, a small cache.

Memory is bounded whatever the number of pairs: the loader holds the list of pairs (paths and sizes, from
:func:`sdmnet.data.pairs.find_pairs`), at most ``cache_pairs`` decoded pairs per process, and ``prefetch`` batches
per worker in flight. The in-memory loader (:class:`sdmnet.data.memory.StereoPairs`) holds every pair as float32
instead (a 1242 x 375 KITTI pair is 3.7 MB, so 3000 pairs would need 11 GB).

Both loaders draw the batch of an iteration from ``np.random.default_rng([seed, iteration, rank])``
(:func:`crop_plan`) and build it with :func:`make_batch`, so they give bit-identical batches, whatever the
number of workers, and a resumed run sees exactly the batches of an uninterrupted one. The worker processes
come from ``torch.utils.data.DataLoader`` over the iteration numbers, which keeps their order.
"""

from __future__ import annotations

import abc
from collections import OrderedDict
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from phantom.common.config import UserError
from sdmnet.config import AugmentConfig
from sdmnet.data.augment import augment_pair
from sdmnet.data.pairs import PairRef

AUGMENT_STREAM = 1  # the augmentation's generator key, apart from the crop plan's
FLIP_STREAM = 2  # the row flips' generator key


@dataclass(frozen=True)
class BatchPlan:
    """How the batch of an iteration is drawn: seed, pairs per batch, crop (h, w) in px, rank, augmentation,
    and the chance ``flip_rows`` that a crop's two views are both turned upside down."""

    seed: int
    batch_size: int
    crop: tuple[int, int]
    rank: int = 0
    augment: AugmentConfig | None = None
    flip_rows: float = 0.0


def crop_plan(iteration: int, plan: BatchPlan, shapes: Sequence[tuple[int, int]]) -> list[tuple[int, int, int]]:
    """The (pair index, top row, left column) of every crop of one iteration's batch.

    Args:
        iteration: the iteration number.
        plan: seed, batch size, crop size and rank.
        shapes: (H, W) of every pair in px.
    """
    rng = np.random.default_rng([plan.seed, iteration, plan.rank])
    h, w = plan.crop
    picks = []
    for _ in range(plan.batch_size):
        index = int(rng.integers(len(shapes)))
        height, width = shapes[index]
        picks.append((index, int(rng.integers(0, height - h + 1)), int(rng.integers(0, width - w + 1))))
    return picks


def make_batch(
    iteration: int, plan: BatchPlan, shapes: Sequence[tuple[int, int]], pair: Callable[[int], tuple]
) -> dict[str, torch.Tensor]:
    """The batch of one iteration: ``{'left': (B, 1, h, w), 'right': (B, 1, h, w)}`` float32 in [0, 1].

    The same window is cut from both views (a crop keeps the pair rectified and its disparities unchanged),
    then, with chance ``plan.flip_rows``, both views are turned upside down, and then they are augmented when
    ``plan.augment`` is enabled. Reversing the rows of both views maps each epipolar line onto another row of
    both, so the flipped pair is rectified and its disparity map is the original's, rows reversed: a
    second, distinct scene (the tilt and the lighting mirrored top to bottom) with the same geometry of matching.
    Reversing the columns instead would need the views swapped, and the mirrored right view is already trained
    on (:mod:`sdmnet.nn.model`). The flips draw from their own generator, so the crops and the photometric draws
    of a run are those of a run without them.

    Args:
        iteration: the iteration number.
        plan: how the batch is drawn.
        shapes: (H, W) of every pair.
        pair: ``pair(index) -> (left, right)`` full (H, W) float32 views.
    """
    h, w = plan.crop
    rng = None
    if plan.augment is not None and plan.augment.enabled:
        rng = np.random.default_rng([plan.seed, iteration, plan.rank, AUGMENT_STREAM])
    flips = np.zeros(plan.batch_size)  # no generator per batch when the flips are off
    if plan.flip_rows > 0:
        flips = np.random.default_rng([plan.seed, iteration, plan.rank, FLIP_STREAM]).random(plan.batch_size)
    lefts, rights = [], []
    for k, (index, y0, x0) in enumerate(crop_plan(iteration, plan, shapes)):
        left, right = pair(index)
        left, right = left[y0 : y0 + h, x0 : x0 + w], right[y0 : y0 + h, x0 : x0 + w]
        if flips[k] < plan.flip_rows:
            left, right = left[::-1], right[::-1]
        if rng is not None:
            left, right = augment_pair(left, right, plan.augment, rng)
        lefts.append(left)
        rights.append(right)
    return {
        "left": torch.from_numpy(np.stack(lefts)[:, None].copy()),
        "right": torch.from_numpy(np.stack(rights)[:, None].copy()),
    }


class PairCache:
    """The last ``capacity`` decoded pairs of a list, least recently used out first."""

    def __init__(self, pairs: Sequence[PairRef], capacity: int) -> None:
        self.pairs = pairs
        self.capacity = capacity
        self.items: OrderedDict[int, tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self.reads = 0

    def __call__(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """The (left, right) float32 views of pair ``index``."""
        if index in self.items:
            self.items.move_to_end(index)
            return self.items[index]
        value = self.pairs[index].load_images()
        self.reads += 1
        if self.capacity > 0:
            self.items[index] = value
            while len(self.items) > self.capacity:
                self.items.popitem(last=False)
        return value

    def __getstate__(self) -> dict:
        """A copy sent to a worker starts empty (the decoded pairs stay here)."""
        return {"pairs": self.pairs, "capacity": self.capacity, "items": OrderedDict(), "reads": 0}


class _Iterations(torch.utils.data.Dataset):
    """Iterations ``start .. end - 1`` as a map-style dataset whose item ``k`` is the batch of ``start + k``."""

    def __init__(self, loader: StreamingPairs, plan: BatchPlan, start: int, end: int) -> None:
        self.loader, self.plan, self.start, self.end = loader, plan, start, end

    def __len__(self) -> int:
        return max(self.end - self.start, 0)

    def __getitem__(self, k: int) -> dict[str, torch.Tensor] | UserError:
        try:
            return self.loader.batch(self.start + k, self.plan)
        except UserError as exc:  # handed back as a value: DataLoader would re-raise it with the worker's traceback
            return exc


def _quiet_worker(_: int) -> None:
    """One thread per worker: the workers share the cores with the training step.

    The workers are spawned, not forked: a forked child inherits OpenCV's and OpenMP's thread pools without
    their threads, and OpenCV then waits for them forever (seen here with ``cv2.setNumThreads`` in a worker).
    """
    import cv2

    cv2.setNumThreads(1)
    torch.set_num_threads(1)


class PairSource(abc.ABC):
    """What both loaders share: the pairs' (H, W), the batch of an iteration, the batches of a range."""

    shapes: list[tuple[int, int]]

    @abc.abstractmethod
    def pair(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """The (left, right) (H, W) float32 views of pair ``index`` (each loader reads them its own way)."""

    def __len__(self) -> int:
        return len(self.shapes)

    @property
    def min_shape(self) -> tuple[int, int]:
        """The smallest (H, W) of the split."""
        return min(s[0] for s in self.shapes), min(s[1] for s in self.shapes)

    def batch(self, iteration: int, plan: BatchPlan) -> dict[str, torch.Tensor]:
        """The batch of one iteration, read in this process (see :func:`make_batch`)."""
        return make_batch(iteration, plan, self.shapes, self.pair)

    def batches(self, start: int, end: int, plan: BatchPlan) -> Iterator[dict[str, torch.Tensor]]:
        """The batches of iterations ``start .. end - 1`` in order."""
        return (self.batch(i, plan) for i in range(start, end))


class StreamingPairs(PairSource):
    """The pairs of a split, read on demand (see the module docstring).

    Args:
        pairs: the pairs (from :func:`sdmnet.data.pairs.find_pairs`, with their shapes).
        cache_pairs: decoded pairs kept per process.
        workers: worker processes of :meth:`batches` (0 reads in this process).
        prefetch: batches each worker prepares ahead.
    """

    def __init__(self, pairs: Sequence[PairRef], cache_pairs: int = 4, workers: int = 0, prefetch: int = 2) -> None:
        if not pairs:
            raise ValueError("no pairs to load")
        self.pairs = list(pairs)
        self.shapes = [p.shape for p in self.pairs]
        self.cache = PairCache(self.pairs, cache_pairs)
        self.workers = workers
        self.prefetch = prefetch

    def pair(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """Pair ``index`` from the cache, decoded on a miss."""
        return self.cache(index)

    def batches(self, start: int, end: int, plan: BatchPlan) -> Iterator[dict[str, torch.Tensor]]:
        """The batches of iterations ``start .. end - 1`` in order, prepared ahead by the worker processes."""
        if self.workers <= 0:
            return (self.batch(i, plan) for i in range(start, end))
        return self._from_workers(start, end, plan)

    def _from_workers(self, start: int, end: int, plan: BatchPlan) -> Iterator[dict[str, torch.Tensor]]:
        """The worker processes' batches; a bad file found by a worker is raised here as its one-line error."""
        loader = torch.utils.data.DataLoader(
            _Iterations(self, plan, start, end),
            batch_size=None,
            shuffle=False,
            num_workers=self.workers,
            prefetch_factor=self.prefetch,
            worker_init_fn=_quiet_worker,
            multiprocessing_context="spawn",
        )
        for batch in loader:
            if isinstance(batch, UserError):
                raise batch
            yield batch


__all__ = ["AUGMENT_STREAM", "BatchPlan", "PairCache", "PairSource", "StreamingPairs", "crop_plan", "make_batch"]
