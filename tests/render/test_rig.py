"""The stereo rig: presets derived from the paper's cameras, rays and projection, calib, bad input."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from phantom.common.config import ConfigError, UserError
from render.formats import read_calib, write_calib
from render.rig import RigConfig, RigError, load_rig, rig_names
from sdmnet.data.readers import check_calib_size


def test_presets_follow_the_paper_cameras() -> None:
    paper, cpu, tiny = load_rig("paper"), load_rig("cpu"), load_rig("tiny")
    # 25 mm lens, 5.86 um pixels, 1920 px wide resized to 512.
    assert paper.focal_px == pytest.approx(25.0 / 5.86e-3 * 512 / 1920, rel=1e-12)
    assert (paper.width, paper.height, paper.cx, paper.cy) == (512, 256, 255.5, 127.5)
    assert cpu.focal_px == pytest.approx(paper.focal_px / 2, rel=1e-12)
    assert (cpu.width, cpu.height, cpu.cx, cpu.cy) == (256, 128, 127.5, 63.5)
    assert tiny.focal_px == pytest.approx(paper.focal_px / 8, rel=1e-12)
    assert (tiny.cx, tiny.cy) == ((tiny.width - 1) / 2, (tiny.height - 1) / 2)
    assert set(rig_names()) >= {"paper", "cpu", "tiny"}


@pytest.mark.parametrize("name", ["paper", "cpu", "tiny"])
def test_phantom_depths_fall_inside_the_search_range_with_margin(name: str) -> None:
    rig = load_rig(name)
    z = np.array([398.0, 420.0])
    disp = rig.focal_px * rig.baseline_mm / z - rig.doffs  # by hand, not through the rig's own helper
    assert np.all(disp > 0.1 * rig.ndisp) and np.all(disp < 0.95 * rig.ndisp)
    np.testing.assert_allclose(rig.disparity_from_depth(z), disp, rtol=1e-12)


def test_pixel_rays_go_through_pixel_centres() -> None:
    rig = RigConfig(name="t", width=9, height=5, focal_px=20.0, cx=4.0, cy=2.0, baseline_mm=30.0, doffs=1.5)
    for view in (0, 1):
        origins, dirs = rig.pixel_rays(view)
        assert origins.shape == dirs.shape == (5, 9, 3)
        np.testing.assert_allclose(np.linalg.norm(dirs, axis=-1), 1.0, atol=1e-12)
        np.testing.assert_allclose(origins[2, 3], [30.0 * view, 0, 0])
        # Hand value: pixel (col 7, row 0) of the right view looks along ((7 - 5.5) / 20, (0 - 2) / 20, 1).
        if view == 1:
            expected = np.array([1.5 / 20, -2.0 / 20, 1.0])
            np.testing.assert_allclose(dirs[0, 7], expected / np.linalg.norm(expected), atol=1e-12)
        points = origins + 250.0 * dirs / dirs[..., 2:3]
        col_row = rig.project(points.reshape(-1, 3), view).reshape(5, 9, 2)
        cols, rows = np.meshgrid(np.arange(9.0), np.arange(5.0))
        np.testing.assert_allclose(col_row[..., 0], cols, atol=1e-10)
        np.testing.assert_allclose(col_row[..., 1], rows, atol=1e-10)


def test_project_gives_the_middlebury_disparity() -> None:
    rig = load_rig("cpu")
    points = np.array([[10.0, -5.0, 400.0], [-3.0, 7.0, 415.0]])
    left, right = rig.project(points, 0), rig.project(points, "right")
    np.testing.assert_allclose(left[:, 0] - right[:, 0], 568.8282138794085 * 50.0 / points[:, 2] - 45.0)
    np.testing.assert_allclose(left[:, 1], right[:, 1])


@settings(max_examples=50, deadline=None)
@given(st.floats(min_value=50.0, max_value=5000.0))
def test_depth_disparity_round_trip_through_written_calib(z_mm: float) -> None:
    rig = load_rig("paper")
    with tempfile.TemporaryDirectory() as folder:  # hypothesis reruns the body: no function-scoped tmp_path
        calib = read_calib(write_calib(Path(folder) / "calib.txt", rig.calib()))
    # by hand from the file's own numbers: d = f b / Z - doffs, with doffs the principal points' x difference
    f, b = calib.cam0[0, 0], calib.baseline_mm
    assert calib.doffs == pytest.approx(calib.cam1[0, 2] - calib.cam0[0, 2])
    disp = calib.disparity_from_depth(np.array([z_mm]))
    np.testing.assert_allclose(disp, [f * b / z_mm - calib.doffs], rtol=1e-12)
    np.testing.assert_allclose(calib.depth_from_disparity(disp), [z_mm], rtol=1e-10)


def test_calib_survives_calib_txt(tmp_path) -> None:
    rig = load_rig("cpu")
    back = read_calib(write_calib(tmp_path / "calib.txt", rig.calib(vmin=20.0, vmax=30.0)))
    np.testing.assert_allclose(back.cam1, [[568.828214, 0, 172.5], [0, 568.828214, 63.5], [0, 0, 1]], atol=1e-6)
    assert (back.doffs, back.baseline_mm, back.width, back.height, back.ndisp) == (45.0, 50.0, 256, 128, 48)
    assert (back.vmin, back.vmax) == (20.0, 30.0)


def test_unknown_rig_is_one_line_listing_the_names() -> None:
    with pytest.raises(UserError) as info:
        load_rig("huge")
    text = str(info.value)
    assert "\n" not in text and "'huge'" in text and "cpu, paper, tiny" in text
    with pytest.raises(RigError):
        load_rig("paper").cx_of(2)


def test_rig_file_and_bad_values(tmp_path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text("[rig]\nwidth = 32\nheight = 16\nfocal_px = 50.0\ncx = 15.5\ncy = 7.5\n")
    rig = load_rig(path)
    assert (rig.name, rig.width, rig.focal_px, rig.baseline_mm) == ("mine", 32, 50.0, 50.0)
    path.write_text("[rig]\nfocal_px = -1.0\n")
    with pytest.raises(ConfigError, match=r"rig\.focal_px' = -1.0 is out of range; allowed: >= 1.0 and <= 100000.0"):
        load_rig(path)
    path.write_text("[rig]\ncx = nan\n")  # it was accepted, and the render then blamed the phantom's field of view
    with pytest.raises(ConfigError, match=r"key 'rig.cx' = nan must be a finite number"):
        load_rig(path)
    path.write_text("[rig]\nfocal = 3.0\n")
    with pytest.raises(ConfigError, match="unknown key 'rig.focal'"):
        load_rig(path)


def test_a_rig_narrower_than_its_search_range_writes_a_calib_the_readers_take(tmp_path) -> None:
    narrow = RigConfig(name="t", width=40, height=8, focal_px=60.0, cx=19.5, cy=3.5, ndisp=160)
    assert narrow.calib().ndisp == 40 and load_rig("cpu").calib().ndisp == load_rig("cpu").ndisp
    write_calib(tmp_path / "calib.txt", narrow.calib())
    check_calib_size(read_calib(tmp_path / "calib.txt"), (8, 40), tmp_path / "calib.txt")
