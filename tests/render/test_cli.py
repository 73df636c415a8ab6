"""``vein-factory`` on bad input: one line on stderr naming the file, key or value, exit 2, nothing left behind.

Every command (render, dataset, preview, validate, bench) on each kind of bad input that applies to it, through
the shared check :func:`cli_errors.check_one_line_error`; and a full disk in the middle of a dataset.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from cli_errors import REPO, check_case, common_inputs, truncate
from dataset_fakes import fake_sample, make, write_scene

from render.cli import main
from render.dataset.factory import generate
from render.formats import write_png

PROG = "vein-factory"


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """The inputs the table names, made once: a factory dataset, a damaged copy, a folder that is not one."""
    root = tmp_path_factory.mktemp("inputs")
    paths = common_inputs(root)
    paths["data"] = root / "data"  # sample folders and a manifest, but not the factory's: nothing to rebuild from
    write_png(paths["data"] / "train" / "00000" / "im0.png", np.zeros((48, 96), np.uint16))
    (paths["data"] / "manifest.json").write_text(json.dumps({"format_version": 1}))
    scene = write_scene(root)
    paths["factory"] = root / "factory"
    generate(make(scene), paths["factory"], sample_fn=fake_sample, progress=False)
    paths["misspelt"] = root / "misspelt.toml"  # it rendered with the default materials, without a word
    paths["misspelt"].write_text((REPO / "scenes" / "acrylic.toml").read_text().replace("[materials]", "[material]"))
    paths["no_roulette"] = root / "no_roulette.toml"
    paths["no_roulette"].write_text("[quality]\nspp = 4\nmax_depth = 32\nrr_depth = 40\n")
    paths["factory_trunc"] = root / "factory_trunc"
    generate(make(scene), paths["factory_trunc"], sample_fn=fake_sample, progress=False)
    truncate(paths["factory_trunc"] / "train" / "00000" / "im0.png")
    paths["factory_noval"] = root / "factory_noval"  # its manifest lists val/00002 as done; the folder is gone
    generate(make(scene), paths["factory_noval"], sample_fn=fake_sample, progress=False)
    shutil.rmtree(paths["factory_noval"] / "val")
    paths["factory_pending"] = root / "factory_pending"  # planned, nothing finished yet
    paths["factory_pending"].mkdir()
    manifest = json.loads((paths["factory"] / "manifest.json").read_text())
    manifest["samples"] = [{**e, "status": "pending"} for e in manifest["samples"]]
    (paths["factory_pending"] / "manifest.json").write_text(json.dumps(manifest))
    paths["factory_badentry"] = root / "factory_badentry"  # a manifest whose second sample entry is a number
    shutil.copytree(paths["factory"], paths["factory_badentry"])
    manifest = json.loads((paths["factory"] / "manifest.json").read_text())
    manifest["samples"][1] = 7
    (paths["factory_badentry"] / "manifest.json").write_text(json.dumps(manifest))
    return {name: str(path) for name, path in paths.items()}


RENDER = "render --scene acrylic --rig tiny --quality test"
DATASET = "dataset --scene acrylic --rig tiny --quality test"
REGULAR_FILE = "{file} is a regular file"
# (command line with {placeholders}, the facts the one error line must hold)
CASES: list[tuple[str, tuple[str, ...]]] = [
    # vein-factory render
    (f"{RENDER} --seed -5 --out {{out}}", ("--seed", "-5", ">= 0")),
    ("render --scene nosuch --rig tiny --quality test --out {out}", ("nosuch", "not found")),
    ("render --scene {misspelt} --rig tiny --quality test --out {out}", ("{misspelt}", "unknown table [material]")),
    ("render --scene acrylic --rig tiny --quality {no_roulette} --out {out}", ("rr_depth' = 40", "max_depth = 32")),
    ("render --scene acrylic --rig nosuch --quality test --out {out}", ("rig 'nosuch'", "cpu, paper, tiny")),
    ("render --scene acrylic --rig tiny --quality nosuch --out {out}", ("quality 'nosuch'", "final, quick, test")),
    (f"{RENDER} --threads 0 --out {{out}}", ("--threads", "0", ">= 1", "<= 4096")),
    (f"{RENDER} --out {{file}}/s7", ("--out {file}/s7", REGULAR_FILE)),
    # vein-factory dataset
    (f"{DATASET} --n 0 --out {{out}}", ("--n", "0", ">= 1")),
    (f"{DATASET} --n 100000000000 --out {{out}}", ("--n", "100000000000", ">= 1", "<= 10000000")),
    (f"{DATASET} --threads 100000 --out {{out}}", ("--threads", "100000", "<= 4096")),
    (f"{DATASET} --n 4 --split 1/2 --out {{out}}", ("--split '1/2'", "TRAIN/VAL/TEST")),
    (f"{DATASET} --n 4 --split 1/2/3 --out {{out}}", ("--split 1/2/3", "6", "--n is 4")),
    (f"{DATASET} --seed -5 --out {{out}}", ("--seed", "-5", ">= 0")),
    (f"{DATASET} --workers 0 --out {{out}}", ("--workers", "0", ">= 1")),
    (f"{DATASET} --n 4 --shard 5/2 --out {{out}}", ("--shard '5/2'", "0 <= I < N")),
    ("dataset --scene nosuch --rig tiny --quality test --out {out}", ("nosuch", "not found")),
    (f"{DATASET} --backend spark --out {{out}}", ("--backend", "'spark'", "'local', 'ray'")),
    (f"{DATASET} --out {{file}}/ds", ("--out {file}/ds", REGULAR_FILE)),
    (f"{DATASET} --n 4 --out {{data}}", ("{data}/manifest.json", "checksums.json", "--overwrite")),
    # vein-factory preview
    ("preview {missing} --out {out}/sheet.png", ("{missing}", "dataset folder not found")),
    ("preview {empty} --out {out}/sheet.png", ("{empty}", "holds no manifest.json and no sample folders")),
    ("preview {factory} --count 0 --out {out}/sheet.png", ("--count", "0", ">= 1")),
    ("preview {factory_trunc} --out {out}/sheet.png", ("{factory_trunc}/train/00000/im0.png",)),
    ("preview {factory} --out {file}/sheet.png", ("--out {file}/sheet.png", REGULAR_FILE)),
    ("preview {factory} --out {out}/sheet.jpg", ("--out {out}/sheet.jpg", "a PNG image", "ending in .png")),
    ("preview {factory} --out {factory}/sheet.png", ("--out {factory}/sheet.png", "inside {factory}, a dataset")),
    # vein-factory validate
    ("validate {missing}", ("{missing}", "not found")),
    ("validate {empty}", ("{empty}", "manifest.json")),
    ("validate {factory} --lr-tol -1", ("--lr-tol", "-1.0", ">= 0.0")),
    ("validate {factory} --depth-tol nan", ("--depth-tol", "nan", ">= 0.0")),
    # vein-factory stats, and the dataset argument of preview and validate
    ("stats {blank}", ("dir ''", "an empty path", "a folder made by vein-factory dataset")),
    ("stats {file}", ("{file}: is a file, not a dataset folder",)),
    ("stats {factory}/val", ("{factory}/val: is a split folder", "not the dataset's root", "(here: {factory})")),
    ("validate {factory}/val/00002", ("{factory}/val/00002: is a sample folder", "(here: {factory})")),
    ("preview {factory}/val --out {out}/sheet.png", ("{factory}/val: is a split folder", "(here: {factory})")),
    ("preview {blank} --out {out}/sheet.png", ("dir ''", "an empty path", "a folder made by vein-factory dataset")),
    ("stats {factory_pending}", ("{factory_pending}: no finished sample", "of 4 planned")),
    ("stats {factory_noval}", ("{factory_noval}: sample val/00002 is missing", "unfinished", "vein-factory dataset")),
    ("preview {factory_noval} --out {out}/sheet.png", ("{factory_noval}: sample val/00002 is missing",)),
    ("stats {factory_badentry}", ("{factory_badentry}/manifest.json: samples[1] = 7 is not an object", "index")),
    ("preview {factory_badentry} --out {out}/sheet.png", ("{factory_badentry}/manifest.json: samples[1] = 7",)),
    # vein-factory bench
    ("bench render --scene nosuch --rig tiny", ("nosuch", "not found")),
    ("bench render --scene acrylic --rig tiny --quality test --spp 0", ("--spp", "0", ">= 2")),
    ("bench render --scene acrylic --rig tiny --quality test --crop 64by32", ("--crop '64by32'", "128x64")),
    ("bench render --scene acrylic --rig tiny --quality test nosuch", ("quality 'nosuch'", "final, quick, test")),
    ("bench render --scene acrylic --rig tiny --quality test --spp 3", ("--spp 3", "must be even")),
    ("bench render --scene acrylic --rig tiny --quality test --max-depth 4", ("--max-depth 4", "rr_depth 8", ">= 8")),
    (
        "bench optics --scene acrylic --quality test --cache-dir {blank} --out {out}",
        ("--cache-dir ''", "working folder"),
    ),
    (
        "bench optics --scene acrylic --quality test --cache-dir {file} --out {out}",
        ("--cache-dir {file}", "not a folder"),
    ),
    ("bench optics --scene acrylic --cache-dir {factory} --out {out}", ("--cache-dir {factory}", "a dataset's root")),
    ("bench dataset --rig tiny --quality test --pairs 0", ("--pairs", "0", ">= 1")),
    ("bench dataset --rig nosuch --quality test --pairs 2", ("rig 'nosuch'", "cpu, paper, tiny")),
    ("bench nosuch", ("'nosuch'", "'render', 'optics', 'dataset'")),
    ("nosuch", ("'nosuch'", "'phantom'", "'render'", "'dataset'", "'preview'", "'validate'")),
]
# These also run as real processes, to see the console's exit code and stderr, and the traceback with --debug.
CONSOLE = {f"{DATASET} --n 4 --split 1/2 --out {{out}}"}


@pytest.mark.parametrize(
    ("line", "facts"), CASES, ids=[line.split(" -")[0] + f" {k}" for k, (line, _) in enumerate(CASES)]
)
def test_bad_input_is_one_line_exit_2_and_leaves_nothing(line, facts, world, tmp_path, capsys, monkeypatch) -> None:
    check_case(
        main, PROG, line, facts, world, tmp_path, capsys, monkeypatch, console_lines=CONSOLE, module="render.cli"
    )


def test_full_disk_during_a_dataset_is_one_line_and_keeps_finished_samples(tmp_path, capsys, monkeypatch) -> None:
    """The suite's simulated full disk (the third sample's writer raises ENOSPC) through the real command."""
    from dataset_fakes import failing_sample

    from render.dataset import job as dataset_job

    monkeypatch.setattr(dataset_job, "_default_sample_fn", lambda: failing_sample)
    scene = write_scene(tmp_path)
    out = tmp_path / "ds"
    argv = ["dataset", "--scene", scene, "--rig", "tiny", "--quality", "test", "--n", "4", "--split", "2/1/1"]
    code = main([*argv, "--seed", "3", "--out", str(out), "--no-progress"])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "No space left on device" in lines[0], lines
    assert "free some space" in lines[0] and "the same command again" in lines[0], lines[0]
    manifest = json.loads((out / "manifest.json").read_text())
    assert [e["status"] for e in manifest["samples"]] == ["done", "done", "pending", "pending"]
    assert not any((out / ".work").iterdir())


def test_validate_names_a_damaged_manifest_entry_and_the_samples_that_verify(world, capsys) -> None:
    """It stopped with a traceback (AttributeError: 'int' object has no attribute 'get') on an entry that was 7."""
    root = world["factory_badentry"]
    code = main(["validate", root])
    out, err = capsys.readouterr()
    problems = [line for line in out.splitlines() if line.startswith("problem: ")]
    assert code == 1 and "Traceback" not in out + err, out + err
    assert problems[0] == (
        f"problem: {root}/manifest.json: samples[1] = 7 is not an object; allowed: an object with index, split, "
        "status (and path, split_index, seed, files once done)"
    )
    assert problems[1].startswith(f"problem: {root}: 4 sample folders verify against their own checksums.json")
