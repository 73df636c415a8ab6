"""preview: the contact sheet holds each sample's tiles where its layout says, in the colours the labels give."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from dataset_fakes import fake_sample, make, write_scene

from render.dataset.factory import generate
from render.dataset.preview import (
    BAR_PX,
    COLUMNS,
    HEADER_PX,
    LABEL_PX,
    MIN_TILE_WIDTH,
    contact_sheet,
    is_untagged_sheet,
    pick_samples,
    write_preview,
)
from render.formats import read_pfm, read_png, write_png


def turbo(values: np.ndarray) -> np.ndarray:
    """OpenCV's turbo colormap of uint8 values, RGB (the reference the sheet must match)."""
    return cv2.applyColorMap(values.astype(np.uint8)[None, :], cv2.COLORMAP_TURBO)[0, :, ::-1]


@pytest.fixture
def scene(tmp_path) -> str:
    return write_scene(tmp_path)


def test_contact_sheet_tiles_and_scale_bar(tmp_path, scene) -> None:
    root = tmp_path / "ds"
    generate(make(scene, n=6, split=(4, 1, 1)), root, sample_fn=fake_sample, progress=False)
    layout = write_preview(root, tmp_path / "sheet.png", count=3)
    sheet = read_png(tmp_path / "sheet.png")
    assert [p.split("/")[-1] for p in layout.samples] == ["00000", "00002", "00005"]  # spread over the dataset
    first = read_pfm(root / "train/00000/disp0.pfm")
    h, w = first.shape
    assert layout.scale == -(-MIN_TILE_WIDTH // w) and layout.tile_width == w * layout.scale
    paths = ("train/00000", "train/00002", "test/00005")
    disps = [read_pfm(root / p / "disp0.pfm") for p in paths]
    lo, hi = min(d.min() for d in disps), max(d.max() for d in disps)
    assert layout.disparity_range == (lo, hi)
    s = layout.scale
    for row, (path, disp) in enumerate(zip(paths, disps, strict=True)):
        top, left = layout.tiles[(row, COLUMNS.index("left"))]
        im0 = read_png(root / path / "im0.png")
        np.testing.assert_array_equal(sheet[top : top + h * s : s, left : left + w * s : s, 0], im0)
        top, left = layout.tiles[(row, COLUMNS.index("disparity"))]
        expected = turbo(np.rint((disp.ravel() - lo) / (hi - lo) * 255)).reshape(h, w, 3)
        np.testing.assert_array_equal(sheet[top : top + h * s : s, left : left + w * s : s], expected)
        top, left = layout.tiles[(row, COLUMNS.index("vessels"))]
        vessel = read_png(root / path / "vessel0.png") > 0
        lit = sheet[top : top + h * s : s, left : left + w * s : s].max(axis=2) > 0
        np.testing.assert_array_equal(lit, vessel)
        top, left = layout.tiles[(row, COLUMNS.index("occlusion"))]
        mask = read_png(root / path / "mask0nocc.png")
        np.testing.assert_array_equal(sheet[top : top + h * s : s, left : left + w * s : s, 1], mask)
    top, left, width = layout.bar
    np.testing.assert_array_equal(sheet[top + 5, left], turbo(np.array([0]))[0])
    np.testing.assert_array_equal(sheet[top + 5, left + width - 1], turbo(np.array([255]))[0])


def test_preview_command_writes_the_sheet(tmp_path, scene, capsys) -> None:
    from render.cli import main

    root = tmp_path / "ds"
    generate(make(scene, n=2, split=(2, 0, 0)), root, sample_fn=fake_sample, progress=False)
    assert main(["preview", str(root), "--out", str(tmp_path / "sheet.png"), "--count", "5"]) == 0
    sheet = read_png(tmp_path / "sheet.png")
    assert sheet.ndim == 3 and "2 samples" in capsys.readouterr().out
    (tmp_path / "empty").mkdir()
    for folder, said in [
        ("nothing", "dataset folder not found"),
        ("empty", "holds no manifest.json and no sample folders"),
    ]:
        assert main(["preview", str(tmp_path / folder), "--out", str(tmp_path / "x.png")]) == 2
        err = capsys.readouterr().err.strip().splitlines()  # the same line as validate's for the same folder
        assert err == [
            f"vein-factory: error: {tmp_path / folder}: {said}; allowed: a folder made by vein-factory dataset"
        ]
        assert main(["validate", str(tmp_path / folder)]) == 2
        assert capsys.readouterr().err.strip().splitlines() == err
    assert not (tmp_path / "x.png").exists()


def test_preview_replaces_its_own_sheet_and_no_other_png(tmp_path, scene, capsys) -> None:
    from render.cli import main

    root = tmp_path / "ds"
    generate(make(scene, n=2, split=(2, 0, 0)), root, sample_fn=fake_sample, progress=False)
    sheet = tmp_path / "sheet.png"
    assert main(["preview", str(root), "--out", str(sheet), "--count", "1"]) == 0
    one = read_png(sheet)
    assert main(["preview", str(root), "--out", str(sheet), "--count", "2"]) == 0  # an earlier sheet: replaced
    assert read_png(sheet).shape[0] > one.shape[0]
    untagged, layout = contact_sheet(pick_samples(root, 1))  # as written before the sheet carried its tEXt chunk
    write_png(sheet, untagged)
    assert is_untagged_sheet(sheet)
    assert main(["preview", str(root), "--out", str(sheet), "--count", "2"]) == 0  # replaced: a rerun goes on
    look_alike = untagged.copy()
    look_alike[HEADER_PX:-BAR_PX, LABEL_PX + layout.tile_width + 1] = 7  # one gap column not black
    others = {
        "photo.png": np.zeros((4, 4), np.uint8),
        "noise.png": np.random.default_rng(0).integers(0, 256, untagged.shape, dtype=np.uint8),  # the sheet's size
        "look_alike.png": look_alike,
    }
    capsys.readouterr()
    for name, pixels in others.items():
        photo = tmp_path / name
        write_png(photo, pixels)
        before = photo.read_bytes()
        assert not is_untagged_sheet(photo)
        assert main(["preview", str(root), "--out", str(photo)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"--out {photo}: exists and is not an earlier output of this command" in err[0]
        assert photo.read_bytes() == before


def test_preview_arguments_the_cli_would_refuse_are_one_line_and_write_nothing(tmp_path, scene) -> None:
    """count=-1 and 2.5 failed inside numpy, contact_sheet([]) with IndexError, and a .jpg got PNG bytes."""
    from phantom.common.config import UserError
    from render.dataset.preview import contact_sheet

    root = tmp_path / "ds"
    generate(make(scene, n=2, split=(2, 0, 0)), root, sample_fn=fake_sample, progress=False)
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    for count in (-1, 0, 2.5, "2", True):
        with pytest.raises(UserError) as caught:
            write_preview(root, tmp_path / "sheet.png", count=count)
        assert str(caught.value) == f"count = {count!r}: allowed: an integer >= 1 (the samples on the sheet)"
    for out in (tmp_path / "sheet.jpg", tmp_path / "sheet"):
        with pytest.raises(UserError) as caught:
            write_preview(root, out)
        assert str(caught.value) == f"out {out}: the contact sheet is a PNG image; allowed: a path ending in .png"
    with pytest.raises(UserError, match=r"^contact_sheet: no sample folder given; allowed: one or more sample"):
        contact_sheet([])
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before
    assert write_preview(root, tmp_path / "SHEET.PNG", count=1).samples == [str(root / "train" / "00000")]
