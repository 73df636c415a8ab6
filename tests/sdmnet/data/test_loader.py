"""The streaming loader gives the in-memory loader's batches bit for bit, with workers, within its cache bound."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from sdm_synthetic import write_dataset
from tiny_model import tiny_config

from phantom.common.config import ConfigError
from render.formats import FormatError
from sdmnet.config import AugmentConfig, with_overrides
from sdmnet.data.augment import augment_pair
from sdmnet.data.loader import BatchPlan, StreamingPairs, make_batch
from sdmnet.data.memory import StereoPairs
from sdmnet.data.pairs import find_pairs
from sdmnet.training.loading import MEMORY_LOADER_BYTES, choose_loader
from sdmnet.training.train import Trainer


def test_streaming_batches_equal_in_memory_batches_with_and_without_workers(tmp_path: Path) -> None:
    refs = find_pairs(write_dataset(tmp_path / "data", n=5, height=32, width=64)).pairs
    plan = BatchPlan(seed=3, batch_size=3, crop=(16, 40), rank=1)
    memory = StereoPairs(refs)
    stream = StreamingPairs(refs, cache_pairs=2, workers=0)
    expected = [memory.batch(i, plan) for i in range(4, 12)]
    for got, want in zip(stream.batches(4, 12, plan), expected, strict=True):
        assert torch.equal(got["left"], want["left"]) and torch.equal(got["right"], want["right"])
    assert len(stream.cache.items) <= 2 and stream.cache.reads > 2  # bounded: pairs were read again
    workers = StreamingPairs(refs, cache_pairs=1, workers=2)
    for got, want in zip(workers.batches(4, 12, plan), expected, strict=True):
        assert torch.equal(got["left"], want["left"]) and torch.equal(got["right"], want["right"])
    other = memory.batch(4, BatchPlan(seed=3, batch_size=3, crop=(16, 40), rank=0))
    assert not torch.equal(other["left"], expected[0]["left"])  # each DDP rank has its own batches
    # A file that breaks after discovery (header intact, body cut) is one line naming it, from a worker too.
    for ref in refs:
        ref.left.write_bytes(ref.left.read_bytes()[:60])
    with pytest.raises(
        FormatError, match=r"im0.png: PNG image cut short: chunk IDAT at byte 33 runs to byte \d+, the file ends at 60$"
    ):
        list(StreamingPairs(refs, cache_pairs=0, workers=1).batches(0, 2, plan))


@pytest.mark.slow
def test_trainers_with_either_loader_learn_the_same_weights(tmp_path: Path) -> None:
    data = write_dataset(tmp_path / "data", n=3, height=32, width=64)
    config = tiny_config(iterations=3, val_every=0)
    memory = Trainer(config, data, tmp_path / "memory", progress=False, loader="memory")
    memory.train()
    stream = Trainer(config, data, tmp_path / "stream", progress=False, loader="stream", workers=0, cache_pairs=1)
    stream.train()
    for key, value in memory.model.state_dict().items():
        assert torch.equal(value, stream.model.state_dict()[key]), key


def test_augmentation_keeps_the_pair_relation_and_is_reproducible(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    left = rng.uniform(0.2, 0.7, (16, 24)).astype(np.float32)
    right = np.roll(left, -3, axis=1)
    gain_only = AugmentConfig(enabled=True, brightness=0.2, contrast=0.0, gamma=0.0, noise_std=0.0)
    a, b = augment_pair(left, right, gain_only, np.random.default_rng(5))
    ratio_left, ratio_right = a / left, b / right
    # One gain on both views, inside [0.8, 1.2] (no pixel reaches 1 from at most 0.7 * 1.2).
    assert np.ptp(ratio_left) < 1e-5 and np.ptp(ratio_right) < 1e-5
    assert abs(ratio_left.mean() - ratio_right.mean()) < 1e-5 and 0.8 <= ratio_left.mean() <= 1.2
    # Contrast and gamma too: one monotone map of the intensities for both views, so no pixel moves and the
    # intensity order over both views is kept.
    full = AugmentConfig(enabled=True, noise_std=0.0)
    a, b = augment_pair(left, right, full, np.random.default_rng(6))
    before, after = np.concatenate([left.ravel(), right.ravel()]), np.concatenate([a.ravel(), b.ravel()])
    order = np.argsort(before, kind="stable")
    assert np.all(np.diff(after[order]) >= -1e-7) and not np.allclose(after, before)
    np.testing.assert_array_equal(b, np.roll(a, -3, axis=1))  # the same geometry in both views
    noisy = AugmentConfig(enabled=True, noise_std=0.05)
    a, b = augment_pair(left, right, noisy, np.random.default_rng(7))
    assert not np.array_equal(b, np.roll(a, -3, axis=1))  # noise is per view
    # Through the loader: off by default, reproducible, and only the photometry changes.
    refs = find_pairs(write_dataset(tmp_path / "data", n=2, height=32, width=64)).pairs
    plain = StreamingPairs(refs).batch(2, BatchPlan(0, 2, (16, 40)))
    aug = StreamingPairs(refs).batch(2, BatchPlan(0, 2, (16, 40), augment=AugmentConfig(enabled=True)))
    again = StereoPairs(refs).batch(2, BatchPlan(0, 2, (16, 40), augment=AugmentConfig(enabled=True)))
    assert torch.equal(aug["left"], again["left"]) and not torch.equal(aug["left"], plain["left"])
    assert float((aug["left"] - plain["left"]).abs().mean()) < 0.15
    assert with_overrides(tiny_config(), augment={"enabled": True}).augment.enabled


def test_row_flips_turn_both_views_upside_down_and_keep_the_disparities(tmp_path: Path) -> None:
    refs = find_pairs(write_dataset(tmp_path / "data", n=3, height=32, width=64)).pairs
    plain = StereoPairs(refs).batch(5, BatchPlan(2, 6, (16, 40)))
    flipped = StereoPairs(refs).batch(5, BatchPlan(2, 6, (16, 40), flip_rows=1.0))
    # The same crops (the flips draw from their own generator), each view's rows reversed.
    for key in ("left", "right"):
        assert torch.equal(flipped[key], plain[key].flip(-2))
    half = StreamingPairs(refs).batch(5, BatchPlan(2, 6, (16, 40), flip_rows=0.5))
    turned = [torch.equal(half["left"][k], flipped["left"][k]) for k in range(6)]
    kept = [torch.equal(half["left"][k], plain["left"][k]) for k in range(6)]
    assert all(t != k for t, k in zip(turned, kept, strict=True))  # every crop is one or the other
    assert 0 < sum(turned) < 6
    assert torch.equal(half["left"], StereoPairs(refs).batch(5, BatchPlan(2, 6, (16, 40), flip_rows=0.5))["left"])
    # A pair whose right view is the left one shifted by 3 px keeps the shift row for row once flipped.
    rng = np.random.default_rng(1)
    left = rng.uniform(0.0, 1.0, (12, 30)).astype(np.float32)
    right = np.roll(left, -3, axis=1)
    batch = make_batch(0, BatchPlan(0, 1, (12, 30), flip_rows=1.0), [(12, 30)], lambda _: (left, right))
    a, b = batch["left"][0, 0].numpy(), batch["right"][0, 0].numpy()
    np.testing.assert_array_equal(a, left[::-1])
    np.testing.assert_array_equal(b, np.roll(a, -3, axis=1))
    with pytest.raises(ConfigError, match="flip_rows"):
        with_overrides(tiny_config(), train={"flip_rows": 1.5})


def test_auto_loader_in_memory_only_below_the_limit(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level("INFO", logger="veinstereo.sdmnet")
    refs = find_pairs(write_dataset(tmp_path / "data", n=3, height=32, width=64)).pairs
    assert [r.shape for r in refs] == [(32, 64)] * 3  # from the PNG headers
    size = 3 * 2 * 32 * 64 * 4  # three pairs, two float32 views each: 49152 bytes
    assert choose_loader(refs) == "memory" and size < MEMORY_LOADER_BYTES
    assert choose_loader(refs, limit=size + 1) == "memory"
    assert choose_loader(refs, limit=size) == "stream"
    # 600 KITTI-size pairs (1242 x 375) are 2.08 GiB as float32: streamed.
    kitti = [type(refs[0])(f"k{i}", "folders", refs[0].left, refs[0].right, (375, 1242)) for i in range(600)]
    assert choose_loader(kitti) == "stream"
    line = next(m for m in caplog.messages if "600 pairs" in m)
    assert line.startswith("loader: stream") and "2.08 GiB" in line
    trainer = Trainer(tiny_config(), tmp_path / "data", tmp_path / "run", progress=False)
    assert trainer.loader == "memory" and isinstance(trainer.data, StereoPairs)
