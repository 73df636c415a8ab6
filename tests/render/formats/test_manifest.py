"""``render.formats.manifest`` from the Python API: str paths as well as Path ones, and a missing folder refused."""

from __future__ import annotations

import hashlib

import pytest
from dataset_fakes import fake_sample, make, write_scene

from phantom.common.config import DatasetError
from render.dataset.factory import generate
from render.formats import checksum_tree, read_manifest, read_sample_checksums, sha256_file, verify_entry


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory):
    root = tmp_path_factory.mktemp("manifest")
    out = root / "ds"
    generate(make(write_scene(root), n=2, split=(1, 1, 0)), out, sample_fn=fake_sample, progress=False)
    return out


def test_the_checksum_helpers_take_a_str_as_they_take_a_path(dataset) -> None:
    """Each was annotated ``Path`` and failed on a str with AttributeError (``'str' object has no attribute ...``)."""
    manifest = read_manifest(str(dataset / "manifest.json"))
    assert manifest == read_manifest(dataset / "manifest.json")
    entry = manifest["samples"][0]
    im0 = dataset / entry["path"] / "im0.png"
    assert sha256_file(str(im0)) == hashlib.sha256(im0.read_bytes()).hexdigest() == entry["files"]["im0.png"]
    tree = checksum_tree(str(dataset / entry["path"]))
    assert tree == checksum_tree(dataset / entry["path"])
    assert {k: v for k, v in tree.items() if k != "checksums.json"} == entry["files"]
    record = read_sample_checksums(str(dataset / entry["path"]))
    assert record is not None and record["files"] == entry["files"] and record["index"] == 0
    assert verify_entry(str(dataset), entry) is None


def test_checksum_tree_of_a_missing_folder_or_a_file_is_one_line(dataset, tmp_path) -> None:
    """It returned {} for a folder that is not there: a record of nothing, as if the folder were empty."""
    with pytest.raises(DatasetError, match=rf"^{tmp_path / 'missing'}: folder not found; allowed: an existing folder"):
        checksum_tree(tmp_path / "missing")
    with pytest.raises(DatasetError, match=r"manifest.json: is a file, not a folder; allowed: an existing folder"):
        checksum_tree(dataset / "manifest.json")
    assert checksum_tree(tmp_path) == {}  # an empty folder that exists has no files, truly
    assert not (tmp_path / "missing").exists()
