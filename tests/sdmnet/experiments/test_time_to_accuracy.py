"""``sdmnet experiment time-to-accuracy``: cumulative minutes over resumes, best / final / first-reach figures,
SGBM's level pooled over the validation crops, the pair check and the outputs, all checked by hand."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from stereo_fixtures import write_ours_dataset

from phantom.common.config import ConfigError
from render.formats import read_pfm, read_png, write_pfm
from sdmnet.cli import main
from sdmnet.data.pairs import find_pairs
from sdmnet.experiments.time_to_accuracy import (
    COLOURS,
    cumulative_minutes,
    read_run,
    run_time_to_accuracy,
)
from sdmnet.matching import SGBMMatcher
from sdmnet.provenance import pair_hash

PAIRS = ["00000", "00001"]  # the val split of write_ours_dataset(root, (0, 2, 0))
CROP = [40, 80]  # of the 48 x 96 samples: rows 4-43, columns 8-87
# Run "fast": 30 s an iteration, validated at iterations 2, 4, 6 (minutes 1, 2, 3); 7 iterations (0-6) in all.
FAST = [{"iteration": i, "time_s": 30.0 * i, "total": 1.0} for i in range(1, 7)]
for record, mae, vessel in zip(FAST[1::2], (2.0, 0.8, 0.85), (1.5, 0.6, 0.5), strict=True):
    record.update(val_mae_px=mae, val_vessel_mae_px=vessel)
# Run "resumed" (an old run: no vessel figure): 60 s an iteration to iteration 4 (240 s), then resumed with
# time_s from 0 again at 90 s an iteration: iterations 5-8 at 90-360 s, i.e. 5.5, 7, 8.5, 10 cumulative minutes.
RESUMED = [{"iteration": i, "time_s": 60.0 * i} for i in range(1, 5)]
RESUMED += [{"iteration": 4 + i, "time_s": 90.0 * i} for i in range(1, 5)]
for record, mae in zip(RESUMED[1::2], (3.0, 1.2, 0.95, 0.92), strict=True):
    record["val_mae_px"] = mae


def write_run(folder: Path, records: list[dict], pairs: list[str] = PAIRS, crop: list[int] = CROP) -> Path:
    """A run folder as ``sdmnet train`` leaves it: log.jsonl and config.json (only the keys read here)."""
    folder.mkdir(parents=True)
    (folder / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    config = {"crop": crop, "validation": {"source": "the val split", "pairs": pairs}}
    (folder / "config.json").write_text(json.dumps(config))
    return folder


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two val samples (label 6 + 0.05 y px, vessel rows 20-27 x columns 30-69); the second's rows 4-23 unlabelled."""
    root = tmp_path_factory.mktemp("tta") / "data"
    write_ours_dataset(root, (0, 2, 0))
    label = read_pfm(root / "val" / "00001" / "disp0.pfm")
    label[4:24] = np.inf
    write_pfm(root / "val" / "00001" / "disp0.pfm", label)
    return root


class ConstantMatcher:
    """Disparity 7 px on the first pair it is called for, 6 px on the second; records what it was given."""

    name = "constant"

    def __init__(self) -> None:
        self.calls: list[tuple[tuple[int, int], int]] = []

    def __call__(self, left: np.ndarray, right: np.ndarray, calib) -> np.ndarray:
        self.calls.append((left.shape, calib.ndisp))
        return np.full(left.shape, 7.0 if len(self.calls) == 1 else 6.0, np.float32)


# By hand, crop rows y = 4..43 (80 columns), label 6 + 0.05 y, vessel rows 20..27 x 40 columns:
#   pair 1, 7 px: all sum 80 * 0.05 * sum|y - 20| = 80 * 0.05 * (136 + 276) = 1648 over 3200 px;
#                 vessel 40 * 0.05 * (0 + ... + 7) = 56 over 320 px
#   pair 2, 6 px: labelled rows 24..43: all 80 * 0.05 * sum y = 80 * 0.05 * 670 = 2680 over 1600 px;
#                 vessel rows 24..27: 40 * 0.05 * 102 = 204 over 160 px
SGBM_ALL = (1648 + 2680) / 4800  # 0.90167 (the mean of the two pairs' MAE would be 1.095)
SGBM_VESSEL = (56 + 204) / 480  # 0.54167


