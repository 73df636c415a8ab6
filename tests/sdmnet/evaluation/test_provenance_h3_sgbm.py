"""Stored SGBM parameters carry the content hash of the split they were tuned on and are reused only on a match."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import pytest
from stereo_fixtures import write_ours_dataset, write_ours_sample

from sdmnet.cli import main
from sdmnet.data.pairs import find_pairs
from sdmnet.evaluation import sgbm
from sdmnet.evaluation.method_specs import method_from_spec
from sdmnet.evaluation.sgbm import SGBMParams, TuningError, save_params, sgbm_for_split
from sdmnet.provenance import pair_hash, set_hash
from sdmnet.reconstruction.sources import sample_disparity


@pytest.fixture
def tuner_log(monkeypatch: pytest.MonkeyPatch) -> list[list[str]]:
    """The sample names each SGBM tuning saw (tuning on a 2-point grid to stay fast)."""
    seen: list[list[str]] = []
    original = sgbm.tune_sgbm

    def spy(samples, grid=None):
        seen.append([s.name for s in samples])
        return original(samples, {"block_size": (3, 5)})

    monkeypatch.setattr(sgbm, "tune_sgbm", spy)
    return seen


def val_hash(data: Path) -> str:
    """The set hash of ``data``'s val split, hashed here from the files."""
    return set_hash(pair_hash(ref.left, ref.right) for ref in find_pairs(data, "val").pairs)


def tuning(out: Path) -> dict:
    return json.loads((out / "metrics.json").read_text())["method_config"]["tuning"]


def rerender_val(data: Path) -> None:
    """Val sample 00001 again under its name, with other pixels (as ``vein-factory dataset --overwrite`` would)."""
    shutil.rmtree(data / "val" / "00001")
    write_ours_sample(data / "val" / "00001", seed=91)


def test_stored_params_are_reused_on_the_same_content_and_tuned_again_on_other(tmp_path: Path, tuner_log) -> None:
    data = tmp_path / "data"
    write_ours_dataset(data, (0, 2, 2))  # val 00000, 00001; test 00002, 00003
    first = val_hash(data)
    eval_args = ["eval", "--data", str(data), "--split", "test", "--method", "sgbm"]
    assert main([*eval_args, "--store-tuning", "--out", str(tmp_path / "e1")]) == 0
    assert tuner_log == [["00000", "00001"]]
    stored = json.loads((data / "sgbm_params.json").read_text())["tuned_on"]
    assert stored["set_hash"] == first
    assert [p["sha256"] for p in stored["pairs"]] == [
        pair_hash(ref.left, ref.right) for ref in find_pairs(data, "val").pairs
    ]
    # The same val content, also from a copy of the dataset elsewhere: reused, nothing tuned.
    assert main([*eval_args, "--out", str(tmp_path / "e2")]) == 0
    moved = tmp_path / "moved"
    shutil.copytree(data, moved)
    assert main(["eval", "--data", str(moved), "--method", "sgbm", "--out", str(tmp_path / "e2m")]) == 0
    assert len(tuner_log) == 1
    for out, folder in ((tmp_path / "e2", data), (tmp_path / "e2m", moved)):
        t = tuning(out)
        assert t["params_file"] == str(folder / "sgbm_params.json")
        assert (t["tuned_on_hash"], t["tuned_on_matches"]) == (first, True)
    # The same names with other pixels: the stored file is stale, the split is tuned again on what it holds now.
    rerender_val(data)
    second = val_hash(data)
    assert second != first
    assert main([*eval_args, "--out", str(tmp_path / "e3")]) == 0
    assert tuner_log == [["00000", "00001"], ["00000", "00001"]]
    t = tuning(tmp_path / "e3")
    assert "params_file" not in t and (t["tuned_on_hash"], t["tuned_on_matches"]) == (second, True)
    assert json.loads((tmp_path / "e3" / "sgbm_params.json").read_text())["tuned_on"]["set_hash"] == second


def test_a_file_from_before_content_hashes_is_stale_when_found(tmp_path: Path, tuner_log) -> None:
    data = tmp_path / "data"
    write_ours_dataset(data, (0, 2, 1))
    refs = find_pairs(data, "val").pairs
    legacy = {"data": str(data), "split": "val", "samples": [r.name for r in refs]}
    legacy["sample_paths"] = [str(r.path.resolve()) for r in refs]  # the same paths: the old rule reused it
    save_params(data / "sgbm_params.json", SGBMParams(block_size=9), tuned_on=legacy)
    matcher = sgbm_for_split(data, "test", out=tmp_path / "out")
    assert tuner_log == [["00000", "00001"]] and matcher.params.block_size in (3, 5)
    assert matcher.config["tuning"]["tuned_on_hash"] == val_hash(data)


