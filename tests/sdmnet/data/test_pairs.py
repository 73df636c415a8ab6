"""Pair discovery over every layout, from small trees written here; bad pairs are one line or skipped and counted."""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
from stereo_fixtures import calib_for, textured_pair, to16, write_kitti, write_middlebury, write_ours_dataset

from render.formats import FormatError, write_calib, write_pfm, write_png
from sdmnet.cli import main
from sdmnet.data import readers
from sdmnet.data.layouts import LAYOUTS, Layout, PairRef
from sdmnet.data.pairs import FORMATS, detect_format, find_pairs, image_header, split_dir
from sdmnet.data.readers import EvalSample, ReaderError


def rgb8(image: np.ndarray, tint: tuple[float, float, float] = (1.0, 0.8, 0.6)) -> np.ndarray:
    """An (H, W, 3) uint8 colour image whose channels are the grey image times ``tint``."""
    return np.stack([np.rint(image * 255 * t) for t in tint], axis=2).astype(np.uint8)


def write_jpeg(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 98])


def write_folders(root: Path) -> dict[str, np.ndarray]:
    """``root/left`` and ``root/right``: an 8-bit colour PNG pair, a 16-bit grey PNG pair, a JPEG pair."""
    views = {}
    for k, name in enumerate(("a_png8", "b_png16", "c_jpeg")):
        left, right, disp = textured_pair(40, 72, d0=4.0 + k, slope=0.0, seed=30 + k)
        views[name] = left
        if name == "a_png8":
            write_png(root / "left" / f"{name}.png", rgb8(left))
            write_png(root / "right" / f"{name}.png", rgb8(right))
        elif name == "b_png16":
            write_png(root / "left" / f"{name}.png", to16(left))
            write_png(root / "right" / f"{name}.png", to16(right))
        else:
            write_jpeg(root / "left" / f"{name}.jpg", rgb8(left))
            write_jpeg(root / "right" / f"{name}.jpeg", rgb8(right))
        write_pfm(root / "disp" / f"{name}.pfm", disp)
    write_calib(root / "calib.txt", calib_for(72, 40))
    return views


def test_plain_folders_png_jpeg_8_16_bit_colour_to_grey(tmp_path: Path) -> None:
    views = write_folders(tmp_path)
    assert detect_format(tmp_path) == "folders"
    found = find_pairs(tmp_path, "train")
    assert [p.name for p in found.pairs] == ["a_png8", "b_png16", "c_jpeg"] and found.skipped == []
    assert all(p.shape == (40, 72) for p in found.pairs)
    png8, png16, jpeg = (p.load() for p in found.pairs)
    # Colour to grey with the ITU-R 601 luma weights, by hand from the channels written.
    rgb = rgb8(views["a_png8"]).astype(np.float64)
    luma = (0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]) / 255
    assert np.abs(png8.left - luma).max() <= 0.5 / 255 + 1e-6
    np.testing.assert_allclose(png16.left, np.rint(views["b_png16"] * 65535) / 65535, atol=1e-6)
    assert np.abs(jpeg.left - luma_of(views["c_jpeg"])).mean() < 0.01  # JPEG is lossy
    assert png8.calib.focal_px == 200.0 and png8.disp.shape == (40, 72) and png8.masks["all"].all()
    assert jpeg.fmt == "folders" and jpeg.disp[0, 0] == pytest.approx(6.0)
    # The same pairs from two folders given by name, anywhere.
    other = find_pairs(left=tmp_path / "left", right=tmp_path / "right")
    assert [p.left for p in other.pairs] == [p.left for p in found.pairs]


def luma_of(grey: np.ndarray) -> np.ndarray:
    rgb = rgb8(grey).astype(np.float64)
    return (0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]) / 255


def test_image_header_sizes_match_the_decoded_images(tmp_path: Path) -> None:
    write_folders(tmp_path)
    for path in sorted((tmp_path / "left").iterdir()) + sorted((tmp_path / "right").iterdir()):
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        assert image_header(path) == image.shape[:2], path
    progressive = tmp_path / "p.jpg"
    cv2.imwrite(str(progressive), np.zeros((33, 57, 3), np.uint8), [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])
    assert image_header(progressive) == (33, 57)


