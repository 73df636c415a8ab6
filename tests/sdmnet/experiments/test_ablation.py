"""``sdmnet experiment ablation``: four variants differing only in the two switches, several seeds, intervals."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from stereo_fixtures import write_ours_dataset
from tiny_model import ABLATION_PRESET as TINY

from phantom.common.replace_out import RECORD_FILE
from render.formats import read_pfm, read_png
from sdmnet.cli import main
from sdmnet.data.pairs import find_pairs
from sdmnet.experiments.ablation import run_ablation, variant_configs
from sdmnet.experiments.regions import region_masks
from sdmnet.experiments.report import VARIANTS


def test_variants_share_everything_but_the_switches(tmp_path: Path) -> None:
    (tmp_path / "tiny.toml").write_text(TINY)
    configs = variant_configs(str(tmp_path / "tiny.toml"), iterations=2, seed=9)
    assert list(configs) == ["full", "no-region", "no-perceptual", "baseline"]
    for name, (p_on, r_on) in VARIANTS.items():
        config = configs[name]
        assert config.model == configs["full"].model and config.train == configs["full"].train
        assert (config.loss.perceptual, config.loss.region) == ("random" if p_on else "off", r_on)
        assert (config.loss.w_a, config.loss.w_c, config.loss.w_s) == (
            configs["full"].loss.w_a,
            configs["full"].loss.w_c,
            configs["full"].loss.w_s,
        )
    assert configs["full"].train.iterations == 2 and configs["full"].train.seed == 9
    assert configs["full"].model.precision == "float32"  # TINY leaves the default


def test_precision_override_reaches_every_variant(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "tiny.toml").write_text(TINY)
    configs = variant_configs(str(tmp_path / "tiny.toml"), precision="bfloat16")
    assert {c.model.precision for c in configs.values()} == {"bfloat16"}
    assert configs["full"].model.max_disp == 16 and configs["full"].train.seed == 3
    assert main(["experiment", "ablation", "--data", "d", "--out", "o", "--precision", "float16"]) == 2
    err = capsys.readouterr().err
    assert "--precision" in err and "'float16'" in err, err
    assert all(f"'{allowed}'" in err for allowed in ("float32", "bfloat16", "auto")), err


def test_region_masks_split_the_labels() -> None:
    disp = np.full((4, 10), 5.0)
    disp[0, 0] = np.inf
    vessel = np.zeros((4, 10), dtype=np.uint8)
    vessel[2, 1:8] = 1
    regions = region_masks(disp, vessel, margin_px=3)
    assert regions["vessel"].sum() == 7
    # Columns 0-2 outside the vessel, less the unlabelled corner: 12 - 2 (vessel) - 1 (no label).
    assert regions["border"].sum() == 9 and not regions["border"][:, 3:].any()
    total = regions["vessel"].astype(int) + regions["border"] + regions["rest"]
    assert np.array_equal(total, np.isfinite(disp).astype(int))


@pytest.mark.slow
def test_end_to_end_tiny_two_seeds(tmp_path: Path, one_thread: None, capsys: pytest.CaptureFixture) -> None:
    (tmp_path / "tiny.toml").write_text(TINY)
    write_ours_dataset(tmp_path / "data", (2, 0, 2))
    write_ours_dataset(tmp_path / "hand", (0, 0, 1))
    abl = tmp_path / "abl"
    doc = run_ablation(
        tmp_path / "data",
        abl,
        preset=str(tmp_path / "tiny.toml"),
        iterations=1,
        hand=tmp_path / "hand",
        seeds=[3, 4],
        precision="auto",
    )
    assert doc["perceptual"] == "random VGG16, seed 3" and doc["seeds"] == [3, 4]
    samples = [ref.load() for ref in find_pairs(tmp_path / "data", "test").pairs]
    for name, (p_on, r_on) in VARIANTS.items():
        per_seed = []
        for seed in (3, 4):
            recorded = json.loads((abl / "runs" / f"{name}-seed{seed}" / "config.json").read_text())
            run_config = recorded["config"]
            # --precision auto reached every run: resolved once, stored concretely.
            assert recorded["precision"]["requested"] == "auto"
            assert run_config["model"]["precision"] == recorded["precision"]["used"] in ("float32", "bfloat16")
            assert run_config["train"]["iterations"] == 1 and run_config["train"]["seed"] == seed
            assert run_config["loss"]["region"] is r_on and (run_config["loss"]["perceptual"] != "off") is p_on
            ev = json.loads((abl / "eval" / f"{name}-seed{seed}" / "metrics.json").read_text())
            per_seed.append(ev["mean"]["masks"]["all"]["mae_px"])
        figure = doc["variants"][name]["summary"]["masks"]["all"]["mae_px"]
        # Mean and spread over the seeds are those of the seeds' own evaluations.
        assert figure["per_seed"] == pytest.approx(per_seed)
        assert figure["mean"] == pytest.approx(np.mean(per_seed))
        assert figure["sd"] == pytest.approx(np.std(per_seed, ddof=1))
        assert figure["interval"]["lo"] <= figure["mean"] <= figure["interval"]["hi"]
        assert figure["interval"]["n"] == 2 and figure["interval"]["seeds"] == 2
        # The vessel region's MAE, recomputed from the written predictions, is the vessel mask's.
        vessel = doc["variants"][name]["summary"]["regions"]["vessel"]["mae_px"]["mean"]
        errs = []
        for seed in (3, 4):
            for sample in samples:
                pred = read_pfm(abl / "eval" / f"{name}-seed{seed}" / "samples" / sample.name / "disp0.pfm")
                on = np.isfinite(sample.disp) & (sample.vessel > 0)
                errs.append(np.abs(pred[on] - sample.disp[on]).mean())
        assert vessel == pytest.approx(np.mean(errs), rel=1e-5)
    paired = doc["paired"]
    assert set(paired) >= {"full - baseline", "perceptual on - off (main effect)", "region on - off (main effect)"}
    diff = paired["full - baseline"]["all"]["mae_px"]
    full_m = doc["variants"]["full"]["summary"]["masks"]["all"]["mae_px"]["mean"]
    base_m = doc["variants"]["baseline"]["summary"]["masks"]["all"]["mae_px"]["mean"]
    assert diff["mean"] == pytest.approx(full_m - base_m) and diff["lo"] <= diff["mean"] <= diff["hi"]
    table = (abl / "ablation.md").read_text()
    assert "| perceptual loss \\ region strategy | region on | region off |" in table
    assert "| on | " in table and "| off | " in table and "full - baseline" in table and " ± " in table
    assert "| Yes | " in (abl / "table3.md").read_text()
    saved = json.loads((abl / "ablation.json").read_text())
    assert saved["paired"]["full - baseline"]["all"]["mae_px"]["mean"] == pytest.approx(diff["mean"])
    # Every run's flat-map check is its evaluation's, and ablation.md warns of exactly the runs it flags.
    flagged = []
    for name in VARIANTS:
        for run in doc["variants"][name]["runs"]:
            ev = json.loads((Path(run["eval"]) / "metrics.json").read_text())
            assert run["flat_map_check"] == ev["flat_map_check"]
            if ev["flat_map_check"]["near_flat"]:
                flagged.append(f"- {name}, seed {run['seed']} is not better than a flat map on the vessels")
    assert flagged  # one iteration does not beat a flat map
    assert [line.split(" (")[0] for line in table.splitlines() if "is not better than a flat map" in line] == flagged
    image = read_png(abl / "error_regions" / f"{samples[0].name}.png")
    assert image.ndim == 3 and image.shape[0] > 4 * 48
    # A second call reuses the finished runs and rewrites the same tables.
    args = ["--data", str(tmp_path / "data"), "--preset", str(tmp_path / "tiny.toml"), "--hand", str(tmp_path / "hand")]
    # The same --precision auto as the first call: on a CPU with bfloat16 units it resolves to bfloat16 again.
    args += ["--precision", "auto", "--iterations", "1", "--seeds", "3", "4"]
    assert main(["experiment", "ablation", *args, "--out", str(abl)]) == 0
    assert (abl / "ablation.md").read_text() == table
    # The folder is recorded as the ablation's, with what it holds: other commands refuse it as such.
    record = json.loads((abl / RECORD_FILE).read_text())
    assert record["command"] == "sdmnet experiment ablation" and "ablation.json" in record["files"]
    assert "runs/full-seed3/ckpt.pt" in record["files"]
    assert main(["train", "--data", str(tmp_path / "data"), "--preset", str(tmp_path / "tiny.toml"), "--out", str(abl)])
    assert "holds the results of `sdmnet experiment ablation`" in capsys.readouterr().err


def test_bad_variant_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    write_ours_dataset(tmp_path / "data", (1, 0, 1))
    args = ["experiment", "ablation", "--data", str(tmp_path / "data"), "--variants", "nope", "--out", str(tmp_path)]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "--variants nope" in err, err
    assert all(variant in err for variant in ("full", "no-region", "no-perceptual", "baseline")), err


@pytest.mark.parametrize(
    ("files", "named"),
    [
        ({"comparison.json": "{}", "methods/sgbm/metrics.json": "{}"}, "comparison.json"),  # a compare folder
        ({"config.json": "{}", "log.jsonl": "", "ckpt.pt": "x"}, "ckpt.pt"),  # a training run
        (
            {"photometric_offset.json": "{}", RECORD_FILE: '{"command": "sdmnet experiment photometric-offset"}'},
            "photometric_offset.json",
        ),
        ({"ablation.json": "{}", RECORD_FILE: '{"command": "sdmnet compare", "files": []}'}, RECORD_FILE),
        ({"runs/full-seed3/ckpt.pt": "x", "notes.md": "mine"}, "notes.md"),  # an ablation's, and a user's file
    ],
)
def test_an_out_that_is_not_an_ablation_folder_is_refused_before_anything_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture, files: dict[str, str], named: str
) -> None:
    """Another command's results, a training run or the user's own files: one line, the folder as it was."""
    write_ours_dataset(tmp_path / "data", (1, 0, 1))
    out = tmp_path / "out"
    for name, text in files.items():
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        (out / name).write_text(text)
    before = sorted((str(p), p.read_bytes()) for p in out.rglob("*") if p.is_file())
    argv = ["experiment", "ablation", "--data", str(tmp_path / "data"), "--perceptual", "random", "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"--out {out}: holds files that no earlier run of this command wrote there" in err[0]
    assert f"(e.g. {named}" in err[0] and "an earlier --out of the ablation, whose runs it resumes" in err[0], err
    assert sorted((str(p), p.read_bytes()) for p in out.rglob("*") if p.is_file()) == before


def test_an_earlier_ablation_folder_is_accepted_with_or_without_its_record(tmp_path: Path) -> None:
    from sdmnet.experiments.reuse import check_out, record_out

    out = tmp_path / "abl"
    (out / "runs" / "full-seed3").mkdir(parents=True)
    (out / "runs" / "full-seed3" / "ckpt.pt").write_text("x")
    (out / ".ablation.json.k2j3.tmp.json").write_text("")  # left by a call killed while writing
    (out / "abl.log").write_text("")  # `... | tee abl/abl.log` makes it before the call looks
    (out / ".DS_Store").write_text("")
    check_out(out)  # a call made before the record: what an ablation writes, beside a log and a hidden file
    (out / "abl.log").unlink()
    (out / ".DS_Store").unlink()
    record_out(out)
    record = json.loads((out / RECORD_FILE).read_text())
    assert record == {
        "command": "sdmnet experiment ablation",
        "files": [".ablation.json.k2j3.tmp.json", "runs/full-seed3/ckpt.pt"],
    }
    check_out(out)
