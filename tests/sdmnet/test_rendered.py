"""SGBM, eval and measure on a tiny pair rendered by the real renderer (acrylic scene, tiny rig, test quality)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sdmnet.cli import main
from sdmnet.data.readers import read_ours
from sdmnet.evaluation.sgbm import SGBMMatcher, SGBMParams


@pytest.fixture(scope="module")
def rendered(tmp_path_factory: pytest.TempPathFactory) -> Path:
    render_sample = pytest.importorskip("render.sample_worker").render_sample
    folder = tmp_path_factory.mktemp("rendered") / "data" / "test" / "00000"
    render_sample("acrylic", "tiny", "test", 1, folder)
    return folder


def test_sgbm_on_a_rendered_pair(rendered: Path) -> None:
    sample = read_ours(rendered)
    pred = SGBMMatcher(SGBMParams(block_size=5))(sample.left, sample.right, sample.calib)
    err = abs(pred - sample.disp)[sample.masks["nocc"]]
    # 64 x 32 px, labels of about 7.5 px in a [0, 16) window: SGBM lands within about a pixel on average.
    assert err.mean() < 1.5
    assert (err < 2.0).mean() > 0.7


def test_measure_label_shows_the_plate_refraction(rendered: Path, tmp_path: Path) -> None:
    # The label says where the vessel appears through the 0.5 mm acrylic plate. Triangulating it with straight
    # rays puts the surface nearer by the plate's apparent-depth shift t (1 - 1/n) (paraxial, near-normal rays).
    assert main(["measure", "--sample", str(rendered), "--label", "--out", str(tmp_path / "m")]) == 0
    doc = json.loads((tmp_path / "m" / "measure.json").read_text())
    slab = json.loads((rendered / "phantom.json").read_text())["slab"]
    shift = slab["thickness_mm"] * (1.0 - 1.0 / slab["ior"])
    assert doc["all"]["scored_pixels"] > 50
    assert doc["all"]["mean_signed_mm"] == pytest.approx(-shift, abs=0.03)
    for vessel in doc["vessels"]:
        assert vessel["p95_abs_mm"] < shift + 0.06


def test_eval_cli_on_the_rendered_split(rendered: Path, tmp_path: Path) -> None:
    data = rendered.parent.parent
    assert (
        main(
            [
                "eval",
                "--data",
                str(data),
                "--method",
                "sgbm",
                "--sgbm-params",
                str(tmp_path / "p.json"),
                "--out",
                str(tmp_path / "e"),
            ]
        )
        == 2
    )  # no val split to tune on, and no stored parameters
    (tmp_path / "p.json").write_text(json.dumps({"params": {"block_size": 5}}))
    args = ["eval", "--data", str(data), "--method", "sgbm", "--sgbm-params", str(tmp_path / "p.json")]
    assert main([*args, "--out", str(tmp_path / "e")]) == 0
    doc = json.loads((tmp_path / "e" / "metrics.json").read_text())
    assert doc["mean"]["masks"]["nocc"]["mae_px"] < 1.5
    assert doc["mean"]["masks"]["vessel"]["n"] == 1
    assert doc["mean"]["reconstruction"]["ssim"] > 0.3
