"""Training pairs for self-supervision: the left and right images of a dataset, nothing else.

Samples are read with ``render.formats.load_sample(path, labels=False)``, so the disparity, depth, vessel and
occlusion files are never even opened; a batch holds only the keys ``left`` and ``right``. Labels therefore
cannot reach the loss.

Crops are drawn from ``np.random.default_rng([seed, iteration, rank])``: the batch of an iteration depends on
nothing but those three numbers, which makes a resumed run see exactly the batches of an uninterrupted one and
gives every DDP process its own batches.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from phantom.common.config import DatasetError
from render.formats import SAMPLE_IMAGES, SAMPLE_LABELS, load_sample

BATCH_KEYS = ("left", "right")


def find_samples(root: str | Path, split: str = "train") -> list[Path]:
    """Sample folders of a dataset: ``root/split/*``, else ``root/*``, else ``root`` itself.

    A folder counts as a sample when it holds ``calib.txt`` or any image or label file of the format.

    Raises:
        DatasetError: when ``root`` does not exist or holds no sample folder.
    """
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: dataset folder not found")
    names = (*SAMPLE_IMAGES, *SAMPLE_LABELS, "calib.txt")

    def is_sample(folder: Path) -> bool:
        return any((folder / name).exists() for name in names)

    for base in (root / split, root):
        if base.is_dir():
            found = sorted(p for p in base.iterdir() if p.is_dir() and is_sample(p))
            if found:
                return found
    if is_sample(root):
        return [root]
    raise DatasetError(
        f"{root}: no stereo samples (folders with im0.png, im1.png, calib.txt) in {root / split} or {root}"
    )


class StereoPairs:
    """The image pairs of a dataset split, as float32 (H, W) arrays in [0, 1].

    Args:
        root: dataset folder (``root/train/NNNNN/`` as the factory writes it, or a folder of samples).
        split: the split to read when ``root/split`` exists.
    """

    def __init__(self, root: str | Path, split: str = "train") -> None:
        self.paths = find_samples(root, split)
        self.pairs: list[tuple[np.ndarray, np.ndarray]] = []
        for path in self.paths:
            for name in SAMPLE_IMAGES:
                if not (path / name).exists():
                    raise DatasetError(f"{path}: missing {name}; a training sample needs im0.png and im1.png")
            sample = load_sample(path, labels=False)
            self.pairs.append((sample.im0, sample.im1))
        shapes = {left.shape for left, _ in self.pairs}
        self.min_height = min(s[0] for s in shapes)
        self.min_width = min(s[1] for s in shapes)

    def __len__(self) -> int:
        return len(self.pairs)

    def crop_size(self, crop_height: int, crop_width: int) -> tuple[int, int]:
        """The crop actually used: the requested one, reduced to the smallest image of the split."""
        return min(crop_height, self.min_height), min(crop_width, self.min_width)

    def batch(
        self, iteration: int, *, seed: int, batch_size: int, crop: tuple[int, int], rank: int = 0
    ) -> dict[str, torch.Tensor]:
        """The training batch of one iteration: ``{'left': (B, 1, h, w), 'right': (B, 1, h, w)}`` float32.

        The same random window is cut from both views (a horizontal crop keeps the pair rectified and its
        disparities unchanged).
        """
        rng = np.random.default_rng([seed, iteration, rank])
        lefts, rights = [], []
        for _ in range(batch_size):
            left, right = self.pairs[int(rng.integers(len(self.pairs)))]
            h, w = crop
            y0 = int(rng.integers(0, left.shape[0] - h + 1))
            x0 = int(rng.integers(0, left.shape[1] - w + 1))
            lefts.append(left[y0 : y0 + h, x0 : x0 + w])
            rights.append(right[y0 : y0 + h, x0 : x0 + w])
        return {
            "left": torch.from_numpy(np.stack(lefts)[:, None].copy()),
            "right": torch.from_numpy(np.stack(rights)[:, None].copy()),
        }
