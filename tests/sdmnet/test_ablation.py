"""``sdmnet experiment ablation``: the two variants differ only in the two switches; the table holds their scores."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from stereo_fixtures import write_ours_dataset

from sdmnet.ablation import run_ablation, variant_configs
from sdmnet.cli import main

TINY = """
[model]
max_disp = 16
min_disp = 0
feature_channels = 8
feature_blocks = [1, 1, 1, 1]
aggregation = "basic"
volume_channels = 8
basic_blocks = 1

[loss]
perceptual = "random"

[train]
iterations = 5
crop_height = 48
crop_width = 96
seed = 3
log_every = 1
curve_every = 1
checkpoint_every = 1
"""


def test_variants_share_everything_but_the_switches(tmp_path: Path) -> None:
    (tmp_path / "tiny.toml").write_text(TINY)
    configs = variant_configs(str(tmp_path / "tiny.toml"), iterations=2, seed=9)
    full, base = configs["full"], configs["baseline"]
    assert full.model == base.model and full.train == base.train
    assert full.train.iterations == 2 and full.train.seed == 9
    assert (full.loss.perceptual, full.loss.region) == ("random", True)
    assert (base.loss.perceptual, base.loss.region) == ("off", False)
    assert full.loss.w_a == base.loss.w_a and full.loss.w_c == base.loss.w_c and full.loss.w_s == base.loss.w_s


@pytest.mark.slow
def test_end_to_end_tiny(tmp_path: Path, one_thread: None) -> None:
    (tmp_path / "tiny.toml").write_text(TINY)
    write_ours_dataset(tmp_path / "data", (2, 0, 1))
    write_ours_dataset(tmp_path / "hand", (0, 0, 1))
    doc = run_ablation(
        tmp_path / "data", tmp_path / "abl", preset=str(tmp_path / "tiny.toml"), iterations=1, hand=tmp_path / "hand"
    )
    assert doc["perceptual"] == "random VGG16, seed 3"
    for name in ("full", "baseline"):
        run_config = json.loads((tmp_path / "abl" / name / "config.json").read_text())
        assert run_config["config"]["train"]["iterations"] == 1 and run_config["config"]["train"]["seed"] == 3
        ev = json.loads((tmp_path / "abl" / "eval" / name / "metrics.json").read_text())
        assert doc["variants"][name]["mae_all_px"] == ev["mean"]["masks"]["all"]["mae_px"]
        assert doc["variants"][name]["mae_vessel_px"] == ev["mean"]["masks"]["vessel"]["mae_px"]
        # SSIM and L1 come from the hand split when one is given (the paper's "true vascular" columns).
        ev_hand = json.loads((tmp_path / "abl" / "eval" / f"{name}-hand" / "metrics.json").read_text())
        assert doc["variants"][name]["ssim"] == ev_hand["mean"]["reconstruction"]["ssim"]
        assert doc["variants"][name]["l1"] == ev_hand["mean"]["reconstruction"]["l1"]
    table = (tmp_path / "abl" / "table3.md").read_text()
    assert "| Yes | " in table and "| No | " in table and "random VGG16, seed 3" in table
    # A second call reuses the finished runs (no 'checkpoint exists' refusal) and rewrites the same table.
    args = ["--data", str(tmp_path / "data"), "--preset", str(tmp_path / "tiny.toml"), "--hand", str(tmp_path / "hand")]
    assert main(["experiment", "ablation", *args, "--iterations", "1", "--out", str(tmp_path / "abl")]) == 0
    assert (tmp_path / "abl" / "table3.md").read_text() == table
