"""Dataset variety figures: the plane residual against numpy's fit, vessel contrast by hand, and a varied
sample rendered twice from one seed (same files, its drawn settings and pose recorded)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from dataset_fakes import fake_sample, make, write_scene

from render.cli import main
from render.dataset.factory import generate
from render.dataset.stats import dataset_stats, plane_residual, vessel_contrasts
from render.formats import load_sample


def test_plane_residual_matches_a_numpy_fit_and_removes_a_plane() -> None:
    rows, cols = np.mgrid[0:20, 0:30].astype(float)
    plane = 0.3 * cols - 0.1 * rows + 12.0
    bump = 2.0 * np.exp(-((cols - 15) ** 2 + (rows - 10) ** 2) / 20.0)
    valid = np.ones(plane.shape, dtype=bool)
    valid[:3, :5] = False
    np.testing.assert_allclose(plane_residual(plane, valid), 0.0, atol=1e-10)
    design = np.column_stack([cols[valid], rows[valid], np.ones(valid.sum())])
    expected = (plane + bump)[valid] - design @ np.linalg.lstsq(design, (plane + bump)[valid], rcond=None)[0]
    np.testing.assert_allclose(plane_residual(plane + bump, valid), expected, atol=1e-10)


def test_vessel_contrast_is_weber_against_the_ring() -> None:
    image = np.full((40, 40), 0.5)
    ids = np.zeros((40, 40), dtype=np.uint8)
    ids[10:30, 18:22] = 1  # 80 px
    image[ids == 1] = 0.4
    ids[2:4, 2:4] = 2  # too small to count
    assert vessel_contrasts(image, ids) == [pytest.approx(1 - 0.4 / 0.5)]


def test_the_stats_command_prints_a_line_per_sample_and_the_summary(tmp_path, capsys) -> None:
    """``vein-factory stats DATASET``: a header, one line per finished sample (its name and disparity range), and
    the summary with the sample count and the overall range, from the same figures as :func:`dataset_stats`."""
    out = tmp_path / "ds"
    generate(make(write_scene(tmp_path)), out, sample_fn=fake_sample, progress=False)
    assert main(["stats", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    stats = dataset_stats(out)
    assert len(stats) == 4 and len(lines) == 1 + len(stats) + 1
    for line, s in zip(lines[1:-1], stats, strict=True):
        assert line.split()[0] == s.name and f"{s.disparity_min_px:.2f}" in line and f"{s.disparity_max_px:.2f}" in line
    lo, hi = min(s.disparity_min_px for s in stats), max(s.disparity_max_px for s in stats)
    assert lines[-1].startswith("all 4 samples") and f"{lo:.2f} .. {hi:.2f} px" in lines[-1]


def test_the_stats_command_refuses_a_folder_without_a_manifest_in_one_line(tmp_path, capsys) -> None:
    assert main(["stats", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "manifest.json" in err and len(err.splitlines()) == 1
    out = tmp_path / "ds"
    generate(make(write_scene(tmp_path)), out, sample_fn=fake_sample, progress=False)
    (out / "manifest.json").write_text("{bad")  # validate and preview say the same of this folder
    assert main(["stats", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert f"{out / 'manifest.json'}: cannot read the manifest" in err and len(err.splitlines()) == 1


@pytest.mark.slow
def test_varied_sample_renders_the_same_twice_and_records_its_draws(tmp_path) -> None:
    folders = []
    for run in ("a", "b"):
        out = tmp_path / run
        args = ["render", "--scene", "acrylic_varied", "--rig", "tiny", "--quality", "test", "--seed", "3"]
        assert main([*args, "--out", str(out), "--threads", "2"]) == 0
        folders.append(out)
    first, again = (load_sample(f) for f in folders)
    for name in ("im0", "im1", "disp0", "disp1", "depth0", "vessel0", "mask0nocc"):
        np.testing.assert_array_equal(getattr(first, name), getattr(again, name))
    meta, phantom = first.meta, json.loads((folders[0] / "phantom.json").read_text())
    assert meta["variation"] == again.meta["variation"]
    assert set(meta["variation"]) == {"slab_roughness", "light_panel_gains", "light_ring_center_mm", "exposure_level"}
    assert meta["scene"]["render"]["materials"]["slab_roughness"] == meta["variation"]["slab_roughness"]
    assert meta["scene"]["render"]["camera_model"]["noise"] is True
    assert 360.0 <= phantom["pose"]["working_distance_mm"] <= 450.0 and "normal" in phantom["slab"]
    finite = first.disp0[np.isfinite(first.disp0)]
    assert finite.min() >= 0.5 and finite.max() <= first.calib.ndisp - 0.5
