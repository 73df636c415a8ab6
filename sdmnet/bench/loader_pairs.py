"""The pairs ``sdmnet bench-loader`` generates (:mod:`sdmnet.bench.loader`), and what they cost before they exist.

:func:`write_pairs` writes them once into the work folder and records each file's size in its marker, so that a
later run keeps them only as they were written (:func:`check_kept_pairs`): a pair deleted or replaced by junk is
one line naming the folder, not a worker's traceback. :func:`check_loader_resources` refuses, before anything is
generated, pair counts whose in-memory measurement or files this machine cannot hold.
"""

from __future__ import annotations

import json
import tempfile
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


def available_memory() -> int:
    """Bytes of memory available to a new process here (``MemAvailable`` of ``/proc/meminfo``, else all of it)."""
    import os

    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


def _gib(size: float) -> str:
    return f"{size / 2**30:.1f} GiB"


def check_loader_resources(folder: Path | None, pair_counts: list[int], height: int, width: int) -> None:
    """Refuse, before anything is generated, pair counts this machine cannot hold in memory or on disk.

    The in-memory loader's measurement decodes every pair as float32 (``8 H W`` bytes per pair), and generating
    them draws one smooth texture of ``(H + N) x (W + 64)`` float64 values (about four such arrays at its peak):
    ``--pairs 1000000`` of KITTI's size asked for terabytes and reached 20 GB before writing a file. On disk each
    new pair takes up to ``2 H W`` bytes (8-bit PNG; these textures compress to about two thirds of that); pairs
    kept in ``folder`` take nothing more.

    Raises:
        UserError: one line naming ``--pairs``, the bytes needed, the bytes there are and the largest count allowed.
    """
    import shutil

    largest = max(pair_counts)
    per_pair, texture_row = 8 * height * width, 32 * (width + 64)
    loader, texture = largest * per_pair, (height + largest) * texture_row
    memory = available_memory()
    if max(loader, texture) > memory:
        allowed = max(0, min(memory // per_pair, memory // texture_row - height))
        what = "the in-memory loader holds every pair as float32" if loader >= texture else "generating them takes"
        raise UserError(
            f"--pairs {largest}: {what}, about {_gib(max(loader, texture))} for {largest} pairs of {width} x {height} "
            f"px, more than the {_gib(memory)} of memory available here; allowed: at most {allowed} pairs of this "
            "size (or a smaller --height / --width)"
        )
    where = folder if folder is not None else Path(tempfile.gettempdir())
    new = [
        n for n in pair_counts if folder is None or not pairs_marker(folder / f"pairs{n}", n, height, width).exists()
    ]
    disk = sum(new) * 2 * height * width
    existing = next(p for p in (where.absolute(), *where.absolute().parents) if p.exists())
    free = shutil.disk_usage(existing).free
    if disk > free:
        raise UserError(
            f"--pairs {' '.join(map(str, pair_counts))}: the {sum(new)} new pairs of {width} x {height} px take up to "
            f"{_gib(disk)} on disk in {existing}, which has {_gib(free)} free; allowed: fewer or smaller pairs, or "
            "--work on a larger disk"
        )