@pytest.mark.parametrize("problem", ["unmatched", "size", "unreadable"])
def test_bad_pairs_are_one_line_or_skipped_and_counted(tmp_path: Path, problem: str) -> None:
    write_folders(tmp_path)
    bad = tmp_path / "left" / "d_bad.png"
    # The facts each message must give: the file first, then what is wrong with it.
    if problem == "unmatched":
        write_png(bad, np.zeros((40, 72), np.uint8))
        facts = ["'d_bad'", str(tmp_path / "right")]  # the name without a partner, the folder that lacks it
    elif problem == "size":
        write_png(bad, np.zeros((40, 72), np.uint8))
        write_png(tmp_path / "right" / "d_bad.png", np.zeros((40, 70), np.uint8))
        facts = ["72 x 40", "70 x 40", "differ in size"]  # both sizes, W x H
    else:
        bad.write_text("not an image")
        write_png(tmp_path / "right" / "d_bad.png", np.zeros((40, 72), np.uint8))
        facts = ["PNG", "readable"]
    with pytest.raises(FormatError) as raised:
        find_pairs(tmp_path)
    message = str(raised.value)
    assert len(message.splitlines()) == 1 and message.startswith(f"{bad}: ")
    assert all(fact in message for fact in facts), message
    found = find_pairs(tmp_path, skip_bad=True)
    assert len(found.pairs) == 3 and len(found.skipped) == 1
    assert found.skipped[0].startswith(f"{bad}: ") and all(fact in found.skipped[0] for fact in facts)


def test_skip_bad_also_leaves_out_an_image_cut_short_after_its_header(tmp_path: Path) -> None:
    write_folders(tmp_path)
    bad = tmp_path / "left" / "d_bad.png"
    write_png(bad, np.random.default_rng(0).integers(0, 256, (40, 72), dtype=np.uint8))
    write_png(tmp_path / "right" / "d_bad.png", np.zeros((40, 72), np.uint8))
    bad.write_bytes(bad.read_bytes()[:200])  # the header (and its size) whole, most of the pixels gone
    found = find_pairs(tmp_path)  # headers only: the pair is listed, and stops the command when it is read
    assert len(found.pairs) == 4
    cut = f"{bad}: PNG image cut short: chunk IDAT at byte 33 runs to byte "
    with pytest.raises(FormatError, match=f"^{cut}"):
        next(ref for ref in found.pairs if ref.left == bad).load_images()
    kept = find_pairs(tmp_path, skip_bad=True)
    assert len(kept.pairs) == 3 and bad not in [ref.left for ref in kept.pairs]
    assert len(kept.skipped) == 1 and kept.skipped[0].startswith(cut)


def test_views_of_two_bit_depths_are_one_line_and_skipped(tmp_path: Path) -> None:
    # A 12-bit camera's counts in a 16-bit file read at most 4095 / 65535 of full range: beside an 8-bit view of
    # the same scene they would never match, so the pair is refused rather than scaled each by its own type.
    write_folders(tmp_path / "rig")
    bad = tmp_path / "rig" / "right" / "b_png16.png"
    write_png(bad, np.rint(readers.read_grey(bad) * 255).astype(np.uint8))
    with pytest.raises(FormatError) as raised:
        next(ref for ref in find_pairs(tmp_path / "rig").pairs if ref.right == bad).load()
    left = tmp_path / "rig" / "left" / "b_png16.png"
    assert str(raised.value) == (
        f"{left}: left image is 16-bit and right image b_png16.png 8-bit; allowed: both views of one bit depth"
    )
    assert [ref.name for ref in find_pairs(tmp_path / "rig", skip_bad=True).pairs] == ["a_png8", "c_jpeg"]
    write_ours_dataset(tmp_path / "ours", (0, 0, 1))
    sample = tmp_path / "ours" / "test" / "00000"
    write_png(sample / "im1.png", np.zeros((48, 96), np.uint8))
    with pytest.raises(FormatError, match=f"^{sample}: im0.png is 16-bit and im1.png 8-bit; allowed: both views"):
        find_pairs(tmp_path / "ours", "test").pairs[0].load()


