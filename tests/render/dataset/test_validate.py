"""validate: a clean dataset passes with hand-computed summary figures; each kind of damage has its own message."""

from __future__ import annotations

import json

import numpy as np
import pytest
from dataset_fakes import fake_sample, make, two_layer_labels, write_scene

from render.dataset.factory import generate
from render.dataset.spec import sample_seed
from render.dataset.validate import lr_errors, validate_dataset
from render.formats import read_pfm, write_pfm
from render.rig import load_rig


@pytest.fixture
def scene(tmp_path) -> str:
    return write_scene(tmp_path)


def test_clean_dataset_passes_with_hand_computed_summary(tmp_path, scene) -> None:
    out = tmp_path / "ds"
    generate(make(scene), out, sample_fn=fake_sample, progress=False)
    report = validate_dataset(out)
    assert report.ok, report.problems
    assert report.samples == {"train": 2, "val": 1, "test": 1}
    tiny = load_rig("tiny")
    labels = [two_layer_labels(tiny.width, tiny.height, sample_seed(3, k)) for k in range(4)]
    lo = min(float(np.float32(lab["disp0"].min())) for lab in labels)
    hi = max(float(np.float32(lab["disp0"].max())) for lab in labels)
    assert report.disparity_range == (lo, hi)
    assert report.vessel_fraction == np.mean([lab["fg0"].mean() for lab in labels])
    assert "4 samples (2 train, 1 val, 1 test)" in report.summary()


def test_each_kind_of_damage_has_its_own_message(tmp_path, scene) -> None:
    out = tmp_path / "ds"
    generate(make(scene, n=5, split=(5, 0, 0)), out, sample_fn=fake_sample, progress=False)
    (out / "train/00000/disp1.pfm").write_bytes((out / "train/00000/disp1.pfm").read_bytes()[:40])
    (out / "train/00001/mask0nocc.png").unlink()
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["samples"][2]["files"]["calib.txt"] = "0" * 64
    (out / "manifest.json").write_text(json.dumps(manifest))
    disp = read_pfm(out / "train/00003/disp0.pfm")
    write_pfm(out / "train/00003/disp0.pfm", disp + 3.0)  # no longer matches disp1 (nor depth)
    disp = read_pfm(out / "train/00004/disp1.pfm")
    disp[0, 0] = 60.0  # tiny rig's search range is smaller
    write_pfm(out / "train/00004/disp1.pfm", disp)
    problems = validate_dataset(out).problems
    text = "\n".join(problems)
    assert "train/00000/disp1.pfm: corrupted PFM" in text
    assert "train/00000/disp1.pfm: wrong checksum" in text
    assert "train/00001/mask0nocc.png: missing file" in text
    assert "train/00002/calib.txt: wrong checksum (differs from manifest.json)" in text
    assert "train/00003: left-right inconsistent" in text and "view 0" in text
    assert "train/00003/depth0.pfm:" in text and "disagree with f*b/(disp + doffs) by more than 5 %" in text
    ndisp = load_rig("tiny").ndisp
    assert "train/00004/disp1.pfm: disparity range [" in text and f"is outside [0, {ndisp})" in text
    # nothing else is reported: every problem is one of the damages made above
    assert len(problems) == len(set(problems))
    assert all(
        p.startswith(("train/00000/disp1", "train/00001/mask0", "train/00002/calib", "train/00003", "train/00004"))
        for p in problems
    ), problems


def test_lr_errors_by_hand() -> None:
    d0 = np.array([[2.0, 2.0, 2.0, 2.0, 2.0]])
    d1 = np.array([[2.0, 2.0, 2.0, 2.5, 9.0]])
    valid = np.array([[False, False, True, True, True]])
    # from left col 2 -> right col 0 (2.0, exact); col 3 -> right col 1; col 4 -> right col 2
    np.testing.assert_allclose(lr_errors(d0, d1, valid, -1.0), [0.0, 0.0, 0.0])
    d0_half = np.array([[2.5, 2.5, 2.5, 2.5, 2.5]])
    # left col 4 with d 2.5 -> right col 1.5: interpolation of 2.0 and 2.0 gives 2.0, error 0.5
    np.testing.assert_allclose(lr_errors(d0_half, d1, np.array([[0, 0, 0, 0, 1]], bool), -1.0), [0.5])


def test_validate_command_prints_problems_and_exits_non_zero(tmp_path, scene, capsys) -> None:
    from render.cli import main

    out = tmp_path / "ds"
    generate(make(scene), out, sample_fn=fake_sample, progress=False)
    assert main(["validate", str(out)]) == 0
    text = capsys.readouterr().out
    assert "4 samples (2 train, 1 val, 1 test)" in text and text.strip().endswith("OK")
    (out / "test/00003/phantom.json").unlink()
    assert main(["validate", str(out)]) == 1
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("problem: ") and "test/00003/phantom.json" in lines[0] and "missing" in lines[0]
    assert len([line for line in lines if line.startswith("problem: ")]) == 1 and lines[-1].split()[0] == "1"
