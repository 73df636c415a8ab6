"""``sdmnet pool``: comparisons of several training seeds taken together, checked against hand-computed figures."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from stereo_fixtures import write_ours_dataset

from render.formats import read_png
from sdmnet.cli import main
from sdmnet.data.pairs import find_pairs
from sdmnet.evaluation.compare import compare
from sdmnet.evaluation.intervals import Bootstrap
from sdmnet.evaluation.pool import nice_step, pool, pooled_figure
from sdmnet.evaluation.pool_checks import read_comparison
from sdmnet.provenance import pair_hash


class Offset:
    """The fixture's exact disparity (a plane) plus a constant offset."""

    def __init__(self, offset: float, name: str) -> None:
        self.offset, self.name, self.config = offset, name, {"offset": offset}

    def __call__(self, left: np.ndarray, right: np.ndarray, calib: object = None) -> np.ndarray:
        yy = np.mgrid[0 : left.shape[0], 0 : left.shape[1]][0]
        return (6.0 + 0.05 * yy + self.offset).astype(np.float32)


def check_samples(cmp: Path, data: Path) -> None:
    """``cmp/comparison.json`` records the scored test pairs of ``data`` with their content hashes (hashed here).

    A comparison written before ``compare`` recorded them gets them here, so that these tests pool it."""
    path = cmp / "comparison.json"
    doc = json.loads(path.read_text())
    names = [s["name"] for s in json.loads((cmp / "methods" / "a" / "metrics.json").read_text())["samples"]]
    refs = {ref.name: ref for ref in find_pairs(data, "test").pairs}
    want = [{"name": n, "split": "test", "sha256": pair_hash(refs[n].left, refs[n].right)} for n in names]
    if "samples" in doc:
        assert doc["samples"] == want
    else:
        path.write_text(json.dumps({**doc, "samples": want}))


