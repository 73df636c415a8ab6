"""SDMNet presets: the paper's values, the cpu preset's window, one-line errors."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from phantom.common.config import ConfigError
from sdmnet.config import LossConfig, ModelConfig, load_run_config, with_overrides


def test_paper_preset_has_the_values_of_section_5_1() -> None:
    cfg = load_run_config("paper")
    assert (cfg.train.crop_height, cfg.train.crop_width, cfg.train.batch_size) == (256, 512, 1)
    assert (cfg.train.lr, cfg.train.lr_after_drop, cfg.train.lr_drop_at) == (1e-3, 1e-4, 4000)
    assert (cfg.train.beta1, cfg.train.beta2) == (0.9, 0.999)
    assert (cfg.loss.w_a, cfg.loss.w_s, cfg.loss.w_c, cfg.loss.w_p) == (1.0, 0.1, 1.5, 0.3)
    # The window follows the paper rig's working range (360-450 mm: 126.4-158.0 px) instead of the paper's
    # [0, 160]; the region strategy's margin is the window's top.
    assert (cfg.model.min_disp, cfg.model.max_disp, cfg.model.margin_px) == (116, 52, 168)


def test_cpu_preset_searches_the_cpu_rig_window() -> None:
    cfg = load_run_config("cpu")
    assert (cfg.model.min_disp, cfg.model.max_disp) == (8, 36)  # 18.2-34.0 px with 8 px to spare
    assert (cfg.train.crop_height, cfg.train.crop_width) == (64, 256)  # bands of the 128x256 images


def test_bad_preset_and_bad_values_are_one_line(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="unknown preset 'nope'"):
        load_run_config("nope")
    bad = tmp_path / "bad.toml"
    bad.write_text("[model]\nmax_disp = -4\n")
    with pytest.raises(ConfigError) as out_of_range:
        load_run_config(bad)
    assert all(fact in str(out_of_range.value) for fact in ("bad.toml", "'model.max_disp'", "-4"))
    bad.write_text("[train]\nlearning_rate = 1.0\n")
    with pytest.raises(ConfigError, match="unknown key 'train.learning_rate'"):
        load_run_config(bad)
    with pytest.raises(ConfigError, match="multiple of 4"):
        ModelConfig(max_disp=50)


def test_paper_presets_keep_the_papers_losses_and_network() -> None:
    """`paper` and `cpu_paper` train the paper's loss and PSMNet's network: none of our recipe's switches."""
    for name in ("paper", "cpu_paper"):
        cfg = load_run_config(name)
        loss, model = cfg.loss, cfg.model
        assert (loss.proxy, loss.region, loss.region_mode, loss.edge_gain) == ("off", True, "fixed", 1.0)
        assert (loss.w_a, loss.w_s, loss.w_c, loss.w_p) == (1.0, 0.1, 1.5, 0.3)
        assert (model.feature_width, model.feature_blocks, model.aggregation) == (32, (3, 16, 3, 3), "hourglass")
        assert (model.batch_norm, model.border_fill, loss.ssim_window) == ("running", "off", 3)
    # the loss defaults are the paper's, so a preset that names none of the new keys trains the paper's loss
    assert (LossConfig().proxy, LossConfig().region_mode, ModelConfig().batch_norm) == ("off", "fixed", "running")


def test_cpu_preset_is_our_recipe() -> None:
    """`cpu` is ours: SGBM proxy labels, batch statistics, the small network, no VGG; the paper's region cut."""
    cfg = load_run_config("cpu")
    assert (cfg.loss.proxy, cfg.loss.region_mode, cfg.loss.w_p, cfg.loss.perceptual) == ("sgbm", "fixed", 0, "off")
    assert (cfg.model.feature_width, cfg.model.feature_blocks, cfg.model.aggregation) == (16, (1, 1, 1, 1), "basic")
    assert (cfg.model.batch_norm, cfg.model.mirror, cfg.model.border_fill) == ("batch", "features", "row")
    assert (cfg.loss.proxy_fill, cfg.loss.ssim_window) == ("surface", 3)
    assert (cfg.train.iterations, cfg.train.lr_drop_at) == (1200, 975)


def test_a_run_config_built_in_python_refuses_wrong_types() -> None:
    """``region="no"`` is a true value: it switched the region strategy on; ``iterations="5"`` passed as a string."""
    from dataclasses import replace

    from sdmnet.config import TrainConfig

    with pytest.raises(ConfigError, match=r"^key 'region' = 'no' must be true or false$"):
        LossConfig(region="no")
    with pytest.raises(ConfigError, match=r"^key 'iterations' = '5' must be an integer$"):
        replace(load_run_config("cpu").train, iterations="5")
    with pytest.raises(ConfigError, match=r"^key 'lr' = '1e-3' must be a number$"):
        TrainConfig(lr="1e-3")


def test_overrides_from_python_are_checked_as_a_presets_keys_are() -> None:
    """``with_overrides`` names the section, the key and the allowed ones instead of TypeError or AttributeError,
    and checks the type too: ``iterations='abc'`` was taken without a word and failed later in training."""
    cfg = load_run_config("cpu")
    cases = [
        ({"train": {"iters": 5}}, "with_overrides: unknown key 'train.iters'; allowed keys in [train]: batch_size, "),
        ({"trian": {"iterations": 5}}, "with_overrides: unknown section 'trian'; allowed: model, loss, train, augment"),
        ({"train": 5}, "with_overrides: train = 5: allowed: a mapping {key: value} of [train] keys, or None"),
        ({"train": {1: 5}}, "with_overrides: key 1 of [train] is no key name; allowed: str keys"),
        ({"train": {"iterations": "abc"}}, "with_overrides: key 'train.iterations' = 'abc' must be an integer"),
        ({"train": {"flip_rows": 1.5}}, "with_overrides: key 'train.flip_rows' = 1.5 is out of range; allowed: >= 0"),
    ]
    for sections, message in cases:
        with pytest.raises(ConfigError, match=re.escape(message)):
            with_overrides(cfg, **sections)
    with pytest.raises(ConfigError, match=re.escape("with_overrides: config = None: allowed: a RunConfig")):
        with_overrides(None, train={"iterations": 5})
    changed = with_overrides(cfg, train={"iterations": 7}, model={"recompute": "all"}, loss=None, augment={})
    assert (changed.train.iterations, changed.model.recompute) == (7, "all")
    assert changed.loss == cfg.loss and changed.augment == cfg.augment and changed.train.seed == cfg.train.seed
