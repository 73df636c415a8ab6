"""``sdmnet experiment ablation`` reuses a run only when its config and its training pairs (by content) match."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from stereo_fixtures import write_ours_dataset, write_ours_sample
from tiny_model import ABLATION_PRESET

from sdmnet.cli import main
from sdmnet.config import to_dict
from sdmnet.data.pairs import find_pairs
from sdmnet.experiments.ablation import run_ablation, variant_configs
from sdmnet.experiments.reuse import StaleRunError, stale_runs
from sdmnet.provenance import pair_hash

# The test_ablation TINY preset without a validation hold-out: every training pair gives gradients.
TINY = ABLATION_PRESET + "val_fraction = 0.0\n"


def snapshot(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` with its bytes (what a refusal must leave as it was)."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def training_records(data: Path) -> list[dict]:
    """The PairRecord dicts of ``data``'s train split, hashed here from the files."""
    return [
        {"name": ref.name, "split": "train", "sha256": pair_hash(ref.left, ref.right)}
        for ref in find_pairs(data, "train").pairs
    ]


@pytest.fixture
def two_datasets(tmp_path: Path) -> tuple[Path, Path, Path]:
    """``a`` and ``b``: the same names (train 00000, 00001; test 00002), other training pixels in ``b``; the TOML."""
    (tmp_path / "tiny.toml").write_text(TINY)
    write_ours_dataset(tmp_path / "a", (2, 0, 1))
    write_ours_dataset(tmp_path / "b", (2, 0, 1))
    for k, name in enumerate(("00000", "00001")):
        write_ours_sample(tmp_path / "b" / "train" / name, seed=40 + k)
    return tmp_path / "a", tmp_path / "b", tmp_path / "tiny.toml"


def fake_run(run_dir: Path, config, pairs: list[dict] | None) -> None:
    """A run folder as training leaves it, written by hand: a checkpoint (never read here) and config.json."""
    run_dir.mkdir(parents=True)
    (run_dir / "ckpt.pt").write_bytes(b"not read before the checks")
    doc = {"config": to_dict(config), "precision": {"requested": "float32", "used": "float32"}}
    if pairs is not None:  # TINY holds out no validation pairs
        doc.update(training_pairs=pairs, validation_pairs=[])
    (run_dir / "config.json").write_text(json.dumps(doc))


