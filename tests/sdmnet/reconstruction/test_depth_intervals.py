"""Depth with error bars: per-pixel intervals by hand, vessel coverage, PLY properties, calibration files, and an
SDMNet checkpoint end to end (``sdmnet measure`` fitting its scale on DATA/val, ``sdmnet predict``)."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh
from cylinder_sample import H, W, cylinder_depth, write_sample
from stereo_fixtures import BASELINE_MM, DOFFS, FOCAL_PX, calib_for, write_ours_dataset

from render.formats import read_pfm, write_pfm
from sdmnet.cli import main
from sdmnet.evaluation.methods import EvalError
from sdmnet.reconstruction.intervals import GAUSSIAN_WHY, depth_interval, method_scale
from sdmnet.reconstruction.predict import predict_all, predict_pair

FB = FOCAL_PX * BASELINE_MM  # 10000 px mm
Z95 = 1.959963984540054


def error_lines(capsys: pytest.CaptureFixture) -> list[str]:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return [line for line in err.splitlines() if line.startswith("sdmnet: error")]


def write_calibration(path: Path, scale95: float, measure: str = "spread") -> Path:
    doc = {"method": "m", "fitted": True, "split": "val", "scales": {measure: {"0.68": scale95 / 2, "0.95": scale95}}}
    path.write_text(json.dumps(doc))
    return path


# ------------------------------------------------------------------------------------------ per pixel
def test_interval_of_constant_maps_by_hand() -> None:
    calib = calib_for(8, 4)  # f 200 px, baseline 50 mm, doffs 10 px
    z_lo, z_hi = depth_interval(np.full((4, 8), 10.0), np.full((4, 8), 2.0), 1.5, calib)
    # h = 1.5 * 2 = 3 px: [10000 / (10 + 3 + 10), 10000 / (10 - 3 + 10)] mm.
    np.testing.assert_allclose(z_lo, 10000.0 / 23.0)
    np.testing.assert_allclose(z_hi, 10000.0 / 17.0)
    disp = np.array([[-5.0, 10.0, np.inf, 10.0]])
    spread = np.array([[6.0, np.inf, 1.0, np.nan]])
    z_lo, z_hi = depth_interval(disp, spread, 1.0, calib_for(4, 1))
    # d - h + doffs = -1 <= 0: unbounded above; an unknown spread: [0, inf]; no disparity: nan.
    assert z_lo[0, 0] == pytest.approx(10000.0 / 11.0) and z_hi[0, 0] == math.inf
    assert (z_lo[0, 1], z_hi[0, 1]) == (0.0, math.inf) and (z_lo[0, 3], z_hi[0, 3]) == (0.0, math.inf)
    assert np.isnan(z_lo[0, 2]) and np.isnan(z_hi[0, 2])


# ------------------------------------------------------------------------------------- sdmnet measure
def offset_sample(folder: Path, spread_px: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cylinder sample whose 'label' is the true disparity + 0.5 px, and a constant spread map."""
    z = cylinder_depth()
    vessel = np.isfinite(z).astype(np.uint8)
    true_disp = np.where(np.isfinite(z), FB / z - DOFFS, 1.0)
    write_sample(folder, (true_disp + 0.5).astype(np.float32), vessel)
    write_pfm(folder / "spread.pfm", np.full((H, W), spread_px, np.float32))
    return z, vessel, true_disp


def run_measure(sample: Path, out: Path, *extra: str) -> dict:
    args = ["measure", "--sample", str(sample), "--label", "--uncertainty", str(sample / "spread.pfm")]
    assert main([*args, *extra, "--out", str(out)]) == 0
    return json.loads((out / "measure.json").read_text())


