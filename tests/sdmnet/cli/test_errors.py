"""``sdmnet`` on bad input: one line on stderr naming the file, key or value, exit 2, nothing left behind.

Every command on each kind of bad input that applies to it (missing and unreadable files, truncated images and
PFMs, images of unequal size, NaN and -inf in labels, negative or huge numbers, unknown names, empty folders, an
output path under a regular file), through the shared check :func:`cli_errors.check_one_line_error`; and a full
disk on any write.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from cli_errors import check_case, common_inputs, files_under, truncate
from dataset_fakes import fake_sample, make, write_scene
from stereo_fixtures import calib_for, textured_pair, to16, write_ours_dataset

from render.dataset.factory import generate
from render.formats import read_pfm, write_calib, write_pfm, write_png
from sdmnet.cli import main

PROG = "sdmnet"


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """Every input the table names, made once: good data and one damaged copy per kind of damage."""
    root = tmp_path_factory.mktemp("inputs")
    paths = common_inputs(root)
    paths["data"] = root / "data"
    write_ours_dataset(paths["data"], (1, 1, 1))
    for kind in ("trunc_png", "trunc_pfm", "unequal", "nan", "neginf"):
        folder = root / kind
        write_ours_dataset(folder, (1, 1, 1))
        for sample in sorted(folder.glob("*/0000*")):
            if kind == "trunc_png":
                truncate(sample / "im1.png")
            elif kind == "trunc_pfm":
                truncate(sample / "disp0.pfm")
            elif kind == "unequal":
                write_png(sample / "im1.png", np.zeros((40, 96), np.uint16))
            else:
                disp = read_pfm(sample / "disp0.pfm")
                disp[10, 10:20] = np.nan if kind == "nan" else -np.inf
                write_pfm(sample / "disp0.pfm", disp)
        paths[kind] = folder
    paths["garbage"] = root / "garbage.bin"
    paths["garbage"].write_bytes(b"\x00\xffPK not a checkpoint, not JSON, not TOML \x01")
    paths["bogus_rig"] = root / "bogus_rig.toml"
    paths["bogus_rig"].write_text('[model]\nrig = "bogus"\n')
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
    truncate(paths["short_pfm"], 0.6)
    paths["nan_pfm"] = root / "nan.pfm"
    write_pfm(paths["nan_pfm"], np.full((32, 64), np.nan, np.float32))  # the tiny rig of the factory samples
    paths["inf_pfm"] = root / "inf.pfm"
    write_pfm(paths["inf_pfm"], np.full((32, 64), np.inf, np.float32))  # +inf everywhere: no value at all
    paths["factory"] = root / "factory"
    generate(make(write_scene(root)), paths["factory"], sample_fn=fake_sample, progress=False)
    paths["tta_run"] = root / "tta_run"  # a run folder as time-to-accuracy reads it, validated on val pair 00001
    paths["tta_run"].mkdir()
    (paths["tta_run"] / "config.json").write_text(json.dumps({"crop": [40, 80], "validation": {"pairs": ["00001"]}}))
    (paths["tta_run"] / "log.jsonl").write_text(json.dumps({"iteration": 0, "time_s": 1.0, "val_mae_px": 2.0}) + "\n")
    return {name: str(path) for name, path in paths.items()}


TRAIN = "train --data {data} --preset cpu"
RANDOM = "--perceptual random"
SGBM = "eval --data {data} --method sgbm"
PAIR = "predict --left {pair}/im0.png --right {pair}/im1.png"
CALIB = "--right {pair}/im1.png --calib {pair}/calib.txt --method sgbm --out {out}"
SAMPLE = "measure --sample {factory}/train/00000"
REGULAR_FILE = "{file} is a regular file"
NO_LAYOUT = ("no pair found", "--left", "--right", "--format")
SKIP = "--skip-bad leaves such pairs out"
EMPTY = "an empty path names the working folder"  # a path argument given as '' (--preset=): named as itself
PRESET = ("a preset name", "or a TOML file")  # the hint of a bad pair, where the command has --skip-bad
PFM_BYTES = str(48 * 96 * 4)  # the body a 96 x 48 float PFM header promises
# (command line with {placeholders}, the facts the one error line must hold)
CASES: list[tuple[str, tuple[str, ...]]] = [
    # sdmnet train
    (f"train --data {{missing}} --preset cpu {RANDOM} --out {{out}}", ("{missing}", "not found")),
    (f"train --data {{empty}} --preset cpu {RANDOM} --out {{out}}", ("{empty}", *NO_LAYOUT)),
    (f"train --data {{data}} --preset nosuch {RANDOM} --out {{out}}", ("preset 'nosuch'", "sdmnet_nosuch.toml")),
    (f"train --data {{data}} --preset {{bad_toml}} {RANDOM} --out {{out}}", ("{bad_toml}", "TOML", "line 3")),
    (f"{TRAIN} --iterations 0 --out {{out}}", ("--iterations", "0", ">= 1")),
    (f"{TRAIN} --seed -5 --out {{out}}", ("--seed", "-5", ">= 0")),
    (f"train --data {{trunc_png}} --preset cpu {RANDOM} --out {{out}}", ("{trunc_png}/", "im1.png")),
    (f"train --data {{unequal}} --preset cpu {RANDOM} --out {{out}}", ("{unequal}/", "96 x 48", "96 x 40", SKIP)),
    (f"{TRAIN} {RANDOM} --device nosuch --out {{out}}", ("--device nosuch", "cpu, cuda, cuda:N")),
    (f"{TRAIN} {RANDOM} --out {{file}}/run", ("--out {file}/run", REGULAR_FILE)),
    (f"train --left {{missing}} --right {{empty}} --preset cpu {RANDOM} --out {{out}}", ("{missing}", "not found")),
    (f"train --left {{empty}} --preset cpu {RANDOM} --out {{out}}", ("--left", "--right")),
    (f"{TRAIN} {RANDOM} --val {{missing}} --out {{out}}", ("{missing}", "not found")),
    (f"{TRAIN} --val-every -1 --out {{out}}", ("--val-every", "-1", ">= 0")),
    (f"{TRAIN} --workers -1 --out {{out}}", ("--workers", "-1", ">= 0", "<= 64")),
    (f"{TRAIN} --cache-pairs 0 --out {{out}}", ("--cache-pairs", "0", ">= 1")),
    (f"{TRAIN} --prefilter-sigma -1 --out {{out}}", ("--prefilter-sigma", "-1.0", ">= 0.0")),
    (f"{TRAIN} --loader nosuch --out {{out}}", ("--loader", "'nosuch'", "'auto', 'stream', 'memory'")),
    (
        f"{TRAIN} {RANDOM} --vgg {{garbage}} --out {{out}}",
        ("--vgg {garbage}", "only --perceptual imagenet loads", "(--perceptual: 'random')"),
    ),
    (f"{TRAIN} --no-perceptual --vgg {{garbage}} --out {{out}}", ("(--no-perceptual: 'off')",)),
    (
        "train --data {data} --preset cpu --vgg {garbage} --out {out}",
        ("--vgg {garbage}", "(the preset's loss.perceptual (cpu): 'off')"),
    ),
    # sdmnet bench
    ("bench --presets nosuch", ("preset 'nosuch'",)),
    ("bench --presets cpu --steps -1", ("--steps", "-1", ">= 1")),
    ("bench --presets cpu --shape 99999999x64", ("--shape '99999999x64'", "<= 4096")),  # was an allocation traceback
    ("bench --presets {bogus_rig}", ("{bogus_rig}", "key 'model.rig' = 'bogus'", "unknown rig", "cpu, paper, tiny")),
    ("bench --presets cpu --out {file}/b.json", ("--out {file}/b.json", REGULAR_FILE)),
    ("bench --presets cpu --psmnet-max-disp 100000", ("--psmnet-max-disp", "100000", "<= 4096")),  # was 15 GB
    (
        "bench --presets cpu --shape 32x64 --psmnet-max-disp 68",
        ("--psmnet-max-disp 68", "64 px wide", "--shape 32x64", "a multiple of 4 from 4 to 64"),
    ),
    ("bench --presets cpu --psmnet-max-disp 6", ("--psmnet-max-disp 6", "256 px wide", "preset 'cpu'")),  # a traceback
    (
        "bench --presets cpu --out {factory}/manifest.json",
        ("--out {factory}/manifest.json", "inside {factory}, a dataset"),
    ),
    ("bench --presets cpu --out {file}", ("--out {file}", "not an earlier output of this command")),
    ("bench --presets cpu --out=", ("--out ''", "an empty path", "a file path")),  # ran, then wrote nothing
    ("bench --presets=", ("--presets ''", EMPTY, *PRESET)),  # was ".: is a folder, not a TOML file"
    # sdmnet bench-loader
    ("bench-loader --pairs 0", ("--pairs", "0", ">= 1")),
    ("bench-loader --pairs 2 --workers -1", ("--workers", "-1", ">= 0")),
    ("bench-loader --pairs 2 --iterations 0", ("--iterations", "0", ">= 1")),
    ("bench-loader --pairs 2 --crop 64", ("--crop", "2 arguments")),
    (
        "bench-loader --pairs 2 --height 32 --width 64 --crop 64 128",
        ("--crop 64 128", "larger than the generated pairs"),
    ),
    ("bench-loader --pairs 2 --preset {missing}.toml", ("{missing}.toml", "preset file not found")),
    ("bench-loader --pairs 2 --json {file}/x.json", ("--json {file}/x.json", REGULAR_FILE)),
    ("bench-loader --pairs 2 --json {factory}/manifest.json", ("--json {factory}/manifest.json", "a dataset")),
    ("bench-loader --pairs 2 --json {factory}/val/b.json", ("--json {factory}/val/b.json", "inside {factory}")),
    ("bench-loader --pairs 2 --json {file}", ("--json {file}", "not an earlier output of this command")),
    ("bench-loader --pairs 2 --json=", ("--json ''", "an empty path", "a JSON file to write")),
    ("bench-loader --pairs 2 --work {blank}", ("--work ''", "an empty path")),
    ("bench-loader --pairs 2 --work {file}", ("--work {file}", "not a folder")),
    ("bench-loader --pairs 2 --work {factory}", ("--work {factory}", "a dataset's root")),
    ("bench-loader --pairs 2 --work {factory}/val", ("--work {factory}/val", "inside {factory}, a dataset")),
    ("bench-loader --pairs 2 --work {factory}/val/00002", ("--work {factory}/val/00002", "a sample of a dataset")),
    (
        "bench-loader --pairs 2 --height 64 --width 128 --crop 32 64 --preset paper",
        ("--preset paper", "128 px wide", "region margin of 168 px", "--width > 168"),
    ),
    ("bench-loader --pairs 1000000", ("--pairs 1000000", "float32", "GiB", "memory available", "at most")),
    ("bench-loader --pairs 2 --preset=", ("--preset ''", EMPTY, *PRESET)),
    # sdmnet eval
    ("eval --data {missing} --method sgbm --out {out}", ("{missing}", "not found")),
    ("eval --data {empty} --method sgbm --out {out}", ("{empty}", *NO_LAYOUT)),
    ("eval --data {file} --method sgbm --out {out}", ("{file}: is a file, not a dataset folder",)),
    (
        f"train --left {{empty}} --right {{empty}} --preset cpu {RANDOM} --out {{out}}",
        ("{empty} and {empty}: no images matched by file name",),
    ),
    ("eval --data {data} --checkpoint {missing} --out {out}", ("{missing}", "checkpoint not found")),
    ("eval --data {data} --checkpoint {garbage} --out {out}", ("{garbage}", "checkpoint")),
    ("eval --data {data} --method nosuch --out {out}", ("--method", "'nosuch'", "'sgbm'")),
    ("eval --data {data} --split nosuch --method sgbm --out {out}", ("{data}", "'nosuch'", "train, val, test")),
    ("eval --data {data} --split . --method sgbm --out {out}", ("{data}", "--split '.'", "train, test, val folders")),
    ("compare --data {data} --split . --sgbm --out {out}", ("{data}", "--split '.'", "allowed: one split")),
    (f"{SGBM} --limit 0 --out {{out}}", ("--limit", "0", ">= 1")),
    (f"{SGBM} --error-max -1 --out {{out}}", ("--error-max", "-1.0", "> 0.0")),
    (f"{SGBM} --error-max inf --out {{out}}", ("--error-max", "inf", "> 0.0")),
    ("eval --data {trunc_png} --method sgbm --out {out}", ("{trunc_png}/", "im1.png")),
    ("eval --data {trunc_pfm} --method sgbm --out {out}", ("{trunc_pfm}/", "disp0.pfm", PFM_BYTES)),
    ("eval --data {unequal} --method sgbm --out {out}", ("{unequal}/", "96 x 48", "96 x 40", SKIP)),
    ("eval --data {nan} --method sgbm --out {out}", ("{nan}/", "disp0.pfm", "10 pixels", "row 10, col 10")),
    ("eval --data {neginf} --method sgbm --out {out}", ("{neginf}/", "disp0.pfm", "10 pixels", "row 10, col 10")),
    (f"{SGBM} --sgbm-params {{garbage}} --out {{out}}", ("{garbage}", "JSON")),
    (f"{SGBM} --sgbm-params {{missing}} --out {{out}}", ("{missing}", "not found")),
    (f"{SGBM} --sgbm-params {{empty}} --out {{out}}", ("{empty}", "directory")),
    (f"{SGBM} --error-max 1e400 --out {{out}}", ("--error-max", "inf", "> 0.0")),
    ("eval --data {data} --checkpoint {empty} --out {out}", ("{empty}/ckpt.pt", "checkpoint not found")),
    ("eval --data {data} --checkpoint= --out {out}", ("--checkpoint ''", EMPTY, "a checkpoint file or run folder")),
    ("eval --data= --method sgbm --out {out}", ("--data ''", EMPTY, "a dataset folder")),
    (f"{SGBM} --tune-data {{missing}} --out {{out}}", ("{missing}", "not found")),
    (f"{SGBM} --out {{file}}/eval", ("--out {file}/eval", REGULAR_FILE)),
    # sdmnet compare
    ("compare --data {data} --out {out}", ("nothing to compare", "--method", "--predictions", "--runs", "--sgbm")),
    ("compare --data {data} --runs {missing} --out {out}", ("{missing}", "checkpoint not found")),
    ("compare --data {data} --runs {garbage} --out {out}", ("{garbage}", "checkpoint")),
    ("compare --data {empty} --sgbm --out {out}", ("{empty}", *NO_LAYOUT)),
    ("compare --data {trunc_pfm} --sgbm --out {out}", ("{trunc_pfm}/", "disp0.pfm", PFM_BYTES)),
    ("compare --data {data} --sgbm --out {file}/cmp", ("--out {file}/cmp", REGULAR_FILE)),
    # sdmnet experiment ablation
    (f"experiment ablation --data {{missing}} --preset cpu {RANDOM} --out {{out}}", ("{missing}", "not found")),
    (f"experiment ablation --data {{data}} --preset nosuch {RANDOM} --out {{out}}", ("preset 'nosuch'",)),
    (
        f"experiment ablation --data {{data}} --preset cpu {RANDOM} --variants full full --out {{out}}",
        ("--variants full full", "every variant must appear once"),
    ),
    ("experiment ablation --data {data} --preset cpu --iterations 0 --out {out}", ("--iterations", "0", ">= 1")),
    ("experiment ablation --data {data} --preset cpu --seed -1 --out {out}", ("--seed", "-1", ">= 0")),
    (f"experiment ablation --data {{data}} --hand {{missing}} {RANDOM} --out {{out}}", ("{missing}", "not found")),
    (  # before any run trains: the evaluation of a hand folder read whole would refuse it after training
        f"experiment ablation --data {{data}} --hand {{pair}} --preset cpu {RANDOM} --out {{out}}",
        ("--hand {pair}", "no split folders", "a hand dataset with a test folder"),
    ),
    (  # another command's folder (a training run): the ablation resumes only its own
        f"experiment ablation --data {{data}} --preset cpu {RANDOM} --out {{tta_run}}",
        ("--out {tta_run}", "holds files that no earlier run of this command wrote there", "config.json"),
    ),
    (f"experiment ablation --data {{data}} --preset= {RANDOM} --out {{out}}", ("--preset ''", EMPTY, *PRESET)),
    ("experiment proxy-labels --data {data} --preset= --out {out}", ("--preset ''", EMPTY, *PRESET)),
    ("experiment photometric-offset --data {data} --checkpoint= --out {out}", ("--checkpoint ''", EMPTY)),
    (  # the weights would be ignored: the perceptual term is random
        f"experiment ablation --data {{data}} --preset cpu {RANDOM} --vgg {{garbage}} --out {{out}}",
        ("--vgg {garbage}", "only --perceptual imagenet loads", "(--perceptual random)"),
    ),
    ("experiment nosuch", ("'nosuch'", "'ablation'")),
    ("experiment", ("sdmnet experiment: error: no EXPERIMENT given", "ablation", "proxy-labels")),
    # sdmnet experiment photometric-offset, proxy-labels: one split at a time, never all of them together
    ("experiment photometric-offset --data {data} --split . --out {out}", ("{data}", "--split '.'", "one split")),
    ("experiment photometric-offset --data {data} --reach 0 --out {out}", ("--reach 0.0 px", "allowed: a finite")),
    ("experiment photometric-offset --data {data} --reach -1 --out {out}", ("--reach -1.0 px", "> 0")),
    ("experiment photometric-offset --data {data} --reach nan --out {out}", ("--reach nan px", "out of range")),
    ("experiment photometric-offset --data {data} --step nan --out {out}", ("--step nan px", "<= --reach (3.0 px)")),
    ("experiment proxy-labels --data {data} --split= --out {out}", ("{data}", "--split ''", "one split")),
    # sdmnet predict
    (f"predict --left {{missing}} {CALIB}", ("{missing}", "not found")),
    (f"predict --left {{short_png}} {CALIB}", ("{short_png}", "image")),
    (f"predict --left {{small_png}} {CALIB}", ("{small_png}", "(96, 40)", "(96, 48)")),
    (f"{PAIR} --calib {{bad_calib}} --method sgbm --out {{out}}", ("{bad_calib}", "'cam1'")),
    (f"{PAIR} --method sgbm --out {{out}}", ("--calib", "--left DIR --right DIR")),
    (f"{PAIR} --calib {{empty}} --method sgbm --out {{out}}", ("{empty}", "directory")),
    ("predict --input {empty} --method sgbm --out {out}", ("{empty}", *NO_LAYOUT)),
    ("predict --input {trunc_png} --method sgbm --out {out}", ("{trunc_png}/", "im1.png")),
    ("predict --input {pair} --checkpoint {garbage} --out {out}", ("{garbage}", "checkpoint")),
    ("predict --input {pair} --method sgbm --out {file}/p", ("--out {file}/p", REGULAR_FILE)),
    # sdmnet measure
    ("measure --sample {missing} --label --out {out}", ("--sample {missing}", "no such folder", "a sample folder")),
    (f"{SAMPLE} --disparity {{inf_pfm}} --out {{out}}", ("--disparity {inf_pfm}", "no pixel has a finite disparity")),
    ("measure --sample {pair} --label --out {out}", ("{pair}/phantom.json", "not found", "a simulated sample")),
    ("measure --sample {file} --label --out {out}", ("--sample {file}", "is a file, not a sample folder")),
    ("measure --sample {factory} --label --out {out}", ("--sample {factory}", "a dataset or a split", "{factory}/")),
    ("measure --sample {factory}/train --label --out {out}", ("{factory}/train", "such as {factory}/train/0000")),
    (f"{SAMPLE} --label --device nosuch --out {{out}}", ("--device nosuch", "which only --checkpoint gives")),
    (f"{SAMPLE} --method sgbm --precision float32 --out {{out}}", ("--precision float32", "only --checkpoint")),
    (f"{SAMPLE} --label --sgbm-params {{garbage}} --out {{out}}", ("--sgbm-params {garbage}", "only --method sgbm")),
    ("measure --sample= --label --out {out}", ("--sample ''", EMPTY, "a sample folder")),  # was "disp0.pfm: not found"
    (f"{SAMPLE} --checkpoint= --out {{out}}", ("--checkpoint ''", EMPTY, "a checkpoint file or run folder")),
    (f"{SAMPLE} --disparity {{short_pfm}} --out {{out}}", ("{short_pfm}", PFM_BYTES)),
    (f"{SAMPLE} --disparity {{nan_pfm}} --out {{out}}", ("{nan_pfm}", "2048 pixels", "row 0, col 0")),
    (f"{SAMPLE} --disparity {{missing}} --out {{out}}", ("{missing}", "not found")),
    (f"{SAMPLE} --out {{out}}", ("--checkpoint", "--method sgbm", "--disparity", "--label")),
    (
        f"{SAMPLE} --label --out {{out}}",
        ("{factory}/train/00000/phantom.json", "vessels[0]", "diameter_mm", "centerline_mm"),
    ),
]
# These also run as real processes, to see the console's exit code and stderr, and the traceback with --debug.
CONSOLE = {"eval --data {nan} --method sgbm --out {out}"}


@pytest.mark.parametrize(
    ("line", "facts"), CASES, ids=[line.split(" -")[0] + f" {k}" for k, (line, _) in enumerate(CASES)]
)
def test_bad_input_is_one_line_exit_2_and_leaves_nothing(line, facts, world, tmp_path, capsys, monkeypatch) -> None:
    check_case(
        main, PROG, line, facts, world, tmp_path, capsys, monkeypatch, console_lines=CONSOLE, module="sdmnet.cli"
    )


@pytest.mark.parametrize(
    "line",
    [
        "experiment proxy-labels --data {unequal} --out {out}",
        "experiment photometric-offset --data {unequal} --out {out}",
        "experiment time-to-accuracy {tta_run} --data {unequal} --out {out}",
        f"experiment ablation --data {{unequal}} --preset cpu {RANDOM} --out {{out}}",
    ],
)
def test_a_bad_pair_is_named_without_advising_an_option_the_command_lacks(line, world, tmp_path, capsys, monkeypatch):
    """These commands have no --skip-bad: the line names the pair and its problem, and no option to skip it."""
    facts = ("{unequal}/", "96 x 48", "96 x 40")
    error = check_case(main, PROG, line, facts, world, tmp_path, capsys, monkeypatch, console_lines=set(), module="")
    assert "--skip-bad" not in error, error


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
    assert files_under(work) == []