def test_skip_bad_also_leaves_out_a_label_cut_short_or_of_another_size(tmp_path: Path) -> None:
    write_ours_dataset(tmp_path, (0, 0, 4))
    cut = tmp_path / "test" / "00000" / "disp0.pfm"
    cut.write_bytes(cut.read_bytes()[:100])  # the PFM header whole, the floats cut short
    small = tmp_path / "test" / "00002" / "mask0nocc.png"
    write_png(small, np.full((4, 8), 255, np.uint8))
    found = find_pairs(tmp_path, "test")  # headers of the views only: all four are listed
    assert len(found.pairs) == 4
    with pytest.raises(FormatError, match=f"^{cut}: "):
        found.pairs[0].load()
    kept = find_pairs(tmp_path, "test", skip_bad=True)
    assert [ref.name for ref in kept.pairs] == ["00001", "00003"]
    assert [problem.split(": ")[0] for problem in kept.skipped] == [str(cut), str(small)]
    # predict and the training pairs read no labels: a bad label there skips nothing.
    unread = find_pairs(tmp_path, "test", skip_bad=True, labels=False)
    assert len(unread.pairs) == 4 and unread.skipped == []


def test_kitti_raw_matches_left_and_right_by_frame(tmp_path: Path) -> None:
    date = tmp_path / "raw" / "2011_09_26"
    frames = {"0000000000": 0, "0000000001": 1, "0000000002": 2}
    for drive in ("2011_09_26_drive_0001_sync", "2011_09_26_drive_0002_sync"):
        for frame, k in frames.items():
            left, right, _ = textured_pair(24, 48, seed=100 + k)
            # The frame number is written into the first pixel of both views, to check the matching.
            marks = [np.clip(np.rint(view * 255), 0, 255).astype(np.uint8) for view in (left, right)]
            for mark in marks:
                mark[0, 0] = 10 * k + 7
            write_png(date / drive / "image_02" / "data" / f"{frame}.png", marks[0])
            if not (drive.endswith("0002_sync") and frame == "0000000002"):
                write_png(date / drive / "image_03" / "data" / f"{frame}.png", marks[1])
    p2 = [721.5, 0, 609.5, 44.9, 0, 721.5, 172.8, 0.2, 0, 0, 1, 0.003]
    p3 = [721.5, 0, 609.5, 44.9 - 721.5 * 0.54, 0, 721.5, 172.8, 0.2, 0, 0, 1, 0.003]
    (date / "calib_cam_to_cam.txt").write_text(
        f"P_rect_02: {' '.join(map(str, p2))}\nP_rect_03: {' '.join(map(str, p3))}\n"
    )
    assert detect_format(tmp_path / "raw") == "kitti_raw"
    with pytest.raises(FormatError) as raised:
        find_pairs(tmp_path / "raw")
    lonely = date / "2011_09_26_drive_0002_sync" / "image_02" / "data" / "0000000002.png"
    assert str(raised.value).startswith(f"{lonely}: ") and "'0000000002'" in str(raised.value)
    found = find_pairs(tmp_path / "raw", skip_bad=True)
    assert len(found.pairs) == 5 and len(found.skipped) == 1
    assert found.pairs[0].name == "2011_09_26_drive_0001_sync/0000000000"
    for ref in found.pairs:
        sample = ref.load()
        k = frames[ref.name.split("/")[1]]
        assert round(sample.left[0, 0] * 255) == round(sample.right[0, 0] * 255) == 10 * k + 7
        assert sample.calib.baseline_mm == pytest.approx(540.0) and sample.disp is None
    # A drive folder or a date folder works too.
    assert len(find_pairs(date / "2011_09_26_drive_0001_sync").pairs) == 3
    assert len(find_pairs(date, skip_bad=True).pairs) == 5