def test_minutes_add_up_over_restarts() -> None:
    minutes, restarts = cumulative_minutes([30.0, 60.0, 15.0, 45.0, 6.0])
    assert restarts == 2
    assert minutes == pytest.approx([0.5, 1.0, 1.25, 1.75, 1.85])  # + 60 s after the first drop, + 45 s after


def test_a_resumed_run_reads_back_in_cumulative_minutes(tmp_path: Path) -> None:
    run = read_run(write_run(tmp_path / "resumed", RESUMED))
    assert (run.label, run.iterations, run.resumes, run.crop) == ("resumed", 9, 1, (40, 80))
    assert run.minutes == pytest.approx(10.0)
    assert [p["iteration"] for p in run.curve] == [2, 4, 6, 8]
    assert [p["minutes"] for p in run.curve] == pytest.approx([2.0, 4.0, 7.0, 10.0])
    assert all("val_vessel_mae_px" not in p for p in run.curve)


def test_table_figures_and_sgbm_pooled_like_validate(tmp_path: Path, data: Path) -> None:
    runs = [write_run(tmp_path / "a", FAST), write_run(tmp_path / "b", RESUMED)]
    matcher = ConstantMatcher()
    doc, table = run_time_to_accuracy(runs, data, tmp_path / "out", labels=["fast", "resumed"], matcher=matcher)
    assert matcher.calls == [((40, 80), 16), ((40, 80), 16)]  # the centred crops, each with its calib
    sgbm = doc["sgbm"]
    assert (sgbm["pixels"], sgbm["vessel_pixels"]) == (4800, 480)
    assert sgbm["mae_px"] == pytest.approx(SGBM_ALL, rel=1e-5)
    assert sgbm["vessel_mae_px"] == pytest.approx(SGBM_VESSEL, rel=1e-5)
    fast, resumed = doc["runs"]
    assert (fast["iterations"], fast["minutes"], fast["resumes"]) == (7, pytest.approx(3.0), 0)
    assert fast["all"] == pytest.approx(
        {"best_px": 0.8, "best_minute": 2.0, "best_iteration": 4, "final_px": 0.85, "sgbm_minute": 2.0,
         "sgbm_iteration": 4}
    )  # fmt: skip
    assert fast["vessel"] == pytest.approx(  # 0.6 > 0.5417 at minute 2: reached only by 0.5 at minute 3
        {"best_px": 0.5, "best_minute": 3.0, "best_iteration": 6, "final_px": 0.5, "sgbm_minute": 3.0,
         "sgbm_iteration": 6}
    )  # fmt: skip
    assert (resumed["iterations"], resumed["minutes"], resumed["resumes"]) == (9, pytest.approx(10.0), 1)
    assert resumed["all"] == pytest.approx(
        {"best_px": 0.92, "best_minute": 10.0, "best_iteration": 8, "final_px": 0.92, "sgbm_minute": None,
         "sgbm_iteration": None}
    )  # fmt: skip
    assert resumed["vessel"] is None
    rows = [line for line in table.splitlines() if line.startswith("| ") and "---" not in line]
    assert rows[1:] == [
        "| fast | 7 | 3.00 | 0.800 | 2.00 | 0.500 | 3.00 | 0.850 | 0.500 | 2.00 | 3.00 |",
        "| resumed | 9 | 10.00 | 0.920 | 10.00 | - | - | 0.920 | - | - | - |",
    ]
    assert "all 0.902 px, vessel 0.542 px" in table
    out = tmp_path / "out"
    assert (out / "time_to_accuracy.md").read_text() == "# Time to accuracy\n\n" + table
    stored = json.loads((out / "time_to_accuracy.json").read_text())
    assert [p["minutes"] for p in stored["runs"][1]["curve"]] == pytest.approx([2.0, 4.0, 7.0, 10.0])
    assert stored["runs"][0]["all"]["sgbm_minute"] == pytest.approx(2.0)
    image = read_png(out / "time_to_accuracy.png")
    assert image.ndim == 3 and image.shape[1] == 2 * 560 and image.shape[0] > 400
    panels = image[:400].reshape(-1, 3)
    for colour in COLOURS[:2]:  # both runs are drawn
        assert np.all(panels == colour, axis=1).sum() > 50, colour


