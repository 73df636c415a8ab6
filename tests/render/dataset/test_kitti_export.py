"""KITTI 2015 export: uint16 disparity * 256 round-trips within 1/256 px, 0 = no label, in the layout KITTI reads."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from dataset_fakes import fake_sample, make, write_scene
from hypothesis import given, settings
from hypothesis import strategies as st

from render.dataset.factory import generate
from render.dataset.kitti_export import disparity_from_kitti, disparity_to_kitti, export_dataset
from render.formats import FormatError, read_pfm, read_png


@pytest.fixture
def scene(tmp_path) -> str:
    return write_scene(tmp_path)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(0.0, 255.0, allow_nan=False), min_size=1, max_size=64))
def test_disparity_round_trips_within_1_256_px(values) -> None:
    disp = np.array(values, dtype=np.float32)[None, :]
    back = disparity_from_kitti(disparity_to_kitti(disp))
    assert np.all(np.isfinite(back))
    assert np.max(np.abs(back - disp)) <= 1 / 256 + 1e-6


def test_no_label_is_zero_and_out_of_range_is_refused() -> None:
    disp = np.array([[np.inf, 1.0, 0.001, np.nan, 2.5]], dtype=np.float32)
    png = disparity_to_kitti(disp, valid=np.array([[1, 1, 1, 1, 0]], bool))
    assert png.tolist() == [[0, 256, 1, 0, 0]]  # hand values: 1 px * 256; 0.001 px kept as the smallest label
    with pytest.raises(FormatError, match="does not fit KITTI"):
        disparity_to_kitti(np.array([[300.0]]))
    with pytest.raises(FormatError, match="does not fit KITTI"):
        disparity_to_kitti(np.array([[-0.5]]))


@pytest.mark.parametrize("grey", [False, True])
def test_dataset_export_in_the_kitti_layout(tmp_path, scene, grey) -> None:
    root = tmp_path / "ds"
    formats = ("middlebury", "kitti")
    generate(make(scene, formats=formats, kitti_grey=grey), root, sample_fn=fake_sample, progress=False)
    manifest = json.loads((root / "manifest.json").read_text())
    left, right = ("image_0", "image_1") if grey else ("image_2", "image_3")
    val = root / "kitti" / "val"
    assert sorted(p.name for p in val.iterdir()) == sorted(
        [left, right, "disp_occ_0", "disp_noc_0", "calib_cam_to_cam"]
    )
    entry = manifest["samples"][2]  # the first (and only) val sample is number 000000 there
    assert entry["split"] == "val" and "kitti/val/disp_occ_0/000000_10.png" in entry["kitti"]
    sample = root / entry["path"]
    # read as KITTI's devkit does: cv2/PIL uint16, disparity = value / 256, valid where value > 0
    occ = cv2.imread(str(val / "disp_occ_0" / "000000_10.png"), cv2.IMREAD_UNCHANGED)
    noc = cv2.imread(str(val / "disp_noc_0" / "000000_10.png"), cv2.IMREAD_UNCHANGED)
    assert occ.dtype == np.uint16 and noc.dtype == np.uint16
    disp = read_pfm(sample / "disp0.pfm")
    nocc = read_png(sample / "mask0nocc.png") == 255
    np.testing.assert_array_equal(occ > 0, np.isfinite(disp))
    np.testing.assert_array_equal(noc > 0, np.isfinite(disp) & nocc)
    assert np.abs(occ[occ > 0] / 256.0 - disp[occ > 0]).max() <= 1 / 256
    image = cv2.imread(str(val / left / "000000_10.png"), cv2.IMREAD_UNCHANGED)
    im0 = read_png(sample / "im0.png")
    if grey:
        np.testing.assert_array_equal(image, im0)
    else:
        assert image.shape == (*im0.shape, 3) and (image == im0[..., None]).all()
    calib = (val / "calib_cam_to_cam" / "000000.txt").read_text().splitlines()
    p_right = np.array(calib[1].split(":")[1].split(), float).reshape(3, 4)
    tiny_calib = (sample / "calib.txt").read_text()
    baseline_m = float(tiny_calib.split("baseline=")[1].split()[0]) / 1000
    assert p_right[0, 3] == pytest.approx(-p_right[0, 0] * baseline_m)  # KITTI: P_rect[0, 3] = -f * b
    # exporting an existing dataset writes the same files again
    before = {p: p.read_bytes() for p in (root / "kitti").rglob("*.png")}
    export_dataset(root, grey=grey)
    assert {p: p.read_bytes() for p in (root / "kitti").rglob("*.png")} == before


def test_a_lost_kitti_file_makes_resume_redo_that_sample(tmp_path, scene) -> None:
    root = tmp_path / "ds"
    spec = make(scene, formats=("middlebury", "kitti"))
    generate(spec, root, sample_fn=fake_sample, progress=False)
    lost = root / "kitti" / "train" / "disp_noc_0" / "000001_10.png"
    before = lost.read_bytes()
    lost.unlink()
    report = generate(spec, root, sample_fn=fake_sample, progress=False)
    assert (report.kept, report.rendered) == (3, 1) and report.results[0]["index"] == 1
    assert lost.read_bytes() == before


def test_a_rebuilt_manifest_lists_the_same_kitti_files(tmp_path, scene) -> None:
    root = tmp_path / "ds"
    spec = make(scene, formats=("middlebury", "kitti"))
    generate(spec, root, sample_fn=fake_sample, progress=False)
    before = json.loads((root / "manifest.json").read_text())
    (root / "manifest.json").write_text((root / "manifest.json").read_text()[:200])  # cut short
    report = generate(spec, root, sample_fn=fake_sample, progress=False)
    assert (report.kept, report.rendered) == (4, 0) and len(report.recovery["kept"]) == 4
    after = json.loads((root / "manifest.json").read_text())
    assert [e.get("kitti") for e in after["samples"]] == [e.get("kitti") for e in before["samples"]]
    assert all(e["kitti"] for e in after["samples"])  # each sample has its KITTI copies, with equal checksums


@pytest.mark.parametrize("number", [-1, 2.0, "3", None, True])
def test_a_kitti_number_that_is_no_index_is_one_line_and_writes_nothing(tmp_path, scene, number) -> None:
    """-1 was written as -00001_10.png beside the real frames."""
    from phantom.common.config import UserError
    from render.dataset.kitti_export import export_sample

    root = tmp_path / "ds"
    generate(make(scene, n=1, split=(1, 0, 0)), root, sample_fn=fake_sample, progress=False)
    with pytest.raises(UserError) as caught:
        export_sample(root / "train" / "00000", tmp_path / "kitti", number)
    message = f"number = {number!r}: allowed: an integer >= 0 (the sample's number inside its split)"
    assert str(caught.value) == message
    assert not (tmp_path / "kitti").exists()
    written = export_sample(root / "train" / "00000", tmp_path / "kitti", 0)
    assert sorted(p.name for p in written) == ["000000.txt", *["000000_10.png"] * 4]
