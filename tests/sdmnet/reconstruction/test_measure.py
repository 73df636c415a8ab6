"""``sdmnet measure`` against a straight tube whose top surface is solved in closed form (ray-cylinder)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from cylinder_sample import Y0, Z0, H, R, W, cylinder_depth, write_sample
from stereo_fixtures import BASELINE_MM, DOFFS, FOCAL_PX, calib_for

from render.formats import FormatError, write_pfm
from sdmnet.cli import main
from sdmnet.reconstruction.measure import measure_vessels, true_top_depth


def test_union_of_balls_matches_the_cylinder() -> None:
    z = cylinder_depth()
    hit = np.isfinite(z)
    assert 100 < hit.sum() < H * W
    calib = calib_for(W, H)
    rows, cols = np.nonzero(hit)
    k = calib.cam0
    rays = np.stack([(cols - k[0, 2]) / k[0, 0], (rows - k[1, 2]) / k[1, 1], np.ones(rows.size)], axis=1)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    ours = true_top_depth(rays, [(np.array([[-200.0, Y0, Z0], [200.0, Y0, Z0]]), R)])
    np.testing.assert_allclose(ours, z[hit], atol=3e-3)
    # Nothing lies in front of the top of the tube, the centreline depth minus the radius.
    assert ours.min() >= Z0 - R - 0.05


def test_exact_and_offset_disparity(tmp_path: Path) -> None:
    z = cylinder_depth()
    vessel = np.isfinite(z).astype(np.uint8)
    fb = FOCAL_PX * BASELINE_MM
    disp = np.where(np.isfinite(z), fb / z - DOFFS, 1.0)
    exact = measure_vessels(disp, vessel, calib_for(W, H), json.loads(json.dumps(phantom())))
    assert exact["vessels"][0]["mean_abs_mm"] < 3e-3
    assert exact["vessels"][0]["pixels_missing_tube"] == 0
    # +0.5 px everywhere: the depth error by hand is fb / (d + 0.5 + doffs) - Z on each vessel pixel.
    write_sample(tmp_path / "s", (disp + 0.5).astype(np.float32), vessel)
    assert main(["measure", "--sample", str(tmp_path / "s"), "--label", "--out", str(tmp_path / "m")]) == 0
    doc = json.loads((tmp_path / "m" / "measure.json").read_text())
    by_hand = fb / (disp[vessel > 0] + 0.5 + DOFFS) - z[vessel > 0]
    v = doc["vessels"][0]
    assert v["mean_signed_mm"] == pytest.approx(by_hand.mean(), abs=5e-3)
    assert v["mean_abs_mm"] == pytest.approx(np.abs(by_hand).mean(), abs=5e-3)
    assert v["p95_abs_mm"] == pytest.approx(np.percentile(np.abs(by_hand), 95), abs=5e-3)
    assert (tmp_path / "m" / "measure_error.png").exists()


def phantom() -> dict:
    return {"vessels": [{"id": 1, "diameter_mm": 2 * R, "centerline_mm": [[-200.0, Y0, Z0], [200.0, Y0, Z0]]}]}


def test_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    z = cylinder_depth()
    write_sample(tmp_path, np.ones((H, W), np.float32), np.isfinite(z).astype(np.uint8))
    (tmp_path / "phantom.json").unlink()
    assert main(["measure", "--sample", str(tmp_path), "--label", "--out", str(tmp_path / "m")]) == 2
    err = capsys.readouterr().err
    assert f"{tmp_path / 'phantom.json'}: not found" in err, err
    assert main(["measure", "--sample", str(tmp_path), "--out", str(tmp_path / "m")]) == 2
    err = capsys.readouterr().err
    assert all(option in err for option in ("--checkpoint", "--method sgbm", "--disparity", "--label")), err


def test_a_disparity_of_another_size_is_named_with_its_file(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    write_sample(tmp_path / "s", np.ones((H, W), np.float32), np.isfinite(cylinder_depth()).astype(np.uint8))
    small = tmp_path / "small.pfm"
    write_pfm(small, np.ones((10, 12), np.float32))
    argv = ["measure", "--sample", str(tmp_path / "s"), "--disparity", str(small), "--out", str(tmp_path / "m")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and not (tmp_path / "m").exists()
    assert f"{small}: disparity 12 x 10 px and the sample's vessel mask" in err
    assert f"vessel0.png {W} x {H} px differ in size" in err, err


def test_sgbm_tuned_on_the_measured_sample_is_refused(tmp_path):
    """Measuring a sample with SGBM parameters tuned on that very sample is one clear error, before any matching."""
    from sdmnet.evaluation.sgbm import SGBMParams, save_params
    from sdmnet.reconstruction.measure import MeasureError
    from sdmnet.reconstruction.sources import sample_disparity

    sample = tmp_path / "data" / "val" / "00001"
    other = tmp_path / "data" / "val" / "00002"
    sample.mkdir(parents=True)
    other.mkdir(parents=True)
    params = tmp_path / "sgbm_params.json"
    save_params(params, SGBMParams(), tuned_on={"sample_paths": [str(sample.resolve())]}, grid={}, results=[])
    assert str(sample.resolve()) in json.loads(params.read_text())["tuned_on"]["sample_paths"]
    with pytest.raises(MeasureError, match="tuned on .*00001"):
        sample_disparity(sample, method="sgbm", sgbm_params=params)
    # another sample passes the check: it then fails only because the folder holds no images, naming the first one
    with pytest.raises(FormatError) as caught:
        sample_disparity(other, method="sgbm", sgbm_params=params)
    assert not isinstance(caught.value, MeasureError)
    assert str(other / "im0.png") in str(caught.value) and "not found" in str(caught.value)