def test_real_sgbm_level_equals_a_hand_crop(tmp_path: Path, data: Path) -> None:
    """SGBM's defaults on the crops, against SGBM on the full samples cut by hand and pooled by hand."""
    doc, _ = run_time_to_accuracy([write_run(tmp_path / "a", FAST)], data, tmp_path / "out")
    errors, pixels = np.zeros(2), np.zeros(2)
    for ref in find_pairs(data, "val").pairs:
        sample = ref.load()
        cut = (slice(4, 44), slice(8, 88))
        disp = SGBMMatcher()(sample.left[cut], sample.right[cut], sample.calib)
        labelled = np.isfinite(sample.disp[cut])
        for i, mask in enumerate((labelled, labelled & sample.masks["vessel"][cut])):
            errors[i] += np.abs(disp - sample.disp[cut])[mask].sum()
            pixels[i] += mask.sum()
    assert (doc["sgbm"]["pixels"], doc["sgbm"]["vessel_pixels"]) == (4800, 480)
    assert doc["sgbm"]["mae_px"] == pytest.approx(errors[0] / pixels[0], rel=1e-6)
    assert doc["sgbm"]["vessel_mae_px"] == pytest.approx(errors[1] / pixels[1], rel=1e-6)
    assert doc["sgbm"]["params"] == "defaults" and doc["sgbm"]["config"]["block_size"] == 5


def test_the_command_prints_the_table(tmp_path: Path, data: Path, capsys: pytest.CaptureFixture[str]) -> None:
    runs = [str(write_run(tmp_path / name, records)) for name, records in (("fast", FAST), ("resumed", RESUMED))]
    assert main(["experiment", "time-to-accuracy", *runs, "--data", str(data), "--out", str(tmp_path / "o")]) == 0
    printed = capsys.readouterr().out
    assert "| fast | 7 | 3.00 | 0.800 | 2.00 |" in printed and "| resumed | 9 | 10.00 |" in printed
    assert str(tmp_path / "o" / "time_to_accuracy.png") in printed
    assert (tmp_path / "o" / "time_to_accuracy.png").is_file()