@pytest.mark.parametrize(("spread_px", "covered"), [(0.3, 100.0), (0.2, 0.0)])
def test_coverage_of_a_known_offset(tmp_path: Path, spread_px: float, covered: float) -> None:
    """The disparity is 0.5 px off everywhere: h = 1.96 * 0.3 = 0.59 px holds the truth, 1.96 * 0.2 = 0.39 does not."""
    z, vessel, true_disp = offset_sample(tmp_path / "s", spread_px)
    doc = run_measure(tmp_path / "s", tmp_path / "m")
    assert doc["interval"]["scale"] == pytest.approx(Z95)
    assert doc["interval"]["calibration"]["source"] == "gaussian"
    assert GAUSSIAN_WHY in doc["interval"]["calibration"]["why"]
    v, a = doc["vessels"][0], doc["all"]
    assert v["coverage_pct"] == covered and a["coverage_pct"] == covered
    d = (true_disp + 0.5).astype(np.float32).astype(np.float64)[vessel > 0]
    h = Z95 * np.float32(spread_px)
    lo, hi = FB / (d + h + DOFFS), FB / (d - h + DOFFS)
    assert v["depth_mm"] == pytest.approx((FB / (d + DOFFS)).mean(), rel=1e-9)
    assert v["depth_lo_mm"] == pytest.approx(lo.mean(), rel=1e-6)
    assert v["depth_hi_mm"] == pytest.approx(hi.mean(), rel=1e-6)
    assert v["mean_half_width_mm"] == pytest.approx((0.5 * (hi - lo)).mean(), rel=1e-6)
    assert v["true_depth_mm"] == pytest.approx(z[vessel > 0].mean(), abs=5e-3)
    assert v["true_depth_inside"] is (covered == 100.0)
    assert v["unbounded_pixels"] == 0
    assert "fully correlated" in doc["interval"]["vessel_definition"]
    table = (tmp_path / "m" / "measure.md").read_text()
    assert "coverage %" in table and f"| {covered:.1f} |" in table
    assert (tmp_path / "m" / "measure_error.png").exists()


def test_without_a_spread_the_output_is_unchanged(tmp_path: Path) -> None:
    offset_sample(tmp_path / "s", 0.3)
    assert main(["measure", "--sample", str(tmp_path / "s"), "--label", "--out", str(tmp_path / "m")]) == 0
    doc = json.loads((tmp_path / "m" / "measure.json").read_text())
    assert "interval" not in doc and "coverage_pct" not in doc["vessels"][0]
    assert "coverage" not in (tmp_path / "m" / "measure.md").read_text()


def test_calibration_file_sets_the_scale(tmp_path: Path) -> None:
    offset_sample(tmp_path / "s", 0.2)
    cal = write_calibration(tmp_path / "calibration.json", 3.0)
    doc = run_measure(tmp_path / "s", tmp_path / "m", "--calibration", str(cal))
    assert doc["interval"]["scale"] == 3.0
    assert doc["interval"]["calibration"] == {"source": "file", "file": str(cal)}
    # h = 3 * 0.2 = 0.6 px > 0.5 px: covered, where the Gaussian 0.39 px was not.
    assert doc["vessels"][0]["coverage_pct"] == 100.0


@pytest.mark.parametrize("problem", ["missing", "other-measure", "not-fitted", "size", "sgbm"])
def test_bad_calibration_or_map_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture, problem: str) -> None:
    offset_sample(tmp_path / "s", 0.3)
    cal = tmp_path / "calibration.json"
    if problem == "other-measure":
        write_calibration(cal, 2.0, measure="entropy")
    elif problem == "not-fitted":
        cal.write_text(json.dumps({"fitted": False, "why": "no val folder"}))
    elif problem == "size":
        write_pfm(tmp_path / "s" / "spread.pfm", np.ones((H, W - 1), np.float32))
        write_calibration(cal, 2.0)
    sample = str(tmp_path / "s")
    if problem == "sgbm":
        args = ["measure", "--sample", sample, "--method", "sgbm", "--calibration", str(write_calibration(cal, 2.0))]
    else:
        args = ["measure", "--sample", sample, "--label", "--uncertainty", f"{sample}/spread.pfm", "--calibration"]
        args.append(str(cal))
    assert main([*args, "--out", str(tmp_path / "m")]) == 2
    lines = error_lines(capsys)
    expected = {
        "missing": "calibration file not found",
        "other-measure": "no calibration of measure 'spread'",
        "not-fitted": "holds no fitted calibration (no val folder)",
        "size": f"uncertainty map {W - 1} x {H} but the disparity is {W} x {H}",
        "sgbm": "SGBM gives no spread",
    }[problem]
    assert len(lines) == 1 and expected in lines[0], lines
    assert not (tmp_path / "m").exists()  # nothing half-written