def test_rerun_on_other_pixels_under_the_same_names_is_refused_and_writes_nothing(
    two_datasets: tuple[Path, Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    a, b, toml = two_datasets
    assert [r["name"] for r in training_records(a)] == [r["name"] for r in training_records(b)] == ["00000", "00001"]
    config = variant_configs(str(toml))["baseline"]
    abl = tmp_path / "abl"
    run_dir = abl / "runs" / "baseline-seed3"
    fake_run(run_dir, config, training_records(a))
    before = snapshot(abl)
    argv = ["experiment", "ablation", "--preset", str(toml), "--variants", "baseline", "--out", str(abl)]
    assert main([*argv, "--data", str(b)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    old, new = training_records(a)[0]["sha256"], training_records(b)[0]["sha256"]
    assert err[0].endswith(
        f"{run_dir}: trained on other pairs than {b} gives now: training pair 00000 (split train) changed: "
        f"content {old[:12]} then, {new[:12]} now; pass --overwrite to discard the stale runs or choose another --out"
    ), err
    assert snapshot(abl) == before and not (abl / "eval").exists()
    # One pair changed: one differs, named; the same pixels under other names and another folder are no change.
    c = tmp_path / "c"
    shutil.copytree(a, c)
    shutil.rmtree(c / "train" / "00001")
    write_ours_sample(c / "train" / "00001", seed=41)
    old, new = training_records(a)[1]["sha256"], training_records(c)[1]["sha256"]
    assert stale_runs([(run_dir, config)], c) == [
        (
            run_dir,
            f"trained on other pairs than {c} gives now: training pair 00001 (split train) changed: "
            f"content {old[:12]} then, {new[:12]} now",
        )
    ]
    renamed = tmp_path / "renamed"
    shutil.copytree(a, renamed)
    (renamed / "train" / "00000").rename(renamed / "train" / "00000b")  # same place in the name order
    assert stale_runs([(run_dir, config)], renamed) == []
    assert stale_runs([(run_dir, config)], a) == []


def test_another_config_or_a_run_without_training_pairs_is_refused(
    two_datasets: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    a, _, toml = two_datasets
    configs = variant_configs(str(toml))
    abl = tmp_path / "abl"
    run_dir = abl / "runs" / "baseline-seed3"
    fake_run(run_dir, configs["no-perceptual"], training_records(a))  # the region switch differs
    before = snapshot(abl)
    with pytest.raises(StaleRunError) as caught:
        run_ablation(a, abl, preset=str(toml), variants=["baseline"])
    assert str(caught.value) == (
        f"{run_dir}: config key loss.region is True in the run but False now; "
        "pass --overwrite to discard the stale runs or choose another --out"
    )
    assert snapshot(abl) == before
    # A budget may grow (the run resumes) but not shrink below what the run trained to.
    shutil.rmtree(run_dir)
    fake_run(run_dir, configs["baseline"], training_records(a))
    assert stale_runs([(run_dir, configs["baseline"])], a) == []
    grown = variant_configs(str(toml), iterations=9)["baseline"]
    assert stale_runs([(run_dir, grown)], a) == []
    shrunk = variant_configs(str(toml), iterations=2)["baseline"]
    assert stale_runs([(run_dir, shrunk)], a) == [
        (run_dir, "config key train.iterations is 5 in the run but 2 now (it may have trained past this budget)")
    ]
    # "auto" keeps the run's precision; an explicit other precision does not.
    assert stale_runs([(run_dir, variant_configs(str(toml), precision="auto")["baseline"])], a) == []
    assert stale_runs([(run_dir, variant_configs(str(toml), precision="bfloat16")["baseline"])], a) == [
        (run_dir, "config key model.precision is 'float32' in the run but 'bfloat16' now")
    ]
    # A run from before training-pair records cannot be told apart from a run on other data.
    shutil.rmtree(run_dir)
    fake_run(run_dir, configs["baseline"], None)
    assert stale_runs([(run_dir, configs["baseline"])], a) == [
        (run_dir, "its config.json has no training_pairs (the run predates training-pair records)")
    ]


@pytest.mark.slow
def test_same_data_reuses_the_run_other_data_is_refused_overwrite_retrains(
    two_datasets: tuple[Path, Path, Path], tmp_path: Path, one_thread: None, capsys: pytest.CaptureFixture
) -> None:
    a, b, toml = two_datasets
    abl = tmp_path / "abl"
    argv = ["experiment", "ablation", "--preset", str(toml), "--variants", "baseline", "--iterations", "1"]
    argv += ["--out", str(abl)]
    assert main([*argv, "--data", str(a)]) == 0
    run_dir = abl / "runs" / "baseline-seed3"
    recorded = json.loads((run_dir / "config.json").read_text())
    assert recorded["training_pairs"] == training_records(a)  # what training recorded is what is checked
    ckpt = (run_dir / "ckpt.pt").read_bytes()
    log = (run_dir / "log.jsonl").read_text()
    table = (abl / "ablation.md").read_text()
    # The same data again: the run is reused (not one more step), and the tables are the same.
    assert main([*argv, "--data", str(a)]) == 0
    assert (run_dir / "ckpt.pt").read_bytes() == ckpt and (run_dir / "log.jsonl").read_text() == log
    assert (abl / "ablation.md").read_text() == table
    capsys.readouterr()
    # Other pixels under the same names: refused, nothing written.
    before = snapshot(abl)
    assert main([*argv, "--data", str(b)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{run_dir}: trained on other pairs than {b}" in err[0] and "--overwrite" in err[0], err
    assert snapshot(abl) == before
    # --overwrite: the stale run and its evaluation go, the run trains again on b and records b's pairs.
    stale_eval = abl / "eval" / "baseline-seed3" / "stale.txt"
    stale_eval.write_text("from the run on a")
    assert main([*argv, "--data", str(b), "--overwrite"]) == 0
    assert json.loads((run_dir / "config.json").read_text())["training_pairs"] == training_records(b)
    assert not stale_eval.exists()
    assert json.loads((abl / "ablation.json").read_text())["data"] == str(b)


def test_scored_pairs_must_be_held_out_before_anything_trains(
    two_datasets: tuple[Path, Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    a, _, toml = two_datasets
    argv = ["experiment", "ablation", "--preset", str(toml), "--variants", "baseline"]
    # A training pair copied into the test split under another name: refused by content, before any training.
    shutil.copytree(a / "train" / "00001", a / "test" / "00009")
    abl = tmp_path / "abl"
    assert main([*argv, "--data", str(a), "--out", str(abl)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].endswith(
        f"{a}: 1 test pairs have the pixels of training pairs (e.g. test 00009 = train 00001); "
        "the ablation scores pairs held out from training"
    ), err
    assert not abl.exists()
    # A folder without split folders: its test split would be its training pairs.
    flat = tmp_path / "flat"
    write_ours_sample(flat / "s0", seed=1)
    write_ours_sample(flat / "s1", seed=2)
    assert main([*argv, "--data", str(flat), "--out", str(abl)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].endswith(
        f"{flat}: no split folders, so the runs would train on the pairs they are scored on; the ablation needs "
        "a train and a test split"
    ), err
    assert not abl.exists()