def test_every_layout_is_detected_and_listed(tmp_path: Path) -> None:
    write_kitti(tmp_path / "k15" / "training", 2015, frames=2)
    write_kitti(tmp_path / "k12" / "training", 2012, frames=2)
    write_middlebury(tmp_path / "mb" / "trainingQ", scenes=2)
    write_ours_dataset(tmp_path / "ours", (2, 1, 1))
    write_folders(tmp_path / "rig" / "train")
    write_folders(tmp_path / "rig" / "val")
    expected = {
        "k15": ("kitti2015", ["000000_10", "000001_10"]),
        "k12": ("kitti2012", ["000000_10", "000001_10"]),
        "mb": ("middlebury2014", ["Scene0", "Scene1"]),
        "ours": ("veinstereo", ["00000", "00001"]),
        "rig": ("folders", ["a_png8", "b_png16", "c_jpeg"]),
    }
    for folder, (fmt, names) in expected.items():
        found = find_pairs(tmp_path / folder, "train")
        assert (found.fmt, [p.name for p in found.pairs]) == (fmt, names), folder
    assert [p.name for p in find_pairs(tmp_path / "ours", "").pairs] == [
        "test/00003",
        "train/00000",
        "train/00001",
        "val/00002",
    ]
    # A KITTI folder read whole reads its splits as ours does (sdmnet predict --input without --split): before,
    # it asked for image_2/ at the top.
    write_kitti(tmp_path / "k15" / "testing", 2015, frames=1)
    found = find_pairs(tmp_path / "k15", "")
    assert [p.name for p in found.pairs] == ["testing/000000_10", "training/000000_10", "training/000001_10"]
    assert found.pairs[0].left == tmp_path / "k15" / "testing" / "image_2" / "000000_10.png"
    with pytest.raises(ReaderError, match="no 'test' split"):
        find_pairs(tmp_path / "rig", "test")


class SuffixedPairs(Layout):
    """A layout made up here: ``NAME_L.png`` and ``NAME_R.png`` side by side in one folder."""

    name = "suffixed"

    def detect(self, root: Path) -> bool:
        return any(root.glob("*_L.png"))

    def list_pairs(self, folder: Path, problems: list[str]) -> list[PairRef]:
        pairs = zip(sorted(folder.glob("*_L.png")), sorted(folder.glob("*_R.png")), strict=True)
        return [PairRef(left.stem[:-2], self.name, left, right) for left, right in pairs]

    def load(self, ref: PairRef) -> EvalSample:
        return readers.read_plain_pair(ref.left, ref.right, None, None)