@pytest.mark.parametrize(
    ("second", "facts"),
    [
        (
            {"pairs": ["00000"]},
            ("b/config.json", "validation.pairs", "a/config.json", "pair 2: none here, '00001' there"),
        ),
        ({"crop": [32, 64]}, ("b/config.json", "crop = [32, 64]", "[40, 80]")),
    ],
)
def test_runs_validated_on_other_pairs_are_refused(
    tmp_path: Path, data: Path, capsys: pytest.CaptureFixture[str], second: dict, facts: tuple[str, ...]
) -> None:
    a, b = write_run(tmp_path / "a", FAST), write_run(tmp_path / "b", FAST, **second)
    out = tmp_path / "out"
    code = main(["experiment", "time-to-accuracy", str(a), str(b), "--data", str(data), "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "error:" in err[0], err
    assert all(fact in err[0] for fact in facts), err[0]
    assert not out.exists()


def test_pairs_outside_the_val_split_are_refused(tmp_path: Path, data: Path) -> None:
    runs = [write_run(tmp_path / name, FAST, pairs=["00000", "00009"]) for name in ("a", "b")]
    with pytest.raises(ConfigError, match=r"a/config.json: validation pair '00009' is not in the val split"):
        run_time_to_accuracy(runs, data, tmp_path / "out", matcher=ConstantMatcher())


def test_a_validation_pair_of_other_pixels_under_its_name_is_refused(tmp_path: Path, data: Path, capsys) -> None:
    """config.json records each validation pair's content hash: the same names with other pixels are refused by name,
    before SGBM runs; the recorded pixels pass, and so does a run that predates the hashes."""
    refs = find_pairs(data, "val").pairs
    records = [{"name": ref.name, "split": "val", "sha256": pair_hash(ref.left, ref.right)} for ref in refs]
    run = write_run(tmp_path / "a", FAST)
    config = json.loads((run / "config.json").read_text())
    (run / "config.json").write_text(json.dumps({**config, "validation_pairs": records}))
    run_time_to_accuracy([run], data, tmp_path / "ok", matcher=ConstantMatcher())
    swapped = list(reversed(records))  # each name now with the other pair's pixels
    swapped = [{**entry, "name": other["name"]} for entry, other in zip(swapped, records, strict=True)]
    (run / "config.json").write_text(json.dumps({**config, "validation_pairs": swapped}))
    out = tmp_path / "out"
    assert main(["experiment", "time-to-accuracy", str(run), "--data", str(data), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and not out.exists(), err
    assert err[0].endswith(
        f"{run / 'config.json'}: validation pair '00000' has other pixels in the val split of {data} (sha256 "
        f"{records[0]['sha256'][:12]}) than the run validated on ({records[1]['sha256'][:12]}); give the --data the "
        "runs were validated on"
    ), err
    (run / "config.json").write_text(json.dumps({**config, "validation_pairs": [{"name": "00000"}]}))
    with pytest.raises(
        ConfigError, match=r"a/config.json: key validation_pairs is not a list of \{name, split, sha256"
    ):
        read_run(run)


def test_a_figure_that_is_not_a_number_is_named_with_its_line(tmp_path: Path) -> None:
    """Was "no record has key 'val_mae_px'": the key is there, its value is not a number."""
    records = [{"iteration": 1, "time_s": 3.0}, {"iteration": 2, "time_s": 6.0, "val_mae_px": "0.8"}]
    run = write_run(tmp_path / "a", records)
    with pytest.raises(ConfigError, match=r"a/log.jsonl: line 2: key 'val_mae_px' = '0.8' is not a number"):
        read_run(run)
    records[1].update(val_mae_px=0.8, val_vessel_mae_px=[0.5])
    (run / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    with pytest.raises(ConfigError, match=r"line 2: key 'val_vessel_mae_px' = \[0.5\] is not a number"):
        read_run(run)
    records[1].update(val_vessel_mae_px=None)  # null: no vessel figure on that line
    (run / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    assert read_run(run).curve == [{"iteration": 2, "minutes": 0.1, "val_mae_px": 0.8}]


def test_bad_run_folders_and_labels_are_named(tmp_path: Path, data: Path) -> None:
    run = write_run(tmp_path / "a", [{"iteration": 1, "time_s": 3.0}])
    with pytest.raises(ConfigError, match=r"a/log.jsonl: no record has key 'val_mae_px'"):
        read_run(run)
    (run / "log.jsonl").write_text('{"iteration": 1}\n')
    with pytest.raises(ConfigError, match=r"a/log.jsonl: line 1: no number under key 'time_s'"):
        read_run(run)
    with pytest.raises(ConfigError, match=r"missing/config.json: not found"):
        read_run(tmp_path / "missing")
    with pytest.raises(ConfigError, match=r"--labels: 1 labels for 2 runs"):
        run_time_to_accuracy([run, run], data, tmp_path / "out", labels=["x"])


def test_sgbm_parameters_tuned_on_a_copy_of_the_validation_pairs_are_called_optimistic(
    tmp_path: Path, data: Path
) -> None:
    """The parameter file names another folder's pairs, with these pairs' pixels: the level is marked."""
    hashes = [pair_hash(ref.left, ref.right) for ref in find_pairs(data, "val").pairs]
    params = tmp_path / "sgbm_params.json"
    tuned_on = {"sample_paths": ["/elsewhere/val/00000"], "pairs": [{"name": "x", "split": "val", "sha256": hashes[1]}]}
    params.write_text(json.dumps({"params": {"block_size": 5}, "tuned_on": tuned_on}))
    run = [write_run(tmp_path / "a", FAST)]
    doc, _ = run_time_to_accuracy(run, data, tmp_path / "out", sgbm_params=params)
    assert doc["sgbm"]["params"] == f"{params}, tuned on these pairs"
    tuned_on["pairs"][0]["sha256"] = "0" * 64  # other images: not marked
    params.write_text(json.dumps({"params": {"block_size": 5}, "tuned_on": tuned_on}))
    doc, _ = run_time_to_accuracy(run, data, tmp_path / "out2", sgbm_params=params)
    assert doc["sgbm"]["params"] == str(params)
