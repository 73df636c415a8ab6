"""The search window from the rig: its arithmetic, its resolution in presets, position invariance, eval and predict."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from stereo_fixtures import write_ours_dataset
from torch import nn

from phantom.common.config import ConfigError
from render.formats import read_pfm
from render.rig import load_rig, window_from_range
from sdmnet.config import ModelConfig, load_run_config
from sdmnet.evaluation.run import evaluate
from sdmnet.nn.model import SDMNet
from sdmnet.window import edge_share, outside_share, resolve_model_table, warn_at_edges


def test_window_from_range_rounds_out_to_whole_levels() -> None:
    # By hand: [126.41 - 8, 158.01 + 8] = [118.41, 166.01] -> [116, 168]; [10.2, 42.0] -> [8, 44].
    assert window_from_range(126.41, 158.01, 8) == (116, 52)
    assert window_from_range(18.2, 34.0, 8) == (8, 36)
    assert window_from_range(18.2, 34.0, 0) == (16, 20)
    assert window_from_range(-3.0, 5.0, 4) == (-8, 20)
    with pytest.raises(ConfigError, match="multiple of 4"):
        window_from_range(18.2, 34.0, 6)


def test_rig_working_disparities_follow_the_pinhole_relation() -> None:
    for name in ("paper", "cpu", "tiny"):
        rig = load_rig(name)
        lo, hi = rig.working_disparities()
        near, far = rig.range_mm
        # Independent: d = f b / Z - doffs written out with the numbers of the rig's Middlebury calib.
        calib = rig.calib()
        f, b, doffs = calib.cam0[0, 0], calib.baseline_mm, calib.doffs
        assert (lo, hi) == pytest.approx((f * b / far - doffs, f * b / near - doffs), abs=1e-9)


def test_presets_take_the_rig_window_unless_set(tmp_path: Path) -> None:
    cpu, paper = load_run_config("cpu").model, load_run_config("paper").model
    assert (cpu.min_disp, cpu.max_disp, cpu.margin_px) == (8, 36, 44)
    assert (paper.min_disp, paper.max_disp, paper.margin_px) == (116, 52, 168)
    explicit = resolve_model_table({"rig": "cpu", "min_disp": 0, "max_disp": 48}, "x.toml")
    assert (explicit["min_disp"], explicit["max_disp"]) == (0, 48)
    with pytest.raises(ConfigError, match="set both min_disp and max_disp"):
        resolve_model_table({"rig": "cpu", "max_disp": 48}, "x.toml")
    rig_file = tmp_path / "bare.toml"
    rig_file.write_text("[rig]\nwidth = 64\nheight = 32\nfocal_px = 100.0\ncx = 31.5\ncy = 15.5\n")
    with pytest.raises(ConfigError, match="declares no working range"):
        resolve_model_table({"rig": str(rig_file)}, "x.toml")
    ranged = tmp_path / "ranged.toml"
    ranged.write_text("[rig]\nwidth = 64\nheight = 32\nfocal_px = 100.0\nrange_px = [10.0, 20.5]\n")
    got = resolve_model_table({"rig": str(ranged), "window_margin_px": 4}, "x.toml")
    assert (got["min_disp"], got["max_disp"]) == (4, 24)


class BlockFeatures(nn.Module):
    """Stand-in features: the image averaged over 4x4 cells, repeated to C channels (exact on 4x4 blocks)."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.channels = channels

    def forward(self, images: torch.Tensor, recompute: bool = False) -> torch.Tensor:
        return F.avg_pool2d(images, 4).repeat(1, self.channels, 1, 1)


class MatchScore(nn.Module):
    """Stand-in aggregation: score = -1e5 * sum |left half - right half| over the volume's channels."""

    def forward(self, volume: torch.Tensor) -> torch.Tensor:
        c = volume.shape[1] // 2
        return -1e5 * (volume[:, :c] - volume[:, c:]).abs().sum(1, keepdim=True)


def shifted_pair(shift: int, height: int = 32, width: int = 160) -> tuple[torch.Tensor, torch.Tensor]:
    """A pair of 4x4-block random textures with ``left(x) = right(x - shift)``: true disparity ``shift`` px."""
    cells = np.random.default_rng(3).random((height // 4, (width + shift) // 4))
    texture = np.kron(cells, np.ones((4, 4)))  # fresh blocks for the left image's first columns
    right = texture[:, shift:]
    left = np.concatenate([texture[:, :shift], right[:, : width - shift]], axis=1)
    return (torch.tensor(left, dtype=torch.float32)[None, None], torch.tensor(right, dtype=torch.float32)[None, None])


@pytest.mark.parametrize("window", [(0, 48), (16, 24), (20, 8), (8, 56), (-8, 40)])
def test_a_window_holding_the_labels_gives_the_same_disparities_wherever_it_sits(window: tuple[int, int]) -> None:
    min_disp, max_disp = window
    model = SDMNet(ModelConfig(min_disp=min_disp, max_disp=max_disp, feature_channels=2))
    model.features = BlockFeatures(2)
    model.aggregation = MatchScore()
    model.eval()
    left, right = shifted_pair(24)
    with torch.no_grad():
        d_left, d_right = model(left, right, both=True)
    # Columns whose partner x - d exists for every level of every window tried here ([-8, 64] px): 72 <= x < 144
    # in the left view, and the same columns of the mirrored pass, 16 <= x < 88, in the right view.
    assert d_left[..., 72:144].numpy() == pytest.approx(24.0, abs=1e-3)
    assert d_right[..., 16:88].numpy() == pytest.approx(24.0, abs=1e-3)


def test_eval_counts_the_labels_outside_the_window(tmp_path: Path) -> None:
    write_ours_dataset(tmp_path / "data", (0, 0, 2))

    class Windowed:
        name = "windowed"

        def __init__(self) -> None:
            self.config = {"model": {"min_disp": 8, "max_disp": 4}}

        def __call__(self, left: np.ndarray, right: np.ndarray, calib: object = None) -> np.ndarray:
            return np.full(left.shape, 10.0, dtype=np.float32)

    doc = evaluate(tmp_path / "data", "test", Windowed(), tmp_path / "eval")
    for sample in doc["samples"]:
        label = read_pfm(Path(sample["path"]) / "disp0.pfm")
        finite = label[np.isfinite(label)]
        outside = int(np.count_nonzero((finite < 8) | (finite > 12)))
        assert 0 < outside < finite.size  # the fixture's labels 6 + 0.05 y straddle the window
        assert sample["window"]["outside"] == outside and sample["window"]["labelled"] == finite.size
        assert sample["window"]["outside_pct"] == pytest.approx(100.0 * outside / finite.size)
    summary = (tmp_path / "eval" / "summary.md").read_text()
    assert "Search window [8, 12] px" in summary
    assert outside_share(None, (0, 4))["labelled"] == 0


def test_predict_warns_when_predictions_pile_up_at_the_edges(caplog: pytest.LogCaptureFixture) -> None:
    disp = np.full((10, 10), 20.0)
    disp[:2] = 8.4  # 20 % within 1 px of the low edge
    assert edge_share(disp, (8, 44)) == pytest.approx(0.2)
    with caplog.at_level(logging.WARNING, logger="veinstereo.sdmnet"):
        assert warn_at_edges(disp, (8, 44), "pair") == pytest.approx(0.2)
    assert all(fact in caplog.text for fact in ("pair", "20.0 %", "[8, 44]"))  # the source, the share, the window
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="veinstereo.sdmnet"):
        warn_at_edges(np.full((10, 10), 20.0), (8, 44), "pair")
    assert not caplog.text
