"""Content hashes: independent of name and PNG encoding, sensitive to one pixel, equal to a hand SHA-256."""

import hashlib

import cv2
import numpy as np

from sdmnet.provenance import pair_hash, set_hash


def _write(path, image, level=3):
    assert cv2.imwrite(str(path), image, [cv2.IMWRITE_PNG_COMPRESSION, level])


def test_pair_hash_is_the_sha256_of_decoded_pixels(tmp_path):
    rng = np.random.default_rng(0)
    left = rng.integers(0, 65535, (6, 9), dtype=np.uint16)
    right = rng.integers(0, 65535, (6, 9), dtype=np.uint16)
    _write(tmp_path / "l.png", left)
    _write(tmp_path / "r.png", right)
    by_hand = hashlib.sha256()
    for image in (left, right):
        by_hand.update(f"{image.dtype.str}{image.shape}".encode())
        by_hand.update(image.tobytes())
    assert pair_hash(tmp_path / "l.png", tmp_path / "r.png") == by_hand.hexdigest()


def test_reencoded_copy_matches_and_one_pixel_does_not(tmp_path):
    ramp = np.add.outer(np.arange(48), np.arange(64)).astype(np.uint8)  # compressible, so levels differ
    left, right = ramp, ramp[:, ::-1].copy()
    _write(tmp_path / "l.png", left, level=0)
    _write(tmp_path / "r.png", right, level=0)
    _write(tmp_path / "other_l.png", left, level=9)
    _write(tmp_path / "other_r.png", right, level=9)
    assert (tmp_path / "l.png").stat().st_size != (tmp_path / "other_l.png").stat().st_size
    assert pair_hash(tmp_path / "l.png", tmp_path / "r.png") == pair_hash(
        tmp_path / "other_l.png", tmp_path / "other_r.png"
    )
    changed = right.copy()
    changed[20, 30] ^= 1
    _write(tmp_path / "c_r.png", changed)
    assert pair_hash(tmp_path / "l.png", tmp_path / "c_r.png") != pair_hash(tmp_path / "l.png", tmp_path / "r.png")
    # swapping the views is another pair
    assert pair_hash(tmp_path / "r.png", tmp_path / "l.png") != pair_hash(tmp_path / "l.png", tmp_path / "r.png")


def test_set_hash_ignores_order():
    assert set_hash(["b", "a", "c"]) == set_hash(["c", "b", "a"])
    assert set_hash(["a", "b"]) != set_hash(["a", "c"])