# ------------------------------------------------------------------------------------- sdmnet predict
class Spread:
    """A constant disparity with a constant spread, as a method with an interval measure."""

    name = "spread"
    interval_measures = ("spread",)

    def __init__(self, disp: float, spread: float) -> None:
        self.disp, self.spread = disp, spread
        self.config: dict = {}
        self.uncertainty_measures = {"spread": "px", "entropy": "nats"}

    def __call__(self, left: np.ndarray, right: np.ndarray, calib: object = None) -> np.ndarray:
        return np.full(left.shape, self.disp, np.float32)

    def predict_uncertain(self, left, right, calib=None):
        maps = {"spread": np.full(left.shape, self.spread, np.float32), "entropy": np.ones(left.shape, np.float32)}
        return self(left, right, calib), maps


def read_ply(path: Path) -> tuple[list[str], np.ndarray]:
    """The property lines of a binary little-endian PLY and its vertices, parsed by hand."""
    raw = path.read_bytes()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    header = raw[:end].decode("ascii").splitlines()
    assert header[1] == "format binary_little_endian 1.0"
    props = [line.split()[1:] for line in header if line.startswith("property")]
    types = {"float": "<f4", "uchar": "u1"}
    records = np.frombuffer(raw[end:], dtype=[(name, types[kind]) for kind, name in props])
    assert f"element vertex {records.shape[0]}" in header
    return [name for _, name in props], records


def test_predict_writes_the_depth_interval_and_ply_properties(tmp_path: Path) -> None:
    calib = calib_for(96, 48)
    left = np.tile(np.linspace(0, 1, 96), (48, 1))
    mask = np.zeros((48, 96), np.uint8)
    mask[10:12, 20:30] = 1
    doc = predict_pair(Spread(15.0, 1.0), left, left, calib, tmp_path, vessel_mask=mask)
    # h = 1.96 px: Z in [10000 / (15 + 1.96 + 10), 10000 / (15 - 1.96 + 10)] mm.
    lo, hi = FB / (25.0 + Z95), FB / (25.0 - Z95)
    np.testing.assert_allclose(read_pfm(tmp_path / "depth0_lo.pfm"), lo, rtol=1e-6)
    np.testing.assert_allclose(read_pfm(tmp_path / "depth0_hi.pfm"), hi, rtol=1e-6)
    np.testing.assert_allclose(read_pfm(tmp_path / "unc0_spread.pfm"), 1.0)
    for name in ("points.ply", "vessels.ply"):
        props, records = read_ply(tmp_path / name)
        assert props == ["x", "y", "z", "intensity", "z_lo", "z_hi"]
        np.testing.assert_allclose(records["z"], 400.0, rtol=1e-6)
        np.testing.assert_allclose(records["z_lo"], lo, rtol=1e-6)
        np.testing.assert_allclose(records["z_hi"], hi, rtol=1e-6)
    _, vessels = read_ply(tmp_path / "vessels.ply")
    np.testing.assert_array_equal(vessels["intensity"][:10], np.rint(left[10, 20:30] * 255).astype(np.uint8))
    cloud = trimesh.load(tmp_path / "points.ply")  # still readable by a common reader
    assert isinstance(cloud, trimesh.PointCloud) and cloud.vertices.shape == (48 * 96, 3)
    interval = doc["interval"]
    assert interval["measure"] == "spread" and interval["scale"] == pytest.approx(Z95)
    assert interval["calibration"] == {"source": "gaussian", "why": GAUSSIAN_WHY}
    assert interval["files"] == ["depth0_lo.pfm", "depth0_hi.pfm"]
    assert set(doc["uncertainty"]["measures"]) == {"spread", "entropy"}
    written = json.loads((tmp_path / "predict.json").read_text())
    assert written == doc
    assert all((tmp_path / f).exists() for f in doc["files"])
    assert {"unc0_entropy.png", "unc0_spread.png", "depth0_hi.pfm"} <= set(doc["files"])


