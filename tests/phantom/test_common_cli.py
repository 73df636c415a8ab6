"""Bad input over every command of both CLIs: one line on stderr, exit 2, no traceback, nothing left behind.

The table below runs each command (in-process through ``main(argv)``, a few through a real subprocess) on each
kind of bad input that applies to it: missing and unreadable files, truncated images and PFMs, images of unequal
size, NaN and -inf in labels, negative or huge numbers, unknown names, empty folders, an output path under a
regular file (tests run as root, where ``chmod`` does not stop writes), and a full disk. Each must print exactly
one line, ``PROG[ COMMAND]: error: ...`` naming the file, key or value, exit with 2, and leave the work folder as
it was.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "sdmnet"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "render"))

from dataset_fakes import fake_sample, make, write_scene
from stereo_fixtures import calib_for, textured_pair, to16, write_ours_dataset

from phantom.common.cli import error_text, float_range, int_range
from render.dataset.factory import generate
from render.formats import read_pfm, write_calib, write_pfm, write_png

REPO = Path(__file__).resolve().parents[2]


def _truncate(path: Path, keep: float = 0.5) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """Every input the table names, made once: good data and one damaged copy per kind of damage."""
    root = tmp_path_factory.mktemp("inputs")
    paths: dict[str, Path] = {}
    paths["data"] = root / "data"
    write_ours_dataset(paths["data"], (1, 1, 1))
    for kind in ("trunc_png", "trunc_pfm", "unequal", "nan", "neginf"):
        folder = root / kind
        write_ours_dataset(folder, (1, 1, 1))
        for sample in sorted(folder.glob("*/0000*")):
            if kind == "trunc_png":
                _truncate(sample / "im1.png")
            elif kind == "trunc_pfm":
                _truncate(sample / "disp0.pfm")
            elif kind == "unequal":
                write_png(sample / "im1.png", np.zeros((40, 96), np.uint16))
            else:
                disp = read_pfm(sample / "disp0.pfm")
                disp[10, 10:20] = np.nan if kind == "nan" else -np.inf
                write_pfm(sample / "disp0.pfm", disp)
        paths[kind] = folder
    paths["empty"] = root / "empty"
    paths["empty"].mkdir()
    paths["file"] = root / "notes.txt"
    paths["file"].write_text("a regular file\n")
    paths["garbage"] = root / "garbage.bin"
    paths["garbage"].write_bytes(b"\x00\xffPK not a checkpoint, not JSON, not TOML \x01")
    paths["bad_toml"] = root / "bad.toml"
    paths["bad_toml"].write_text('[phantom]\nscene = "acrylic"\n[phantom.vessels\ncount = ')
    paths["bad_calib"] = root / "bad_calib.txt"
    paths["bad_calib"].write_text("cam0=[1 0 0; 0 1 0]\nbaseline=x\n")
    left, right, _ = textured_pair(48, 96, seed=1)
    pair = root / "pair"
    write_png(pair / "im0.png", to16(left))
    write_png(pair / "im1.png", to16(right))
    write_calib(pair / "calib.txt", calib_for(96, 48))
    paths["pair"] = pair
    paths["short_png"] = root / "short.png"
    paths["short_png"].write_bytes((pair / "im0.png").read_bytes()[:100])
    paths["small_png"] = root / "small.png"
    write_png(paths["small_png"], to16(left[:40]))
    paths["short_pfm"] = root / "short.pfm"
    write_pfm(paths["short_pfm"], np.ones((48, 96), np.float32))
    _truncate(paths["short_pfm"], 0.6)
    paths["nan_pfm"] = root / "nan.pfm"
    write_pfm(paths["nan_pfm"], np.full((32, 64), np.nan, np.float32))  # the tiny rig of the factory samples
    paths["scene"] = Path(write_scene(root))
    paths["factory"] = root / "factory"
    generate(make(str(paths["scene"])), paths["factory"], sample_fn=fake_sample, progress=False)
    paths["factory_trunc"] = root / "factory_trunc"
    generate(make(str(paths["scene"])), paths["factory_trunc"], sample_fn=fake_sample, progress=False)
    _truncate(paths["factory_trunc"] / "train" / "00000" / "im0.png")
    paths["huge"] = Path(str(2**70))  # only its text is used
    return {name: str(path) for name, path in paths.items()}


F, S = "vein-factory", "sdmnet"
# (command line with {placeholders}, a fragment the one error line must hold)
CASES: list[tuple[str, str, str]] = [
    # vein-factory phantom
    (F, "phantom --scene nosuch --out {out}", "nosuch"),
    (F, "phantom --scene {bad_toml} --out {out}", "bad.toml"),
    (F, "phantom --scene {empty} --out {out}", "empty"),
    (F, "phantom --scene acrylic --seed -5 --out {out}", "--seed: -5 is out of range; allowed: >= 0"),
    (F, "phantom --scene acrylic --seed {huge} --out {out}", "--seed"),
    (F, "phantom --scene acrylic --seed 1.5 --out {out}", "'1.5' is not an integer"),
    (F, "phantom --scene acrylic --out {file}/sub", "is a regular file"),
    # vein-factory render
    (F, "render --scene acrylic --rig tiny --quality test --seed -5 --out {out}", "--seed: -5"),
    (F, "render --scene nosuch --rig tiny --quality test --out {out}", "nosuch"),
    (F, "render --scene acrylic --rig nosuch --quality test --out {out}", "nosuch"),
    (F, "render --scene acrylic --rig tiny --quality nosuch --out {out}", "nosuch"),
    (F, "render --scene acrylic --rig tiny --quality test --threads 0 --out {out}", "--threads: 0 is out of range"),
    (F, "render --scene acrylic --rig tiny --quality test --out {file}/s7", "is a regular file"),
    # vein-factory dataset
    (F, "dataset --scene acrylic --rig tiny --quality test --n 0 --out {out}", "--n: 0 is out of range"),
    (
        F,
        "dataset --scene acrylic --rig tiny --quality test --n 100000000000 --out {out}",
        "allowed: >= 1 and <= 10000000",
    ),
    (F, "dataset --scene acrylic --rig tiny --quality test --threads 100000 --out {out}", "--threads: 100000"),
    (F, "dataset --scene acrylic --rig tiny --quality test --n 4 --split 1/2 --out {out}", "--split '1/2'"),
    (F, "dataset --scene acrylic --rig tiny --quality test --n 4 --split 1/2/3 --out {out}", "adds up to 6"),
    (F, "dataset --scene acrylic --rig tiny --quality test --seed -5 --out {out}", "--seed: -5"),
    (F, "dataset --scene acrylic --rig tiny --quality test --workers 0 --out {out}", "--workers: 0"),
    (F, "dataset --scene acrylic --rig tiny --quality test --n 4 --shard 5/2 --out {out}", "--shard '5/2'"),
    (F, "dataset --scene nosuch --rig tiny --quality test --out {out}", "nosuch"),
    (F, "dataset --scene acrylic --rig tiny --quality test --backend spark --out {out}", "'spark'"),
    (F, "dataset --scene acrylic --rig tiny --quality test --out {file}/ds", "is a regular file"),
    (
        F,
        "dataset --scene acrylic --rig tiny --quality test --n 4 --out {data}",
        "no sample folder carries a checksums.json",
    ),
    # vein-factory preview
    (F, "preview {missing} --out {out}/sheet.png", "missing"),
    (F, "preview {empty} --out {out}/sheet.png", "empty"),
    (F, "preview {factory} --count 0 --out {out}/sheet.png", "--count: 0 is out of range"),
    (F, "preview {factory_trunc} --out {out}/sheet.png", "im0.png"),
    (F, "preview {factory} --out {file}/sheet.png", "is a regular file"),
    # vein-factory validate
    (F, "validate {missing}", "missing"),
    (F, "validate {empty}", "holds no manifest.json"),
    (F, "validate {factory} --lr-tol -1", "--lr-tol: -1.0 is out of range"),
    (F, "validate {factory} --depth-tol nan", "--depth-tol: nan is out of range"),
    # vein-factory bench
    (F, "bench render --scene nosuch --rig tiny", "nosuch"),
    (F, "bench render --scene acrylic --rig tiny --quality test --spp 0", "--spp: 0 is out of range"),
    (F, "bench render --scene acrylic --rig tiny --quality test --crop 64by32", "--crop"),
    (F, "bench dataset --rig tiny --quality test --pairs 0", "--pairs: 0 is out of range"),
    (F, "bench dataset --rig nosuch --quality test --pairs 2", "nosuch"),
    (F, "bench nosuch", "invalid choice: 'nosuch'"),
    (F, "nosuch", "invalid choice: 'nosuch'"),
    # sdmnet train
    (S, "train --data {missing} --preset cpu --perceptual random --out {out}", "missing"),
    (S, "train --data {empty} --preset cpu --perceptual random --out {out}", "empty"),
    (S, "train --data {data} --preset nosuch --perceptual random --out {out}", "nosuch"),
    (S, "train --data {data} --preset {bad_toml} --perceptual random --out {out}", "bad.toml"),
    (S, "train --data {data} --preset cpu --iterations 0 --out {out}", "--iterations: 0 is out of range"),
    (S, "train --data {data} --preset cpu --seed -5 --out {out}", "--seed: -5"),
    (S, "train --data {trunc_png} --preset cpu --perceptual random --out {out}", "im1.png"),
    (S, "train --data {unequal} --preset cpu --perceptual random --out {out}", "differ"),
    (S, "train --data {data} --preset cpu --perceptual random --device nosuch --out {out}", "nosuch"),
    (S, "train --data {data} --preset cpu --perceptual random --out {file}/run", "is a regular file"),
    (S, "train --left {missing} --right {empty} --preset cpu --perceptual random --out {out}", "missing"),
    (S, "train --left {empty} --preset cpu --perceptual random --out {out}", "--right"),
    (S, "train --data {data} --preset cpu --perceptual random --val {missing} --out {out}", "missing"),
    (S, "train --data {data} --preset cpu --val-every -1 --out {out}", "--val-every: -1 is out of range"),
    (S, "train --data {data} --preset cpu --workers -1 --out {out}", "--workers: -1 is out of range"),
    (S, "train --data {data} --preset cpu --cache-pairs 0 --out {out}", "--cache-pairs: 0 is out of range"),
    (S, "train --data {data} --preset cpu --prefilter-sigma -1 --out {out}", "--prefilter-sigma"),
    (S, "train --data {data} --preset cpu --loader nosuch --out {out}", "invalid choice: 'nosuch'"),
    # sdmnet bench
    (S, "bench --presets nosuch", "nosuch"),
    (S, "bench --presets cpu --steps -1", "--steps: -1 is out of range"),
    (S, "bench --presets cpu --out {file}/b.json", "is a regular file"),
    # sdmnet bench-loader
    (S, "bench-loader --pairs 0", "--pairs: 0 is out of range"),
    (S, "bench-loader --pairs 2 --workers -1", "--workers: -1 is out of range"),
    (S, "bench-loader --pairs 2 --iterations 0", "--iterations: 0 is out of range"),
    (S, "bench-loader --pairs 2 --crop 64", "--crop"),
    # sdmnet eval
    (S, "eval --data {missing} --method sgbm --out {out}", "missing"),
    (S, "eval --data {empty} --method sgbm --out {out}", "empty"),
    (S, "eval --data {data} --checkpoint {missing} --out {out}", "checkpoint not found"),
    (S, "eval --data {data} --checkpoint {garbage} --out {out}", "garbage.bin"),
    (S, "eval --data {data} --method nosuch --out {out}", "invalid choice: 'nosuch'"),
    (S, "eval --data {data} --split nosuch --method sgbm --out {out}", "no 'nosuch' folder; allowed: train, val, test"),
    (S, "eval --data {data} --method sgbm --limit 0 --out {out}", "--limit: 0 is out of range"),
    (S, "eval --data {data} --method sgbm --error-max -1 --out {out}", "--error-max: -1.0 is out of range"),
    (S, "eval --data {data} --method sgbm --error-max inf --out {out}", "--error-max: inf is out of range"),
    (S, "eval --data {trunc_png} --method sgbm --out {out}", "im1.png"),
    (S, "eval --data {trunc_pfm} --method sgbm --out {out}", "disp0.pfm"),
    (S, "eval --data {unequal} --method sgbm --out {out}", "differ in size"),
    (S, "eval --data {nan} --method sgbm --out {out}", "disp0.pfm"),
    (S, "eval --data {neginf} --method sgbm --out {out}", "disp0.pfm"),
    (S, "eval --data {data} --method sgbm --sgbm-params {garbage} --out {out}", "garbage.bin"),
    (S, "eval --data {data} --method sgbm --sgbm-params {missing} --out {out}", "missing"),
    (S, "eval --data {data} --method sgbm --sgbm-params {empty} --out {out}", "empty"),
    (S, "eval --data {data} --method sgbm --error-max 1e400 --out {out}", "--error-max: inf is out of range"),
    (S, "eval --data {data} --checkpoint {empty} --out {out}", "checkpoint not found"),
    (S, "eval --data {data} --method sgbm --tune-data {missing} --out {out}", "missing"),
    (S, "eval --data {data} --method sgbm --out {file}/eval", "is a regular file"),
    # sdmnet compare
    (S, "compare --data {data} --out {out}", "nothing to compare"),
    (S, "compare --data {data} --runs {missing} --out {out}", "checkpoint not found"),
    (S, "compare --data {data} --runs {garbage} --out {out}", "garbage.bin"),
    (S, "compare --data {empty} --sgbm --out {out}", "empty"),
    (S, "compare --data {trunc_pfm} --sgbm --out {out}", "disp0.pfm"),
    (S, "compare --data {data} --sgbm --out {file}/cmp", "is a regular file"),
    # sdmnet experiment ablation
    (S, "experiment ablation --data {missing} --preset cpu --perceptual random --out {out}", "missing"),
    (S, "experiment ablation --data {data} --preset nosuch --perceptual random --out {out}", "nosuch"),
    (S, "experiment ablation --data {data} --preset cpu --iterations 0 --out {out}", "--iterations: 0"),
    (S, "experiment ablation --data {data} --preset cpu --seed -1 --out {out}", "--seed: -1"),
    (S, "experiment ablation --data {data} --hand {missing} --perceptual random --out {out}", "missing"),
    (S, "experiment nosuch", "invalid choice: 'nosuch'"),
    # sdmnet predict
    (
        S,
        "predict --left {missing} --right {pair}/im1.png --calib {pair}/calib.txt --method sgbm --out {out}",
        "missing",
    ),
    (
        S,
        "predict --left {short_png} --right {pair}/im1.png --calib {pair}/calib.txt --method sgbm --out {out}",
        "short",
    ),
    (S, "predict --left {small_png} --right {pair}/im1.png --calib {pair}/calib.txt --method sgbm --out {out}", "size"),
    (S, "predict --left {pair}/im0.png --right {pair}/im1.png --calib {bad_calib} --method sgbm --out {out}", "calib"),
    (S, "predict --left {pair}/im0.png --right {pair}/im1.png --method sgbm --out {out}", "--calib"),
    (S, "predict --left {pair}/im0.png --right {pair}/im1.png --calib {empty} --method sgbm --out {out}", "empty"),
    (S, "predict --input {empty} --method sgbm --out {out}", "no pair found"),
    (S, "predict --input {trunc_png} --method sgbm --out {out}", "im1.png"),
    (S, "predict --input {pair} --checkpoint {garbage} --out {out}", "garbage.bin"),
    (S, "predict --input {pair} --method sgbm --out {file}/p", "is a regular file"),
    # sdmnet measure
    (S, "measure --sample {missing} --label --out {out}", "missing"),
    (S, "measure --sample {pair} --label --out {out}", "disp0.pfm"),
    (S, "measure --sample {factory}/train/00000 --disparity {short_pfm} --out {out}", "short.pfm"),
    (S, "measure --sample {factory}/train/00000 --disparity {nan_pfm} --out {out}", "nan.pfm"),
    (S, "measure --sample {factory}/train/00000 --disparity {missing} --out {out}", "missing"),
    (S, "measure --sample {factory}/train/00000 --out {out}", "give exactly one"),
    (S, "measure --sample {factory}/train/00000 --label --out {out}", "vessels[0] lacks diameter_mm"),
]
# These also run as real processes, to see the console's exit code and stderr, and the traceback with --debug.
SUBPROCESS = {
    k
    for k, (_, line, _) in enumerate(CASES)
    if line.startswith(
        ("phantom --scene nosuch", "dataset --scene acrylic --rig tiny --quality test --n 4 --split 1/2 ")
    )
    or line.startswith("eval --data {nan}")
}


def _run_in_process(cli: str, argv: list[str], capsys: pytest.CaptureFixture) -> tuple[int, str]:
    if cli == F:
        from render.cli import main
    else:
        from sdmnet.cli import main
    code = main(argv)
    return code, capsys.readouterr().err


def _files(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


@pytest.mark.parametrize("case", range(len(CASES)), ids=[f"{c[0]} {c[1].split(' -')[0]}" for c in CASES])
def test_bad_input_is_one_line_exit_2_and_leaves_nothing(case, world, tmp_path, capsys, monkeypatch) -> None:
    cli, line, fragment = CASES[case]
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    names = {**world, "out": str(work / "out"), "missing": str(work / "missing")}
    argv = [part.format(**names) for part in line.split()]
    before = {name: _files(Path(path)) for name, path in world.items() if Path(path).is_dir()}
    code, err = _run_in_process(cli, argv, capsys)
    lines = err.strip().splitlines()
    assert "Traceback" not in err, err
    assert code == 2 and len(lines) == 1, err
    assert lines[0].startswith(f"{cli}") and ": error: " in lines[0], lines[0]
    assert fragment in lines[0], lines[0]
    assert _files(work) == [], _files(work)  # no partial output
    assert {name: _files(Path(path)) for name, path in world.items() if Path(path).is_dir()} == before
    if case in SUBPROCESS:
        proc = _console(cli, argv, work)
        assert proc.returncode == 2 and proc.stderr.strip().splitlines() == lines, proc.stderr
        assert _files(work) == []
        debug = _console(cli, ["--debug", *argv], work)  # the traceback, only when asked for
        assert debug.returncode != 0 and "Traceback" in debug.stderr, debug.stderr
    print(f"{cli} | {line} | {lines[0]}")  # the table of the closing note (pytest -rP shows it)


def _console(cli: str, argv: list[str], cwd: Path) -> subprocess.CompletedProcess:
    """Run a CLI as a real process (``python -m``) with this tree on the path."""
    module = "render.cli" if cli == F else "sdmnet.cli"
    env = {"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"}
    return subprocess.run(
        [sys.executable, "-m", module, *argv], capture_output=True, text=True, cwd=cwd, env=env, timeout=120
    )


def test_full_disk_during_a_dataset_is_one_line_and_keeps_finished_samples(tmp_path, capsys, monkeypatch) -> None:
    """The suite's simulated full disk (the third sample's writer raises ENOSPC) through the real command."""
    from dataset_fakes import failing_sample

    from render.cli import main
    from render.dataset import job as dataset_job

    monkeypatch.setattr(dataset_job, "_default_sample_fn", lambda: failing_sample)
    scene = write_scene(tmp_path)
    out = tmp_path / "ds"
    argv = ["dataset", "--scene", scene, "--rig", "tiny", "--quality", "test", "--n", "4", "--split", "2/1/1"]
    code = main([*argv, "--seed", "3", "--out", str(out), "--no-progress"])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "No space left on device" in lines[0], lines
    assert "free some space and run the same command again" in lines[0]
    manifest = json.loads((out / "manifest.json").read_text())
    assert [e["status"] for e in manifest["samples"]] == ["done", "done", "pending", "pending"]
    assert not any((out / ".work").iterdir())


def test_typed_ranges_and_error_text() -> None:
    import argparse

    seed = int_range(0)
    assert seed("7") == 7
    with pytest.raises(argparse.ArgumentTypeError, match="-5 is out of range; allowed: >= 0"):
        seed("-5")
    with pytest.raises(argparse.ArgumentTypeError, match="out of range"):
        seed(str(2**63))
    tol = float_range(0.0, 100.0)
    assert tol("2.5") == 2.5
    for bad in ("nan", "inf", "-0.1", "100.5"):
        with pytest.raises(argparse.ArgumentTypeError):
            tol(bad)
    assert error_text(OSError(28, "No space left on device", "/d/x")).startswith("/d/x: No space left on device")
    assert error_text(FileNotFoundError(2, "No such file or directory", "a.png")) == "a.png: No such file or directory"


@pytest.mark.parametrize(
    "line",
    [
        "eval --data {data} --method sgbm --out {out}",
        "predict --input {pair} --method sgbm --out {out}",
        "compare --data {data} --sgbm --out {out}",
    ],
)
def test_a_full_disk_on_any_write_is_one_line_and_leaves_no_partial_output(line, world, tmp_path, capsys, monkeypatch):
    """Every atomic write fails as on a full disk (the fsync before the rename raises ENOSPC)."""
    from phantom.common import files
    from sdmnet.cli import main

    def full(_fd: int) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(files.os, "fsync", full)
    work = tmp_path / "work"
    work.mkdir()
    argv = [part.format(**world, out=str(work / "out")) for part in line.split()]
    code = main(argv)
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "No space left on device" in lines[0], lines
    assert f"{work / 'out'}/" in lines[0]  # names the file it could not write
    assert _files(work) == []
