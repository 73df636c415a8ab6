"""Content hashes of stereo pairs: what a pair *is*, whatever it is called or however it is encoded.

A pair's hash is the SHA-256 of both views' decoded pixels (their dtype, shape and bytes, left then right), so
a PNG written again at another compression level, or copied under another name or into another split, hashes
the same, while a pair differing in one pixel does not. Provenance checks (which pairs a checkpoint trained on,
whether a scored pair was among them, which split SGBM was tuned on) compare these hashes, never names.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from render.formats.images import read_png


class PairLike(Protocol):
    """What :func:`pair_records` reads of a pair (:class:`sdmnet.data.layouts.PairRef` is one): its name and views."""

    @property
    def name(self) -> str: ...

    @property
    def left(self) -> str | Path: ...

    @property
    def right(self) -> str | Path: ...


def pixels_digest(image: np.ndarray, digest: hashlib._Hash | None = None) -> hashlib._Hash:
    """Feed one decoded image (dtype, shape, then C-order bytes) into ``digest`` (a new SHA-256 if None)."""
    digest = digest if digest is not None else hashlib.sha256()
    array = np.ascontiguousarray(image)
    digest.update(f"{array.dtype.str}{array.shape}".encode())
    digest.update(array.tobytes())
    return digest


def pair_hash(left: str | Path, right: str | Path) -> str:
    """The SHA-256 (hex) of a pair's decoded pixels, left view then right view."""
    digest = pixels_digest(read_png(left))
    return pixels_digest(read_png(right), digest).hexdigest()


def _file_state(path: str | Path) -> tuple[str, int, int]:
    stat = os.stat(path)
    return (os.fspath(path), stat.st_mtime_ns, stat.st_size)


class PairHasher:
    """:func:`pair_hash` of pairs, each read once per hasher: cached by both views' path, modification time and
    size, so a file written again in between is read again."""

    def __init__(self) -> None:
        self._cache: dict[tuple, str] = {}

    def __call__(self, ref: PairLike) -> str:
        """The content hash of one pair."""
        key = (_file_state(ref.left), _file_state(ref.right))
        if key not in self._cache:
            self._cache[key] = pair_hash(ref.left, ref.right)
        return self._cache[key]


@dataclass(frozen=True)
class PairRecord:
    """One pair as provenance records it: its name, the split it was listed under and its content hash."""

    name: str
    split: str
    sha256: str

    def as_dict(self) -> dict[str, str]:
        """The JSON form (``config.json``, checkpoints, ``comparison.json``)."""
        return {"name": self.name, "split": self.split, "sha256": self.sha256}

    @classmethod
    def from_dict(cls, data: dict[str, str]) -> PairRecord:
        """The inverse of :meth:`as_dict`."""
        return cls(str(data["name"]), str(data["split"]), str(data["sha256"]))


def pair_records(refs: Iterable[PairLike], split: str) -> list[PairRecord]:
    """The :class:`PairRecord` of each pair (reads every image once)."""
    return [PairRecord(ref.name, split, pair_hash(ref.left, ref.right)) for ref in refs]


def set_hash(hashes: Iterable[str]) -> str:
    """One SHA-256 over a set of pair hashes (order-free): names a split's content in one string."""
    digest = hashlib.sha256()
    for value in sorted(hashes):
        digest.update(value.encode())
    return digest.hexdigest()


__all__ = ["PairHasher", "PairLike", "PairRecord", "pair_hash", "pair_records", "pixels_digest", "set_hash"]
