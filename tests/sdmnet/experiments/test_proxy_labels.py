"""The proxy-label score: by hand on a 2x4 map, and SGBM's proxy on pairs shifted by a known integer."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from sdm_synthetic import shifted_pair, write_sample
from tiny_model import ABLATION_PRESET

from sdmnet.cli import main
from sdmnet.experiments.proxy_labels import score_proxy

# The ablation tests' tiny preset with the proxy on (its SGBM at a 1 px pre-filter) and no perceptual term.
PRESET = ABLATION_PRESET.replace('perceptual = "random"', 'perceptual = "off"\nproxy = "sgbm"\nproxy_sigma_px = 1.0')


def test_score_by_hand() -> None:
    """Labels 10; proxy 10, 11 / 9, 12 on 4 of 8 pixels: kept 50 %, errors 0, 1, -1, 2 (MAE 1, bias 0.5)."""
    nan = np.nan
    label = np.full((2, 4), 10.0)
    proxy = np.array([[10.0, 11.0, nan, nan], [nan, 9.0, 12.0, nan]])
    filled = np.array([[10.0, 11.0, nan, nan], [9.0, 9.0, 12.0, nan]])  # the band x < 2 filled on row 1
    figures = score_proxy(proxy, filled, label, margin_px=2)
    assert figures["kept_pct"] == pytest.approx(50.0)
    assert (figures["mae_px"], figures["bias_px"]) == pytest.approx((1.0, 0.5))
    # band pixels 10, 11, 9, 9 against 10: |e| 0, 1, 1, 1 and e 0, +1, -1, -1
    assert (figures["border_mae_px"], figures["border_bias_px"]) == pytest.approx((0.75, -0.25))


def test_cli_scores_a_known_shift_and_each_setting(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    for k in range(2):
        left, right, disp = shifted_pair(40, 96, 6.0, 0.0, seed=k)  # d = 6 px everywhere
        write_sample(tmp_path / "data" / "val" / f"{k:05d}", left, right, disp)
    (tmp_path / "p.toml").write_text(PRESET)
    args = ["experiment", "proxy-labels", "--data", str(tmp_path / "data"), "--preset", str(tmp_path / "p.toml")]
    assert main([*args, "--block", "5", "9", "--out", str(tmp_path / "out")]) == 0
    doc = json.loads((tmp_path / "out" / "proxy_labels.json").read_text())
    assert [(v["block"], v["sigma_px"]) for v in doc["variants"]] == [(5, 1.0), (9, 1.0)]  # the preset's pre-filter
    assert doc["border_px"] == 16 and doc["window_px"] == [0.0, 16.0]
    assert doc["outside_window"] == {"labelled": 2 * 40 * 96, "outside": 0, "outside_pct": 0.0}
    for variant in doc["variants"]:
        mean = variant["mean"]
        assert mean["kept_pct"] > 70.0
        assert mean["mae_px"] < 0.25 and abs(mean["bias_px"]) < 0.25
        assert mean["border_mae_px"] < 0.5
    assert "| 9 | 1 |" in capsys.readouterr().out
    assert main([*args, "--block", "8", "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err
    assert "block 8" in err and "odd" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "bad" / "proxy_labels.json").exists()


def test_labels_outside_the_window_are_counted_and_warned(
    tmp_path: Path, capsys: pytest.CaptureFixture, caplog: pytest.LogCaptureFixture
) -> None:
    """A preset whose window [0, 16] px misses the data's d = 20 px keeps no pixel: 100 % outside, one warning."""
    left, right, disp = shifted_pair(40, 96, 20.0, 0.0, seed=0)
    disp[:10] = 12.0  # a quarter of the labels inside the window
    write_sample(tmp_path / "data" / "val" / "00000", left, right, disp)
    (tmp_path / "p.toml").write_text(PRESET)
    args = ["experiment", "proxy-labels", "--data", str(tmp_path / "data"), "--preset", str(tmp_path / "p.toml")]
    assert main([*args, "--out", str(tmp_path / "out")]) == 0
    doc = json.loads((tmp_path / "out" / "proxy_labels.json").read_text())
    assert doc["outside_window"] == {"labelled": 40 * 96, "outside": 30 * 96, "outside_pct": 75.0}
    assert "75.000 % of the labelled pixels lie outside the window" in capsys.readouterr().out
    warned = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert len(warned) == 1 and "75.000 %" in warned[0] and "[0, 16] px" in warned[0]
