"""The pairs of ``sdmnet bench-loader`` (:mod:`sdmnet.bench.loader_pairs`): kept pairs are checked before they are
measured."""

from __future__ import annotations

import json

import pytest

from sdmnet.bench import loader
from sdmnet.bench.loader_pairs import DamagedPairsError, pairs_marker, write_pairs


def test_kept_pairs_are_reused_and_a_deleted_or_junk_pair_is_one_line_saying_how_to_regenerate(tmp_path) -> None:
    """A PNG deleted or replaced by junk in --work made the rerun's worker fail with a traceback whose inner line
    suggested --skip-bad, which bench-loader lacks."""
    root = write_pairs(tmp_path / "pairs2", 2, 32, 64)
    record = json.loads(pairs_marker(root, 2, 32, 64).read_text())["files"]
    assert sorted(record) == ["left/000000.png", "left/000001.png", "right/000000.png", "right/000001.png"]
    assert record["left/000001.png"] == (root / "left" / "000001.png").stat().st_size
    before = (root / "left" / "000000.png").stat().st_mtime_ns
    assert write_pairs(root, 2, 32, 64) == root  # kept as they are
    assert (root / "left" / "000000.png").stat().st_mtime_ns == before
    (root / "left" / "000001.png").write_bytes(b"junk")
    with pytest.raises(DamagedPairsError) as junk:
        write_pairs(root, 2, 32, 64)
    assert str(junk.value) == (
        f"--work: the generated pairs kept in {root} are damaged ({root}/left/000001.png has 4 bytes, not the "
        f"{record['left/000001.png']} written); remove {root} to generate them again, or give another --work"
    )
    (root / "left" / "000001.png").unlink()
    with pytest.raises(DamagedPairsError, match=r"left/000001.png is missing\); remove .* to generate them again"):
        write_pairs(root, 2, 32, 64)


def test_a_pair_the_worker_cannot_read_is_the_same_one_line(tmp_path) -> None:
    """Pairs an earlier version kept (an empty marker, no sizes): the worker's reader error, without --skip-bad."""
    root = write_pairs(tmp_path / "pairs2", 2, 32, 64)
    pairs_marker(root, 2, 32, 64).write_text("")
    (root / "right" / "000001.png").write_bytes(b"junk")
    write_pairs(root, 2, 32, 64)  # nothing to compare the size with
    with pytest.raises(DamagedPairsError) as failed:
        loader.run_worker("memory", data=str(root), loader="stream", workers=0, batches=1, crop=(16, 16))
    text = str(failed.value)
    assert text.startswith(f"--work: the generated pairs kept in {root} are damaged ({root}/right/000001.png")
    assert "--skip-bad" not in text and text.endswith("to generate them again, or give another --work")