def test_a_file_named_explicitly_is_used_and_says_whether_it_matches(
    tmp_path: Path, tuner_log, caplog: pytest.LogCaptureFixture
) -> None:
    data = tmp_path / "data"
    write_ours_dataset(data, (0, 2, 1))
    assert main(["eval", "--data", str(data), "--method", "sgbm", "--out", str(tmp_path / "e1")]) == 0
    params_file = tmp_path / "e1" / "sgbm_params.json"
    first = val_hash(data)
    tuned_block = json.loads(params_file.read_text())["params"]["block_size"]
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="sdmnet.evaluation.sgbm"):
        matcher = method_from_spec(f"mine=sgbm:{params_file}", data=data, out=tmp_path / "o1")
    t = matcher.config["tuning"]
    assert matcher.name == "mine" and matcher.params.block_size == tuned_block
    assert (t["tuned_on_hash"], t["tuned_on_matches"], t["params_file"]) == (first, True, str(params_file))
    assert t["checked_against"] == {"data": str(data), "split": "val", "set_hash": first}
    assert caplog.records == []
    # Re-rendered val: the file is still used as asked, with one warning line, and the outputs say it differs.
    rerender_val(data)
    with caplog.at_level(logging.WARNING, logger="sdmnet.evaluation.sgbm"):
        matcher = method_from_spec(f"sgbm:{params_file}", data=data, out=tmp_path / "o2")
    t = matcher.config["tuning"]
    assert matcher.params.block_size == tuned_block and len(tuner_log) == 1
    assert (t["tuned_on_hash"], t["tuned_on_matches"]) == (first, False)
    assert t["checked_against"]["set_hash"] == val_hash(data)
    assert [r.getMessage() for r in caplog.records] == [
        f"{params_file}: these SGBM parameters were tuned on other images (set hash {first[:12]}) than split 'val' "
        f"of {data} holds now ({val_hash(data)[:12]}); used as given"
    ]
    assert not (tmp_path / "o2" / "sgbm_params.json").exists()  # nothing tuned, nothing stored


def test_a_file_tuned_on_a_scored_pair_under_another_name_is_refused(tmp_path: Path) -> None:
    data = tmp_path / "data"
    write_ours_dataset(data, (0, 2, 1))  # test 00002
    tune = tmp_path / "tune"
    shutil.copytree(data / "test" / "00002", tune / "val" / "00500")  # the scored pair, renamed
    write_ours_sample(tune / "val" / "00501", seed=60)
    with pytest.raises(TuningError) as caught:
        sgbm_for_split(data, "test", out=tmp_path / "out", tune_data=tune)
    assert str(caught.value) == (
        f"--tune-data {tune}: 1 of its 2 samples have the pixels of scored samples (e.g. 00500 = 00002); "
        "allowed: a folder whose samples are not in the scored split"
    )
    refs = find_pairs(tune, "val").pairs
    record = {"pairs": [{"name": r.name, "split": "val", "sha256": pair_hash(r.left, r.right)} for r in refs]}
    save_params(tmp_path / "p.json", SGBMParams(), tuned_on=record)
    with pytest.raises(TuningError, match=r"tuned on 1 of the scored samples \(e\.g\. 00500 = 00002\)"):
        sgbm_for_split(data, "test", out=tmp_path / "out", params_file=tmp_path / "p.json")
    assert not (tmp_path / "out").exists()


def test_measure_uses_the_dataset_file_only_when_it_matches_val(tmp_path: Path, caplog) -> None:
    data = tmp_path / "data"
    write_ours_dataset(data, (0, 2, 1))
    sample = data / "test" / "00002"
    refs = find_pairs(data, "val").pairs
    record = {"data": str(data), "split": "val", "samples": [r.name for r in refs], "set_hash": val_hash(data)}
    save_params(data / "sgbm_params.json", SGBMParams(block_size=9), tuned_on=record)
    _, name, config = sample_disparity(sample, method="sgbm")
    assert name == "sgbm" and config["block_size"] == 9
    assert (config["tuning"]["tuned_on_hash"], config["tuning"]["tuned_on_matches"]) == (val_hash(data), True)
    rerender_val(data)
    with caplog.at_level(logging.WARNING, logger="sdmnet.reconstruction.measure"):
        _, _, config = sample_disparity(sample, method="sgbm")
    assert config["block_size"] == SGBMParams().block_size and config["tuning"]["tuned"] is False
    assert [r.getMessage() for r in caplog.records] == [
        f"{data / 'sgbm_params.json'}: tuned on other images than {data / 'val'} holds now, or before content "
        "hashes; not used: SGBM runs with its documented defaults (give --sgbm-params FILE to use it)"
    ]
    # Named explicitly, the same file is used and says that it does not match.
    _, _, config = sample_disparity(sample, method="sgbm", sgbm_params=data / "sgbm_params.json")
    assert config["block_size"] == 9 and config["tuning"]["tuned_on_matches"] is False
    # measure.json records what made the disparity: the file, its hash, and that it does not match val now.
    tube = {"id": 1, "diameter_mm": 2.0, "centerline_mm": [[-200.0, 5.0, 500.0], [200.0, 5.0, 500.0]]}
    (sample / "phantom.json").write_text(json.dumps({"vessels": [tube]}))
    out = tmp_path / "m"
    argv = ["measure", "--sample", str(sample), "--method", "sgbm", "--sgbm-params", str(data / "sgbm_params.json")]
    assert main([*argv, "--out", str(out)]) == 0
    recorded = json.loads((out / "measure.json").read_text())["method_config"]
    assert recorded["block_size"] == 9 and recorded["tuning"]["params_file"] == str(data / "sgbm_params.json")
    assert (recorded["tuning"]["tuned_on_hash"], recorded["tuning"]["tuned_on_matches"]) == (record["set_hash"], False)