def test_predict_calibration_file(tmp_path: Path) -> None:
    from stereo_fixtures import write_ours_sample

    from sdmnet.data.pairs import find_pairs

    write_ours_sample(tmp_path / "pair")
    (ref,) = find_pairs(tmp_path / "pair", "").pairs
    cal = write_calibration(tmp_path / "calibration.json", 3.0)
    jobs = [(ref, tmp_path / "pair" / "calib.txt", tmp_path / "o")]
    predict_all(Spread(15.0, 1.0), jobs, calibration=cal)
    doc = json.loads((tmp_path / "o" / "predict.json").read_text())
    assert doc["interval"]["scale"] == 3.0 and doc["interval"]["calibration"]["source"] == "file"
    np.testing.assert_allclose(read_pfm(tmp_path / "o" / "depth0_hi.pfm"), FB / (25.0 - 3.0), rtol=1e-6)
    with pytest.raises(EvalError, match="calibration file not found"):
        predict_all(Spread(15.0, 1.0), jobs, calibration=tmp_path / "none.json")
    from sdmnet.evaluation.stereo_confidence import ConfidentSGBM

    with pytest.raises(EvalError, match="no spread in px"):
        method_scale(ConfidentSGBM(), cal)
    assert method_scale(ConfidentSGBM()) is None


# ------------------------------------------------------------------------------- a checkpoint, end to end
def write_checkpoint(path: Path) -> None:
    """An untrained (seeded) tiny SDMNet in the trainer's checkpoint format."""
    import torch
    from tiny_model import TINY_MODEL

    from sdmnet.config import RunConfig, to_dict
    from sdmnet.nn.checkpoint import CHECKPOINT_FORMAT
    from sdmnet.nn.model import SDMNet

    torch.manual_seed(0)
    model = SDMNet(TINY_MODEL)
    config = to_dict(RunConfig(model=TINY_MODEL))
    torch.save({"format": CHECKPOINT_FORMAT, "iteration": 0, "model": model.state_dict(), "config": config}, path)


def add_phantom(sample: Path) -> None:
    """A tube along x seen on rows 20-27 (write_ours_sample's vessel stripe): radius 15 mm at 600 mm."""
    tube = {"id": 1, "diameter_mm": 30.0, "centerline_mm": [[-300.0, 0.0, 600.0], [300.0, 0.0, 600.0]]}
    (sample / "phantom.json").write_text(json.dumps({"units": "mm", "vessels": [tube]}))


def hand_conformal_scale(predictor, samples: list[Path], vessels: bool = False) -> float:
    """The conformal 95 % scale by hand, on every labelled val pixel or on the vessel pixels alone."""
    from render.formats import load_sample

    residuals = []
    for folder in samples:
        s = load_sample(folder)
        disp, maps = predictor.predict_uncertain(s.im0, s.im1, s.calib)
        labelled = np.isfinite(s.disp0) & ((s.vessel0 > 0) if vessels else True)
        err, u = np.abs(disp - s.disp0)[labelled], maps[predictor.interval_measures[0]][labelled].astype(np.float64)
        residuals.append(err[u > 0] / u[u > 0])
    r = np.sort(np.concatenate(residuals))
    return float(r[math.ceil((r.size + 1) * 0.95) - 1])


def test_measure_takes_the_inference_flags(tmp_path: Path, one_thread: None) -> None:
    """``measure --border-fill row --view-fusion mean`` measures the map ``load_predictor`` gives with those
    settings (the vessel's mean depth error by hand) and records them in ``measure.json``."""
    from render.formats import load_sample
    from sdmnet.evaluation.inference import load_predictor
    from sdmnet.reconstruction.measure import pixel_rays, true_top_depth, vessel_tubes

    data = tmp_path / "data"
    write_ours_dataset(data, (0, 0, 1))
    sample = data / "test" / "00000"
    add_phantom(sample)
    write_checkpoint(tmp_path / "ckpt.pt")
    flags = ["--border-fill", "row", "--view-fusion", "mean"]
    args = ["measure", "--sample", str(sample), "--checkpoint", str(tmp_path / "ckpt.pt"), *flags]
    assert main([*args, "--out", str(tmp_path / "m")]) == 0
    doc = json.loads((tmp_path / "m" / "measure.json").read_text())
    assert {k: doc["method_config"]["model"][k] for k in ("border_fill", "view_fusion")} == {
        "border_fill": "row",
        "view_fusion": "mean",
    }
    s = load_sample(sample)
    disp = load_predictor(tmp_path / "ckpt.pt", border_fill="row", view_fusion="mean")(s.im0, s.im1, s.calib)
    rows, cols = np.nonzero(s.vessel0 == 1)
    tube = vessel_tubes(json.loads((sample / "phantom.json").read_text())["vessels"][0])
    z_true = true_top_depth(pixel_rays(rows, cols, s.calib), tube)
    d = disp[rows, cols].astype(np.float64)
    ok = np.isfinite(z_true) & (d + DOFFS > 0)
    z_rec = FB / (d[ok] + DOFFS)
    assert doc["vessels"][0]["mean_abs_mm"] == pytest.approx(np.abs(z_rec - z_true[ok]).mean(), rel=1e-4)


