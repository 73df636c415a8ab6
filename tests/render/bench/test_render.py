"""``vein-factory bench render``: the reference's noise floor, the cache, and reproducible figures."""

from __future__ import annotations

import numpy as np
import pytest

from render.bench import render as bench_render
from render.cli import main


def test_noise_floor_is_the_reference_psnr_against_the_truth():
    """Half-vs-half PSNR + 6.02 dB equals the PSNR of the halves' mean against the noise-free image."""
    rng = np.random.default_rng(4)
    truth = rng.uniform(0.1, 0.9, size=(256, 512))
    sigma = 0.01  # per half
    half_a = truth + rng.normal(0.0, sigma, truth.shape)
    half_b = truth + rng.normal(0.0, sigma, truth.shape)
    ref = bench_render.Reference(0.5 * (half_a + half_b), half_a, half_b, spp=2)
    halves_db, floor_db = ref.noise_floor_db(peak=1.0)
    measured = 10.0 * np.log10(1.0 / np.mean((ref.image - truth) ** 2))
    assert floor_db == pytest.approx(measured, abs=0.1)
    assert floor_db - halves_db == pytest.approx(10.0 * np.log10(4.0))
    # by hand: the mean of two halves has noise sigma / sqrt(2)
    assert floor_db == pytest.approx(-10.0 * np.log10(sigma**2 / 2.0), abs=0.1)


@pytest.mark.slow
def test_bench_caches_its_reference_and_prints_the_same_figures(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(bench_render, "CACHE_DIR", tmp_path)
    args = ["bench", "render", "--scene", "acrylic", "--rig", "tiny", "--quality", "test"]
    args += ["--ref-spp", "2048", "--crop", "16x8", "--threads", "2"]
    printed = []
    for _ in range(2):
        assert main(args) == 0
        printed.append([line for line in capsys.readouterr().out.splitlines() if "reference" in line or "PSNR" in line])
    assert len(list(tmp_path.glob("render_reference_*.npz"))) == 1
    reference_line, figures = printed[0]
    assert "2048 spp" in reference_line and "16x8 crop" in reference_line
    # the second run reads the cached reference and renders the same pair: same PSNR and SSIM
    assert printed[1][0] == reference_line
    assert figures.split("|")[2:4] == printed[1][1].split("|")[2:4]
    # Monte Carlo noise variance goes as 1 / spp: a 1024-spp half is half-vs-half + 3 dB from the truth, so the
    # test preset's 64 raw spp should score 10 log10(16) dB less, plus the reference's own noise. One pair's figure
    # on 128 pixels is one draw: over render seeds 0-11 it spread over 18.8-21.1 dB, and their mean MSE gives 19.9 dB.
    halves_db = float(reference_line.split("half vs half")[1].split("dB")[0])
    raw_mse = 10.0 ** (-(halves_db + 10.0 * np.log10(2.0) - 10.0 * np.log10(1024 / 64)) / 10.0)
    ref_mse = 10.0 ** (-(halves_db + 10.0 * np.log10(4.0)) / 10.0)
    psnr = float(figures.split("PSNR")[1].split("dB")[0])
    assert psnr == pytest.approx(-10.0 * np.log10(raw_mse + ref_mse), abs=2.0)


def test_a_reference_spp_the_passes_cannot_give_is_refused_before_any_render(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(bench_render, "CACHE_DIR", tmp_path)
    args = ["bench", "render", "--scene", "acrylic", "--rig", "tiny", "--quality", "test", "--ref-spp"]
    assert main([*args, "5000"]) == 2
    err = capsys.readouterr().err
    assert "--ref-spp 5000: allowed: a multiple of 2048 (an even number of 1024-spp passes), e.g. 4096" in err
    assert not list(tmp_path.iterdir())  # no reference was rendered


@pytest.mark.parametrize(
    ("extra", "said"),
    [
        (["--quality", "test", "nosuch"], "unknown quality 'nosuch'; allowed: draft, final, quick, test"),
        (["--quality", "test", "--spp", "3"], "--spp 3: must be even (each view renders two independent halves)"),
        (["--quality", "test", "--max-depth", "4"], "--max-depth 4: below the rr_depth 8 of quality 'test'"),
    ],
)
def test_a_quality_or_override_no_preset_can_take_is_refused_before_the_reference(
    extra, said, tmp_path, monkeypatch, capsys
):
    """The reference crop renders for minutes at the default --ref-spp (80 s on the tiny rig); the presets and the
    overrides were read only after it, and an odd --spp was blamed on scenes/quality.toml."""

    def no_reference(*args, **kwargs):
        raise AssertionError("the reference was rendered before the presets were checked")

    monkeypatch.setattr(bench_render, "CACHE_DIR", tmp_path)
    monkeypatch.setattr(bench_render, "reference_crop", no_reference)
    assert main(["bench", "render", "--scene", "acrylic", "--rig", "tiny", *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and said in err[0], err
    assert not list(tmp_path.iterdir())