@pytest.fixture(scope="module")
def two_seeds(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two comparisons of methods "a" and "b" on the same 3 test samples: "a" is 0.0 px off in the first and
    0.2 px in the second (as if two training seeds of one run), "b" 0.5 px off in both."""
    root = tmp_path_factory.mktemp("pool")
    write_ours_dataset(root / "data", (0, 1, 3))
    boot = Bootstrap(resamples=300)
    for k, offset in enumerate((0.0, 0.2)):
        compare(root / "data", "test", [Offset(offset, "a"), Offset(0.5, "b")], root / f"cmp{k}", boot=boot)
        check_samples(root / f"cmp{k}", root / "data")
    return root


def test_pooled_figures_are_the_hand_computed_ones(two_seeds: Path) -> None:
    doc = pool([read_comparison(two_seeds / f"cmp{k}") for k in (0, 1)], Bootstrap(resamples=2000, seed=3))
    a = doc["methods"]["a"]["all"]["mae_px"]
    assert a["per_seed"] == pytest.approx([0.0, 0.2], abs=1e-5)
    assert a["mean"] == pytest.approx(0.1, abs=1e-5)
    assert a["sd"] == pytest.approx(np.std([0.0, 0.2], ddof=1), abs=1e-5)
    # Every sample of a seed has the same error, so the two-level interval spans what the seeds allow: drawing
    # seed 1 twice (0.0) and seed 2 twice (0.2) each have probability 1/4, more than the 2.5 % tails.
    assert (a["interval"]["lo"], a["interval"]["hi"]) == pytest.approx((0.0, 0.2), abs=1e-5)
    b = doc["methods"]["b"]["vessel"]["mae_px"]
    assert (b["mean"], b["sd"]) == pytest.approx((0.5, 0.0), abs=1e-5)
    # b - a, paired: 0.5 on seed 1, 0.3 on seed 2, on every sample; pooled 0.4 with the interval [0.3, 0.5].
    diff = doc["paired"]["b - a"]["nocc"]["mae_px"]
    assert (diff["mean"], diff["lo"], diff["hi"]) == pytest.approx((0.4, 0.3, 0.5), abs=1e-5)
    assert diff["real"] and diff["seeds"] == 2 and diff["n"] == 3
    # The labels are a plane: the plane oracle is exact in both comparisons, so a - plane is a's own error.
    assert doc["oracles"]["reference_plane"]["all"]["mae_px"]["mean"] == pytest.approx(0.0, abs=1e-5)
    assert doc["paired"]["a - LSQ plane"]["all"]["mae_px"]["mean"] == pytest.approx(0.1, abs=1e-5)
    assert doc["samples"] == ["00001", "00002", "00003"] and doc["split"] == "test"
    # Each comparison alone against the flat map: a's own error (0.0, then 0.2 px) minus the flat map's.
    flat = doc["oracles"]["reference_flat"]["all"]["mae_px"]["mean"]
    for k, own in ((1, 0.0), (2, 0.2)):
        each = doc["each_against_flat"][f"a, comparison {k} - flat map"]["all"]["mae_px"]
        assert each["mean"] == pytest.approx(own - flat, abs=1e-5) and each["seeds"] == 1


def test_cli_writes_table_json_and_figure(two_seeds: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "pooled"
    args = ["pool", str(two_seeds / "cmp0"), str(two_seeds / "cmp1"), "--methods", "b", "a", "--out", str(out)]
    assert main(args) == 0
    assert str(out / "pooled.md") in capsys.readouterr().out
    doc = json.loads((out / "pooled.json").read_text())
    assert list(doc["methods"]) == ["b", "a"]  # --methods sets the order, and the first is the reference
    assert doc["paired"]["a - b"]["all"]["mae_px"]["mean"] == pytest.approx(-0.4, abs=1e-5)
    table = (out / "pooled.md").read_text()
    assert "| a | 0.100 ± 0.141 [0.000, 0.200] |" in table
    assert "| a | 0.000 | 0.200 |" in table  # each comparison's MAE on "all"
    assert "| a - b | -0.400 [-0.500, -0.300] * |" in table
    # The flat map errs by about 0.1 px on the fixture's vessel rows: "a" beats it only where it is exact.
    warned = [line.split(" (")[0] for line in table.splitlines() if "is not better than a flat map" in line]
    assert warned == ["- b, comparison 1", "- b, comparison 2", "- a, comparison 2"]
    figure = read_png(out / "pooled.png")
    assert figure.shape[1] == 190 + 3 * (360 + 20)  # the label column, then one panel per mask
    assert figure.shape[0] == 40 + 24 * 4 + 52  # a row per method and oracle
    assert figure.shape == pooled_figure(doc).shape


def test_bad_input_is_one_line_and_writes_nothing(
    two_seeds: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    cmp0, cmp1 = str(two_seeds / "cmp0"), str(two_seeds / "cmp1")
    out = tmp_path / "out"
    cases = [
        ([cmp0], ("two or more",)),
        ([cmp0, cmp1, cmp0], (f"{cmp0}: given twice",)),
        ([cmp0, cmp1, "--methods", "a", "c"], (cmp0, "no method 'c'", "it has: a, b", "--methods")),
        ([cmp0, str(tmp_path)], (f"{tmp_path / 'comparison.json'}: no such file",)),
        ([cmp0, ""], ("CMP '': an empty path names the working folder; allowed: a folder written by sdmnet compare",)),
    ]
    fewer = tmp_path / "fewer"
    write_ours_dataset(fewer / "data", (0, 1, 3))
    compare(fewer / "data", "test", [Offset(0.0, "a"), Offset(0.5, "b")], fewer / "cmp", limit=2)
    check_samples(fewer / "cmp", fewer / "data")
    cases.append(([cmp0, str(fewer / "cmp")], (str(fewer / "cmp"), "2 samples", f"{cmp0}'s 3", "position 2")))
    broken = tmp_path / "broken"
    shutil.copytree(two_seeds / "cmp1", broken)
    (broken / "methods" / "b" / "metrics.json").write_text("{not json")
    cases.append(([cmp0, str(broken)], (f"{broken / 'methods' / 'b' / 'metrics.json'}: not valid JSON",)))
    cases.append(([cmp0, cmp1, "--methods", "b", "a", "b"], ("--methods b a b: 'b' is named twice",)))
    damaged = tmp_path / "damaged"
    shutil.copytree(two_seeds / "cmp1", damaged)
    metrics = damaged / "methods" / "a" / "metrics.json"
    doc = json.loads(metrics.read_text())
    doc["samples"][1]["masks"]["vessel"]["mae_px"] = "abc"  # was a ValueError traceback
    metrics.write_text(json.dumps(doc))
    facts = (f"{metrics}: sample 00002: key 'masks.vessel.mae_px' = 'abc' is not a number",)
    cases.append(([cmp0, str(damaged)], facts))
    for folders, facts in cases:
        assert main(["pool", *folders, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert all(fact in err for fact in facts) and len(err.strip().splitlines()) == 1, err
        assert not out.exists()


def test_two_comparisons_of_one_training_run_are_refused(two_seeds: Path, tmp_path: Path, capsys) -> None:
    """A copy of a comparison, or two of one checkpoint: the same config, seed, iteration and training pairs of a
    checkpoint method would pool as two seeds with sd 0. Another seed of the same config pools."""
    run = {"model": {"max_disp": 16}, "loss": {"w_a": 1.0}, "train": {"seed": 7, "iterations": 10}, "augment": {}}
    run.update(iteration=10, trained_on={"pairs": 2, "dataset_hash": "ab12"})
    copies = []
    for k, seed in enumerate((7, 7)):
        copy = tmp_path / f"cmp{k}"
        shutil.copytree(two_seeds / f"cmp{k}", copy)
        doc = json.loads((copy / "comparison.json").read_text())
        doc["methods"]["a"]["config"] = {**run, "train": {**run["train"], "seed": seed}, "checkpoint": f"r{k}/ckpt.pt"}
        if k == 1:  # compared again by a later version, which records the inference settings the first lacks
            doc["methods"]["a"]["config"]["model"] = {**run["model"], "border_fill": "off", "view_fusion": "off"}
        (copy / "comparison.json").write_text(json.dumps(doc))
        copies.append(copy)
    out = tmp_path / "out"
    assert main(["pool", *map(str, copies), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and not out.exists(), err
    assert err[0].endswith(
        f"{copies[1]}: method 'a' is the same training run as in {copies[0]} (seed 7, the same config, iteration and "
        "training pairs); each comparison must stand for another training seed"
    ), err
    assert main(["pool", *map(str, copies), "--methods", "b", "--out", str(out)]) == 0  # b has no training run
    doc = json.loads((copies[1] / "comparison.json").read_text())
    doc["methods"]["a"]["config"]["train"]["seed"] = 8
    (copies[1] / "comparison.json").write_text(json.dumps(doc))
    assert main(["pool", *map(str, copies), "--out", str(tmp_path / "out2")]) == 0


def test_nice_step() -> None:
    assert [nice_step(v) for v in (0.7, 1.0, 1.3, 3.0, 0.04, 12.0)] == pytest.approx([1, 1, 2, 5, 0.05, 20])


def test_comparisons_of_other_data_folders_with_the_same_pixels_are_pooled(
    two_seeds: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    moved = tmp_path / "moved"
    shutil.copytree(two_seeds / "cmp1", moved)
    doc = json.loads((moved / "comparison.json").read_text())
    (moved / "comparison.json").write_text(json.dumps({**doc, "data": "/elsewhere/data"}))
    with caplog.at_level("WARNING", logger="sdmnet.evaluation.pool"):
        pooled = pool([read_comparison(two_seeds / "cmp0"), read_comparison(moved)], Bootstrap(resamples=100))
    assert pooled["methods"]["a"]["all"]["mae_px"]["mean"] == pytest.approx(0.1, abs=1e-5)
    assert caplog.text == ""  # the content hashes agree: nothing to warn of
