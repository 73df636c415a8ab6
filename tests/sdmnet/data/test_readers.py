"""Readers of our, KITTI 2012/2015 and Middlebury 2014 folders against the arrays the test wrote."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from stereo_fixtures import (
    BASELINE_MM,
    DOFFS,
    FOCAL_PX,
    textured_pair,
    write_kitti,
    write_middlebury,
    write_ours_dataset,
)

from render.formats import FormatError, write_png
from sdmnet.data.pairs import detect_format, find_pairs
from sdmnet.data.readers import ReaderError, read_kitti_calib


def read_split(root: Path, split: str, fmt: str | None = None) -> list:
    return [ref.load() for ref in find_pairs(root, split, fmt).pairs]


def list_samples(root: Path, split: str, fmt: str | None = None) -> list:
    return find_pairs(root, split, fmt).pairs


def test_detect_formats(tmp_path: Path) -> None:
    write_kitti(tmp_path / "k15" / "training", 2015, frames=1)
    write_kitti(tmp_path / "k12" / "training", 2012, frames=1)
    write_middlebury(tmp_path / "mb" / "trainingQ", scenes=1)
    write_ours_dataset(tmp_path / "ours", (0, 1, 1))
    assert detect_format(tmp_path / "k15") == "kitti2015"
    assert detect_format(tmp_path / "k12") == "kitti2012"
    assert detect_format(tmp_path / "mb") == "middlebury2014"
    assert detect_format(tmp_path / "ours") == "veinstereo"
    (tmp_path / "empty").mkdir()
    with pytest.raises(ReaderError, match="no known stereo layout"):
        detect_format(tmp_path / "empty")


@pytest.mark.parametrize("year", [2012, 2015])
def test_kitti_labels_masks_and_frames(tmp_path: Path, year: int) -> None:
    labels = write_kitti(tmp_path / "training", year, frames=2)
    samples = read_split(tmp_path, "train")
    assert [s.name for s in samples] == ["000000_10", "000001_10"]  # the *_11 frames are not pairs
    s = samples[0]
    assert s.fmt == f"kitti{year}"
    left, _, disp = textured_pair(seed=10)
    # Grey from the replicated RGB is the 8-bit image itself.
    np.testing.assert_allclose(s.left, np.rint(left * 255) / 255, atol=1e-6)
    np.testing.assert_array_equal(s.disp, labels[0].astype(np.float32))
    assert np.isinf(s.disp[:4]).all()
    assert np.abs(s.disp[4:] - disp[4:]).max() <= 1 / 512 + 1e-6  # uint16 / 256 quantisation
    assert s.masks["all"].sum() == (s.disp.shape[0] - 4) * s.disp.shape[1]
    assert not s.masks["nocc"][:, :8].any() and s.masks["nocc"][4:, 8:].all()
    assert "vessel" not in s.masks
    assert s.calib is None


def test_kitti_calib_from_projections(tmp_path: Path) -> None:
    # KITTI's P_rect_0i = K [I | -t]: the right camera 0.54 m to the right, both relative to camera 0.
    f, cx, cy = 721.5377, 609.5593, 172.854
    p2 = [f, 0, cx, 44.85728, 0, f, cy, 0.2163791, 0, 0, 1, 0.002745884]
    p3 = [f, 0, cx + 2.0, 44.85728 - f * 0.54, 0, f, cy, 0.2163791, 0, 0, 1, 0.002745884]
    path = tmp_path / "000000.txt"
    path.write_text(
        "calib_time: 09-Jan-2012 13:57:47\n"
        + f"P_rect_02: {' '.join(map(str, p2))}\n"
        + f"P_rect_03: {' '.join(map(str, p3))}\n"
    )
    calib = read_kitti_calib(path, 1242, 375)
    assert calib.focal_px == pytest.approx(f)
    assert calib.baseline_mm == pytest.approx(540.0)
    assert calib.doffs == pytest.approx(2.0)


def test_middlebury_inf_labels_and_mask(tmp_path: Path) -> None:
    labels = write_middlebury(tmp_path, scenes=2)
    samples = read_split(tmp_path, "test")  # no split folder: the whole folder
    assert [s.name for s in samples] == ["Scene0", "Scene1"]
    s = samples[1]
    np.testing.assert_array_equal(np.isinf(s.disp), np.isinf(labels[1]))
    assert s.masks["all"].sum() == (s.disp.shape[0] - 3) * s.disp.shape[1]
    # 128 (occluded) is not 'nocc'; 0 (no label) is in neither.
    assert not s.masks["nocc"][:, :8].any() and s.masks["nocc"][:-3, 8:].all()
    assert s.calib.focal_px == FOCAL_PX and s.calib.baseline_mm == BASELINE_MM and s.calib.doffs == DOFFS


def test_ours_masks(tmp_path: Path) -> None:
    write_ours_dataset(tmp_path, (0, 1, 2))
    refs = list_samples(tmp_path, "test")
    assert [r.name for r in refs] == ["00001", "00002"]
    s = refs[0].load()
    assert s.masks["vessel"].sum() == 8 * 40
    assert not s.masks["all"][:2, :3].any() and s.masks["all"].sum() == 48 * 96 - 6
    assert s.masks["nocc"].sum() == 48 * 88


def test_bad_folders(tmp_path: Path) -> None:
    write_middlebury(tmp_path, scenes=1)
    write_png(tmp_path / "Scene0" / "im1.png", np.zeros((40, 96), np.uint8))
    with pytest.raises(FormatError, match="differ in size"):
        read_split(tmp_path, "test")
    write_ours_dataset(tmp_path / "ours", (0, 1, 0))
    with pytest.raises(ReaderError, match="no .test. split .it has val"):
        list_samples(tmp_path / "ours", "test")
    with pytest.raises(ReaderError, match="not found"):
        list_samples(tmp_path / "missing", "test")


def test_our_kitti_export_by_format(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    write_ours_dataset(tmp_path, (0, 1, 1))
    write_kitti(tmp_path / "kitti" / "test", 2015, frames=1)
    assert detect_format(tmp_path) == "veinstereo"
    refs = list_samples(tmp_path, "test", "kitti2015")
    assert [r.name for r in refs] == ["000000_10"] and refs[0].load().fmt == "kitti2015"
    assert not [r for r in caplog.records if r.levelname == "WARNING"]  # the export is what --format named


def test_float_views_must_lie_in_0_1_and_other_depths_are_refused(tmp_path: Path) -> None:
    """A float TIFF of 0..255 (some NIR cameras) or an int32 one was passed on unscaled; a float one in [0, 1] reads."""
    import cv2

    left, _, _ = textured_pair(24, 40, 4.0, seed=3)  # float in [0, 1]
    cases = {
        "unit": (left.astype(np.float32), None),
        "counts": ((255.0 * left).astype(np.float32), r"float pixels from [\d.]+ to [\d.]+; allowed: 8- or 16-bit"),
        "wide": ((40000 * left).astype(np.int32), r"int32 pixels; allowed: 8- or 16-bit unsigned integers"),
    }
    for name, (view, message) in cases.items():
        root = tmp_path / name
        for side, image in (("left", view), ("right", view)):
            (root / side).mkdir(parents=True)
            assert cv2.imwrite(str(root / side / "a.tif"), image)
        if message is None:
            (sample,) = [ref.load() for ref in find_pairs(left=root / "left", right=root / "right").pairs]
            np.testing.assert_allclose(sample.left, view, atol=0)
            continue
        with pytest.raises(FormatError, match=rf"^{root / 'left' / 'a.tif'}: {message}"):
            find_pairs(left=root / "left", right=root / "right").pairs[0].load()