def test_checkpoint_measure_and_predict(tmp_path: Path, one_thread: None) -> None:
    from sdmnet.evaluation.inference import load_predictor

    data = tmp_path / "data"
    write_ours_dataset(data, (0, 2, 1))  # val 00000, 00001; test 00002
    sample = data / "test" / "00002"
    add_phantom(sample)
    ckpt = tmp_path / "ckpt.pt"
    write_checkpoint(ckpt)
    assert main(["measure", "--sample", str(sample), "--checkpoint", str(ckpt), "--out", str(tmp_path / "m")]) == 0
    doc = json.loads((tmp_path / "m" / "measure.json").read_text())
    cal = doc["interval"]["calibration"]
    assert cal["source"] == "fitted" and cal["pairs"] == 2 and "split conformal" in cal["procedure"]
    predictor = load_predictor(ckpt)
    val = [data / "val" / "00000", data / "val" / "00001"]
    assert doc["interval"]["scale"] == pytest.approx(hand_conformal_scale(predictor, val), rel=1e-5)
    # the vessel pixels are measured with the scale fitted on the val pairs' vessel pixels alone
    scale = hand_conformal_scale(predictor, val, vessels=True)
    assert doc["interval"]["vessel_scale"] == pytest.approx(scale, rel=1e-5)
    # coverage by hand: the vessel pixels whose true depth lies in [Z(d + h), Z(d - h)]
    from render.formats import load_sample
    from sdmnet.reconstruction.measure import pixel_rays, true_top_depth, vessel_tubes

    s = load_sample(sample)
    disp, maps = predictor.predict_uncertain(s.im0, s.im1, s.calib)
    rows, cols = np.nonzero(s.vessel0 == 1)
    tube = vessel_tubes(json.loads((sample / "phantom.json").read_text())["vessels"][0])
    z_true = true_top_depth(pixel_rays(rows, cols, s.calib), tube)
    d, h = (
        disp[rows, cols].astype(np.float64),
        scale * maps[predictor.interval_measures[0]][rows, cols].astype(np.float64),
    )
    ok = np.isfinite(z_true) & (d + DOFFS > 0)
    hi = np.where(d - h + DOFFS > 0, FB / (d - h + DOFFS), np.inf)
    inside = (FB / (d + h + DOFFS) <= z_true) & (z_true <= hi)
    assert doc["vessels"][0]["coverage_pct"] == pytest.approx(100.0 * inside[ok].mean(), abs=1e-6)
    assert doc["vessels"][0]["scored_pixels"] == int(ok.sum())

    # a test sample with the pixels of a val pair: the scale is not fitted on it, and measure.json says why
    twin = data / "test" / "00003"
    shutil.copytree(data / "val" / "00000", twin)
    add_phantom(twin)
    assert main(["measure", "--sample", str(twin), "--checkpoint", str(ckpt), "--out", str(tmp_path / "t")]) == 0
    cal = json.loads((tmp_path / "t" / "measure.json").read_text())["interval"]["calibration"]
    assert cal["source"] == "gaussian" and "val pairs have the pixels of scored pairs" in cal["why"]

    # sdmnet predict: the spread map, the depth interval, the PLY properties
    assert main(["predict", "--input", str(sample), "--checkpoint", str(ckpt), "--out", str(tmp_path / "p")]) == 0
    pdoc = json.loads((tmp_path / "p" / "predict.json").read_text())
    measure = predictor.interval_measures[0]  # spread_lr: the spread plus the two views' disagreement
    assert pdoc["interval"]["measure"] == measure and pdoc["interval"]["calibration"]["source"] == "gaussian"
    np.testing.assert_allclose(read_pfm(tmp_path / "p" / f"unc0_{measure}.pfm"), maps[measure], rtol=1e-5, atol=1e-6)
    props, records = read_ply(tmp_path / "p" / "vessels.ply")
    assert props[-2:] == ["z_lo", "z_hi"] and (records["z_lo"] <= records["z"]).all()
    assert (records["z"] <= records["z_hi"]).all()
