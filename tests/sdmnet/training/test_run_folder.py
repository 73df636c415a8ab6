"""A training run's folder: what a fresh run refuses to write into, and what it replaces with a warning."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import pytest

from phantom.common.config import UserError
from phantom.common.replace_out import RECORD_FILE
from sdmnet.cli import main
from sdmnet.nn.checkpoint import CheckpointError
from sdmnet.training.records import check_run_folder


def test_a_fresh_run_takes_a_new_or_empty_folder_and_resume_needs_a_checkpoint(tmp_path: Path, caplog) -> None:
    caplog.set_level(logging.WARNING)
    check_run_folder(tmp_path / "new", resume=False)
    (tmp_path / "empty").mkdir()
    check_run_folder(tmp_path / "empty", resume=False)
    assert caplog.records == []
    with pytest.raises(CheckpointError, match=r"empty/ckpt.pt: nothing to resume \(no checkpoint in "):
        check_run_folder(tmp_path / "empty", resume=True)
    (tmp_path / "empty" / "ckpt.pt").write_bytes(b"")
    with pytest.raises(UserError, match=r"ckpt.pt exists: pass --resume to continue that run or choose another"):
        check_run_folder(tmp_path / "empty", resume=False)
    check_run_folder(tmp_path / "empty", resume=True)


def test_a_run_stopped_before_its_first_checkpoint_is_cleared_with_a_warning(tmp_path: Path, caplog) -> None:
    caplog.set_level(logging.WARNING)
    run_config = {"config": {"model": {}, "loss": {}, "train": {}}, "samples": 3}
    (tmp_path / "config.json").write_text(json.dumps(run_config))
    for name in ("log.jsonl", "best.pt", ".ckpt.pt.k3j2a.tmp.pt"):  # the last: a write a SIGKILL cut short
        (tmp_path / name).write_text("{}")
    (tmp_path / "train.log").write_text("what tee wrote")  # not the run's: kept
    check_run_folder(tmp_path, resume=False)
    (warning,) = caplog.records
    assert warning.getMessage() == (
        f"{tmp_path}: removed .ckpt.pt.k3j2a.tmp.pt, best.pt, config.json, log.jsonl, left by a run stopped before "
        "its first checkpoint; starting afresh"
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["train.log"]  # no stale best.pt beside the new run's
    check_run_folder(tmp_path, resume=False)  # a folder with a scheduler's log only is a fresh run's
    assert len(caplog.records) == 1


def test_another_commands_results_or_a_users_files_are_refused(tmp_path: Path) -> None:
    (tmp_path / "eval").mkdir()
    (tmp_path / "eval" / "metrics.json").write_text("{}")
    (tmp_path / "eval" / RECORD_FILE).write_text(json.dumps({"command": "sdmnet eval", "files": ["metrics.json"]}))
    with pytest.raises(UserError) as raised:
        check_run_folder(tmp_path / "eval", resume=False)
    assert str(raised.value) == (
        f"{tmp_path / 'eval'}: holds the results of `sdmnet eval`; a training run needs a folder of its own"
    )
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "config.json").write_text('{"exposure": 3}')
    with pytest.raises(UserError) as raised:
        check_run_folder(tmp_path / "mine", resume=False)
    assert str(raised.value) == (
        f"{tmp_path / 'mine'}: holds a config.json that is not a training run's; allowed: a new or empty folder, or a "
        "run folder (with ckpt.pt to --resume)"
    )
    (tmp_path / "mine" / "config.json").unlink()
    (tmp_path / "mine" / "best.pt").write_text("someone's weights")
    with pytest.raises(UserError, match="holds best.pt but no training run's config.json beside it"):
        check_run_folder(tmp_path / "mine", resume=False)
    assert (tmp_path / "mine" / "best.pt").read_text() == "someone's weights"


def test_train_into_a_users_folder_is_one_line_exit_2_and_touches_nothing(tmp_path: Path, capsys) -> None:
    out = tmp_path / "mine"
    out.mkdir()
    (out / "config.json").write_text("my own settings")
    (out / "notes.txt").write_text("keep")
    code = main(["train", "--data", str(tmp_path), "--preset", "cpu", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith(f"sdmnet: error: {out}: holds a config.json that is not a training run's"), err
    assert {p.name: p.read_text() for p in out.iterdir()} == {"config.json": "my own settings", "notes.txt": "keep"}
