"""The pairs ``sdmnet bench-loader`` generates (:mod:`sdmnet.bench.loader`).

:func:`write_pairs` writes them once into the work folder and records each file's size in its marker, so that a
later run keeps them only as they were written (:func:`check_kept_pairs`): a pair deleted or replaced by junk is
one line naming the folder, not a worker's traceback.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from phantom.common.config import UserError


class DamagedPairsError(UserError):
    """The pairs an earlier run generated and kept in ``--work`` no longer read as it wrote them."""


def pairs_marker(root: Path, count: int, height: int, width: int, seed: int = 0) -> Path:
    """The file :func:`write_pairs` writes last into ``root``: the pairs are complete, with each file's size."""
    return root / f".pairs-{count}-{height}x{width}-{seed}"


def write_pairs(root: Path, count: int, height: int, width: int, seed: int = 0) -> Path:
    """``root/left`` and ``root/right`` with ``count`` generated 8-bit pairs (kept if already there).

    Kept pairs are checked against the marker's record of their files first (:func:`check_kept_pairs`).

    Raises:
        DamagedPairsError: kept pairs with a file missing or of another size than written.
    """
    from scipy.ndimage import gaussian_filter

    from render.formats import write_png

    marker = pairs_marker(root, count, height, width, seed)
    if marker.exists():
        check_kept_pairs(root, marker, count)
        return root
    rng = np.random.default_rng(seed)
    base = gaussian_filter(rng.uniform(size=(height + count, width + 64)), 2.0)
    base = np.rint(255 * (base - base.min()) / np.ptp(base)).astype(np.uint8)
    for k in range(count):
        view = base[k : k + height]
        write_png(root / "left" / f"{k:06d}.png", view[:, 16 : 16 + width])
        write_png(root / "right" / f"{k:06d}.png", view[:, 16 + 4 + k % 24 : 16 + 4 + k % 24 + width])
    sizes = {name: (root / name).stat().st_size for name in pair_files(count)}
    marker.write_text(json.dumps({"files": sizes}))
    return root


def pair_files(count: int) -> list[str]:
    """The files of ``count`` generated pairs, relative to their folder."""
    return [f"{view}/{k:06d}.png" for k in range(count) for view in ("left", "right")]


def check_kept_pairs(root: Path, marker: Path, count: int) -> None:
    """Refuse kept pairs that are not as :func:`write_pairs` left them: a file missing, or of another size (junk
    in its place, a truncated copy); a marker of an earlier version (empty) records no sizes, so there only the
    files' presence is checked. Cheap (no decoding), so that the workers never meet a damaged pair.

    Raises:
        DamagedPairsError: one line naming the folder, the first damaged file and how to generate them again.
    """
    try:
        sizes = json.loads(marker.read_text() or "{}").get("files", {})
    except (OSError, ValueError, AttributeError):
        sizes = {}
    for name in pair_files(count):
        file = root / name
        problem = None
        if not file.is_file():
            problem = "is missing"
        elif name in sizes and file.stat().st_size != sizes[name]:
            problem = f"has {file.stat().st_size} bytes, not the {sizes[name]} written"
        if problem:
            raise damaged(root, f"{file} {problem}")


def damaged(root: Path, why: str) -> DamagedPairsError:
    """The one line on damaged kept pairs, with how to generate them again."""
    return DamagedPairsError(
        f"--work: the generated pairs kept in {root} are damaged ({why}); remove {root} to generate them again, or "
        "give another --work"
    )
