"""The pairs of ``sdmnet bench-loader`` (:mod:`sdmnet.bench.loader_pairs`): kept pairs are checked before they are
measured, and pair counts this machine cannot hold are refused before anything is generated."""

from __future__ import annotations

import json
import shutil

import pytest

from sdmnet.bench import loader, loader_pairs
from sdmnet.bench.loader_pairs import DamagedPairsError, check_loader_resources, pairs_marker, write_pairs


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


def test_pairs_beyond_memory_or_disk_are_refused_with_the_figures(tmp_path, monkeypatch) -> None:
    """--pairs 1000000 (the largest allowed) reached 20 GB of memory before it wrote a file."""
    monkeypatch.setattr(loader_pairs, "available_memory", lambda: 8 * 2**30)
    with pytest.raises(loader_pairs.UserError) as memory:
        check_loader_resources(tmp_path, [100, 1_000_000], 375, 1242)
    per_pair = 8 * 375 * 1242
    assert str(memory.value) == (
        f"--pairs 1000000: the in-memory loader holds every pair as float32, about {1_000_000 * per_pair / 2**30:.1f} "
        f"GiB for 1000000 pairs of 1242 x 375 px, more than the 8.0 GiB of memory available here; allowed: at most "
        f"{8 * 2**30 // per_pair} pairs of this size (or a smaller --height / --width)"
    )
    check_loader_resources(tmp_path, [8 * 2**30 // per_pair], 375, 1242)  # the count it names passes

    class Usage:
        free = 2**29

    monkeypatch.setattr(shutil, "disk_usage", lambda path: Usage)
    with pytest.raises(loader_pairs.UserError, match=r"--pairs 1000: the 1000 new pairs .* up to 0\.9 GiB .* 0\.5 GiB"):
        check_loader_resources(tmp_path, [1000], 375, 1242)
    write_pairs(tmp_path / "pairs2", 2, 32, 64)  # kept pairs take no more disk
    check_loader_resources(tmp_path, [2], 32, 64)
