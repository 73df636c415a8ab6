"""``render.formats.manifest`` from the Python API: str paths as well as Path ones, a missing folder refused, and
manifest entries checked for what their readers take from them."""

from __future__ import annotations

import hashlib
import json

import pytest
from dataset_fakes import fake_sample, make, write_scene

from phantom.common.config import DatasetError
from render.dataset.factory import generate
from render.formats import (
    ManifestUnreadableError,
    checksum_tree,
    read_manifest,
    read_sample_checksums,
    sha256_file,
    verify_entry,
)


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


@pytest.mark.parametrize(
    ("change", "fact"),
    [
        (lambda s: 7, "samples[1] = 7 is not an object; allowed: an object with index, split, status (and path"),
        (lambda s: [s], "samples[1] = [{"),
        (lambda s: {**s, "index": "1"}, "samples[1] (val/00001): key 'index' = '1'; allowed: an integer >= 0"),
        (lambda s: {**s, "index": True}, "samples[1] (val/00001): key 'index' = True; allowed: an integer >= 0"),
        (lambda s: {k: v for k, v in s.items() if k != "split"}, "samples[1] (val/00001): key 'split' is missing"),
        (lambda s: {**s, "files": ["im0.png"]}, "key 'files' = ['im0.png']; allowed: an object of file name: sha256"),
        (lambda s: {**s, "path": None}, "samples[1]: key 'path' = None; allowed: the sample folder relative to"),
        (lambda s: {**s, "path": "../elsewhere"}, "key 'path' = '../elsewhere'; allowed: the sample folder relative"),
        (lambda s: {**s, "kitti": {"a.png": 1}}, "key 'kitti' = {'a.png': 1}; allowed: an object of path: sha256"),
    ],
)
def test_a_manifest_entry_without_what_its_readers_take_is_one_line(dataset, tmp_path, change, fact) -> None:
    """An entry that was not an object stopped validate with "AttributeError: 'int' object has no attribute 'get'"."""
    data = json.loads((dataset / "manifest.json").read_text())
    data["samples"][1] = change(data["samples"][1])
    path = tmp_path / "manifest.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ManifestUnreadableError) as err:
        read_manifest(path)
    message = str(err.value)
    assert message.startswith(f"{path}: samples[1]") and fact in message and "\n" not in message, message


def test_a_pending_entry_needs_no_files_and_a_done_one_does(dataset, tmp_path) -> None:
    data = json.loads((dataset / "manifest.json").read_text())
    plan = [{"index": 0, "split": "train", "status": "pending"}]  # what a plan holds before the sample is done
    path = tmp_path / "manifest.json"
    path.write_text(json.dumps({**data, "samples": plan}))
    assert read_manifest(path)["samples"] == plan
    path.write_text(json.dumps({**data, "samples": [{**plan[0], "status": "done"}]}))
    with pytest.raises(ManifestUnreadableError, match=r"samples\[0\]: key 'path' is missing; allowed: the sample"):
        read_manifest(path)