def test_one_registered_class_is_a_new_layout(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # The table's order is the order of detection, and the choices of --format.
    assert (
        FORMATS == tuple(LAYOUTS) == ("veinstereo", "folders", "kitti2015", "kitti2012", "kitti_raw", "middlebury2014")
    )
    for k in range(2):
        left, right, _ = textured_pair(24, 48, seed=200 + k)
        write_png(tmp_path / f"p{k}_L.png", to16(left))
        write_png(tmp_path / f"p{k}_R.png", to16(right))
    with pytest.raises(ReaderError, match="no known stereo layout"):
        detect_format(tmp_path)
    monkeypatch.setitem(LAYOUTS, "suffixed", SuffixedPairs())
    assert detect_format(tmp_path) == "suffixed"
    found = find_pairs(tmp_path, "")
    assert found.fmt == "suffixed" and [p.name for p in found.pairs] == ["p0", "p1"]
    assert all(p.shape == (24, 48) for p in found.pairs)  # the sizes come from the shared header check
    sample = found.pairs[1].load()
    assert sample.left.shape == (24, 48) and sample.disp is None


@pytest.mark.slow
def test_cli_train_on_a_bad_folder_is_one_line_and_skip_bad_counts(tmp_path: Path, capsys) -> None:
    write_folders(tmp_path / "rig")
    write_png(tmp_path / "rig" / "right" / "zz.png", np.zeros((40, 72), np.uint8))
    preset = tmp_path / "tiny.toml"
    preset.write_text(
        "[model]\nmax_disp = 16\nfeature_channels = 4\nfeature_blocks = [1, 1, 1, 1]\naggregation = 'basic'\n"
        "basic_blocks = 1\nvolume_channels = 4\n[loss]\nperceptual = 'off'\n"
        "[train]\niterations = 1\ncrop_height = 32\ncrop_width = 64\n"
    )
    args = ["train", "--left", str(tmp_path / "rig" / "left"), "--right", str(tmp_path / "rig" / "right")]
    args += ["--preset", str(preset), "--workers", "0", "--out", str(tmp_path / "run")]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(tmp_path / "rig" / "right" / "zz.png") in err and "'zz'" in err
    assert main([*args, "--skip-bad"]) == 0
    stored = json.loads((tmp_path / "run" / "config.json").read_text())
    assert len(stored["skipped"]) == 1 and stored["samples"] == 2  # 3 pairs, one held out for validation
    assert "1 of 3" in stored["validation"]["source"]  # one of the three pairs held out


def test_paths_may_be_text_and_anything_else_is_one_line(tmp_path: Path) -> None:
    write_folders(tmp_path)
    assert split_dir(str(tmp_path), "test") == tmp_path  # no split folder: the folder itself, read whole
    assert len(find_pairs(str(tmp_path)).pairs) == len(find_pairs(tmp_path).pairs)
    for call in (lambda: find_pairs(5), lambda: detect_format(3), lambda: split_dir(None, "test")):
        with pytest.raises(ReaderError, match=r"root = \S+: allowed: a path \(str or pathlib.Path\)"):
            call()


def test_an_unfinished_dataset_says_so(tmp_path: Path, caplog) -> None:
    """Training on an interrupted factory run read its 4 finished pairs as the whole split without a word, and
    its missing test split read as a dataset without one."""
    from render.formats.manifest import FORMAT_NAME, FORMAT_VERSION

    write_ours_dataset(tmp_path / "d", (2, 0, 0))  # train/00000 and train/00001 finished
    plan = [{"index": k, "split": split, "status": "pending"} for k, split in enumerate(["train"] * 3 + ["test"])]
    manifest = {"format": FORMAT_NAME, "format_version": FORMAT_VERSION, "shard": None, "samples": plan}
    (tmp_path / "d" / "manifest.json").write_text(json.dumps(manifest))
    assert len(find_pairs(tmp_path / "d", "train").pairs) == 2
    assert "the dataset is unfinished: 2 of the 3 planned 'train' samples are there" in caplog.text
    with pytest.raises(ReaderError, match="no 'test' sample yet, of 1 planned: the dataset is unfinished"):
        find_pairs(tmp_path / "d", "test")


def test_a_split_that_is_no_name_or_a_switch_that_is_no_bool_is_one_line(tmp_path: Path) -> None:
    """``find_pairs(data, 1)`` was a TypeError in the path join and ``split=None`` looked for a folder 'None';
    ``whole="no"`` is truthy and would have read the splits together."""
    write_ours_dataset(tmp_path / "d")
    for split in (1, None, Path("test")):
        message = f"split = {split!r}: allowed: a split name such as 'test' (a str: train, val, test or a folder"
        for call in (find_pairs, split_dir):
            with pytest.raises(ReaderError, match=re.escape(message)):
                call(tmp_path / "d", split)
    for key in ("skip_bad", "labels", "whole", "skip_hint"):
        with pytest.raises(ReaderError, match=re.escape(f"{key} = 'no': allowed: True or False")):
            find_pairs(tmp_path / "d", "test", **{key: "no"})
    assert [ref.name for ref in find_pairs(tmp_path / "d", "test", skip_bad=True).pairs] == ["00002", "00003"]


def test_a_layout_named_against_the_folders_own_says_what_is_not_read(tmp_path: Path, caplog) -> None:
    """Our dataset read as Middlebury has no vessel masks, so the vessel figure went missing without a word."""
    write_ours_dataset(tmp_path / "d")
    forced = find_pairs(tmp_path / "d", "test", "middlebury2014")
    assert forced.fmt == "middlebury2014" and "vessel" not in forced.pairs[0].load().masks
    warned = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert warned == [
        f"{tmp_path / 'd'} is laid out as veinstereo but is read as middlebury2014, as asked (its vessel masks are "
        "not read, so no vessel figure is scored)"
    ]
    caplog.clear()
    find_pairs(tmp_path / "d", "val", "middlebury2014")  # once per folder and layout
    assert not caplog.records
    own = find_pairs(tmp_path / "d", "test", "veinstereo")
    assert "vessel" in own.pairs[0].load().masks and not caplog.records
