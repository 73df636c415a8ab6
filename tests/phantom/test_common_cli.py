"""The shared CLI plumbing of ``phantom.common.cli``: typed ranges, the one-line error text, the help's defaults.

The commands' own error tables live beside each package: ``tests/phantom/test_cli.py``,
``tests/render/test_cli.py`` and ``tests/sdmnet/cli/test_errors.py``.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import pytest

from phantom.common.cli import error_text, float_range, int_range


def test_typed_ranges_and_error_text() -> None:
    seed = int_range(0)
    assert seed("7") == 7
    with pytest.raises(argparse.ArgumentTypeError) as caught:
        seed("-5")
    assert all(fact in str(caught.value) for fact in ("-5", "out of range", ">= 0")), caught.value
    with pytest.raises(argparse.ArgumentTypeError, match="out of range"):
        seed(str(2**63))
    tol = float_range(0.0, 100.0)
    assert tol("2.5") == 2.5
    for bad in ("nan", "inf", "-0.1", "100.5"):
        with pytest.raises(argparse.ArgumentTypeError):
            tol(bad)
    assert error_text(OSError(28, "No space left on device", "/d/x")).startswith("/d/x: No space left on device")
    assert error_text(FileNotFoundError(2, "No such file or directory", "a.png")) == "a.png: No such file or directory"


def _every_parser(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    found = [parser]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                found += _every_parser(sub)
    return found


def test_every_option_states_one_default_in_help() -> None:
    import render.cli
    import sdmnet.cli

    parsers = _every_parser(render.cli.build_parser()) + _every_parser(sdmnet.cli.build_parser())
    assert len(parsers) > 20
    worded = required = 0
    for parser in parsers:
        text = " ".join(parser.format_help().split())
        assert not re.search(r"\(default: [^)]*\) \(default:", text), parser.prog
        assert "(default: None)" not in text, parser.prog  # "not given" is said in words, or needs no words
        assert "(default: False)" not in text, parser.prog  # a flag is off unless given
        assert not re.search(r"\(default: (\[\])?\)", text), parser.prog  # nor "(default: )" for an empty one
        for action in parser._actions:
            shown = action.help and " ".join(action.help.replace("%%", "%").split())
            if action.required and action.option_strings and shown:
                required += 1
                assert f"{shown} (default:" not in text, (parser.prog, action.dest)  # nothing to default to
            if shown and "(default:" in shown:
                worded += 1
                assert shown in text and f"{shown} (default:" not in text, (parser.prog, action.dest)
    assert worded >= 5  # the options whose help says its default in words, e.g. --threads (default: all cores)
    assert required >= 10  # e.g. sdmnet eval --out, vein-factory dataset --out


# Options typed as a bare int or float whose command checks the value itself, naming its allowed range in one line
# (the value's range lives with the config it fills: a vessel depth, a plate's GGX alpha, a LossConfig key).
CHECKED_BY_THE_COMMAND = {
    ("vein-factory bench optics", "depths"),
    ("vein-factory bench optics", "plate_depths"),
    ("vein-factory bench optics", "plate_roughness"),
    ("sdmnet experiment photometric-offset", "reach"),
    ("sdmnet experiment photometric-offset", "step"),
    ("sdmnet experiment proxy-labels", "block"),
    ("sdmnet experiment proxy-labels", "sigma"),
}


def test_every_numeric_option_is_range_checked() -> None:
    import render.cli
    import sdmnet.cli

    bare = set()
    for parser in _every_parser(render.cli.build_parser()) + _every_parser(sdmnet.cli.build_parser()):
        bare |= {(parser.prog, a.dest) for a in parser._actions if a.type in (int, float)}
    # --bootstrap is checked where the resamples are made (Bootstrap), by every command that takes it.
    bare = {(prog, dest) for prog, dest in bare if dest != "bootstrap"}
    assert bare <= CHECKED_BY_THE_COMMAND, sorted(bare - CHECKED_BY_THE_COMMAND)


@pytest.mark.parametrize(
    ("argv", "missing", "choices"),
    [
        (["sdmnet"], "COMMAND", ("train", "eval", "experiment", "measure")),
        (
            ["sdmnet", "experiment"],
            "EXPERIMENT",
            ("ablation", "time-to-accuracy", "photometric-offset", "proxy-labels"),
        ),
        (["vein-factory"], "COMMAND", ("phantom", "render", "dataset", "bench")),
        (["vein-factory", "bench"], "TARGET", ("render", "optics", "dataset")),
    ],
)
def test_a_missing_subcommand_is_one_line_naming_it_and_the_choices(argv, missing, choices, capsys) -> None:
    """Not the help on stdout with no error line: the missing subcommand and what it may be, exit 2."""
    import render.cli
    import sdmnet.cli

    main = render.cli.main if argv[0] == "vein-factory" else sdmnet.cli.main
    assert main(argv[1:]) == 2
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert out == "" and len(lines) == 1, (out, err)
    prog = " ".join(argv)
    assert lines[0].startswith(f"{prog}: error: no {missing} given; allowed: ") and f"see {prog} --help" in lines[0]
    assert all(choice in lines[0] for choice in choices), lines[0]


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["vein-factory", "validate", ""], "dir '': an empty path names the working folder; allowed: a folder made by"),
        (["vein-factory", "stats", ""], "dir '': an empty path"),
        (["sdmnet", "pool", "", "x", "--out", "o"], "CMP '': an empty path"),
        (["sdmnet", "experiment", "time-to-accuracy", "", "--data", "d", "--out", "o"], "RUN '': an empty path"),
        (["sdmnet", "bench", "--presets", "cpu", ""], "--presets '': an empty path"),  # one of a list
        (["sdmnet", "train", "--left", "", "--right", "r", "--out", "o"], "--left '': an empty path"),
    ],
)
def test_an_empty_path_argument_is_named_as_itself_before_anything_runs(argv, named, capsys, tmp_path, monkeypatch):
    """'' would read the working folder and be named as something else (``.: is a folder``, ``ckpt.pt: not found``)."""
    import render.cli
    import sdmnet.cli

    monkeypatch.chdir(tmp_path)
    main = render.cli.main if argv[0] == "vein-factory" else sdmnet.cli.main
    assert main(argv[1:]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{argv[0]}: error: {named}"), lines
    assert list(tmp_path.iterdir()) == []


def test_path_arguments_names_only_arguments_the_parser_has() -> None:
    from phantom.common.cli import path_arguments

    parser = argparse.ArgumentParser(prog="x")
    parser.add_argument("--data")
    with pytest.raises(ValueError, match="x: no argument with dest 'nosuch'"):
        path_arguments(parser, nosuch="a folder")


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["vein-factory", "bench", "optics", "--seed", "-1"], "argument --seed: -1 is out of range"),
        (["vein-factory", "bench", "optics", "--ref-spp", "0"], "argument --ref-spp: 0 is out of range"),
        (["vein-factory", "bench", "optics", "--ref-rows", "-3"], "argument --ref-rows: -3 is out of range"),
        (["vein-factory", "bench", "optics", "--mc-photons", "-5"], "argument --mc-photons: -5 is out of range"),
        (
            ["sdmnet", "eval", "--data", "D", "--method", "sgbm", "--bootstrap-seed", "-1"],
            "argument --bootstrap-seed: -1 is out of range",
        ),
        (
            ["sdmnet", "experiment", "photometric-offset", "--data", "D", "--sigma", "nan"],
            "argument --sigma: nan is out of range",
        ),
        (["sdmnet", "train", "--data", "D", "--prefilter-sigma", "1e308"], "argument --prefilter-sigma: 1e+308 is out"),
        (
            ["sdmnet", "eval", "--data", "D", "--method", "sgbm", "--bootstrap", "100000000000"],
            "--bootstrap 100000000000: the number of resamples must be >= 1 and <= 100000",
        ),
        (
            ["sdmnet", "experiment", "photometric-offset", "--data", "D", "--step", "1e-9"],
            "gives more than 2001 offsets; allowed: step >= reach / 1000",
        ),
    ],
)
def test_a_bad_number_is_refused_before_anything_runs(argv, needle, capsys, tmp_path) -> None:
    import render.cli
    import sdmnet.cli

    main = render.cli.main if argv[0] == "vein-factory" else sdmnet.cli.main
    assert main([*argv[1:], "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("argv", "marker", "needle"),
    [
        (
            ["vein-factory", "render", "--scene", "acrylic", "--rig", "tiny", "--quality", "test"],
            "checksums.json",
            "is a sample of a dataset (checksums.json)",
        ),
        (["vein-factory", "phantom", "--scene", "acrylic"], "manifest.json", "is a dataset's root (manifest.json)"),
        (["sdmnet", "eval", "--data", "D", "--method", "sgbm"], "manifest.json", "is a dataset's root"),
        (["vein-factory", "preview", "D"], "", "is a folder; allowed: a file name"),
        (["sdmnet", "train", "--data", "D"], "FILE", "exists and is not a folder; allowed: a folder, or a new path"),
        (["vein-factory", "dataset", "--scene", "acrylic", "--rig", "tiny"], "FILE", "exists and is not a folder"),
    ],
)
def test_an_out_of_the_wrong_kind_is_refused_before_anything_runs(argv, marker, needle, capsys, tmp_path) -> None:
    import render.cli
    import sdmnet.cli

    out = tmp_path / "out"
    if marker == "FILE":
        out.write_text("notes")
    else:
        out.mkdir()
        if marker:
            (out / marker).write_text("{}")
    before = sorted((p.name, p.read_bytes()) for p in out.iterdir()) if out.is_dir() else out.read_bytes()
    main = render.cli.main if argv[0] == "vein-factory" else sdmnet.cli.main
    assert main([*argv[1:], "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1, err
    assert (sorted((p.name, p.read_bytes()) for p in out.iterdir()) if out.is_dir() else out.read_bytes()) == before


@pytest.mark.parametrize("inner", ["ev", "ev/deeper", "sheet.png"])
def test_an_out_inside_a_sample_folder_is_refused_before_anything_runs(inner, capsys, tmp_path) -> None:
    """It was accepted: the sample folder then held another command's results beside its checksummed files."""
    import render.cli
    import sdmnet.cli
    from phantom.common.files import check_output_path

    sample = tmp_path / "data" / "test" / "00016"
    sample.mkdir(parents=True)
    (sample / "checksums.json").write_text("{}")
    (sample / "im0.png").write_bytes(b"")
    out = sample / inner
    argv = ["preview", str(tmp_path / "data")] if inner.endswith(".png") else None
    code = (
        render.cli.main([*argv, "--out", str(out)])
        if argv
        else sdmnet.cli.main(["eval", "--data", str(tmp_path / "data"), "--method", "sgbm", "--out", str(out)])
    )
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert f"{out}: is inside {sample}, a sample of a dataset (checksums.json); choose another --out" in err
    assert sorted(p.name for p in sample.iterdir()) == ["checksums.json", "im0.png"]
    # A folder that merely holds a file of that name (a download's checksums) is not a sample.
    (sample / "im0.png").unlink()
    check_output_path(out)


def test_a_file_output_replaces_only_an_earlier_output_of_its_command_and_nothing_in_a_dataset(tmp_path) -> None:
    """sdmnet bench --out DATA/manifest.json and bench-loader --json DATA/manifest.json replaced the manifest."""
    import json

    from phantom.common.files import OutputPathError, check_output_path, json_with_keys

    earlier = json_with_keys("rows", "table")
    data = tmp_path / "data"
    (data / "val" / "00012").mkdir(parents=True)
    (data / "manifest.json").write_text(json.dumps({"format": "veinstereo-dataset", "samples": []}))
    for inside in ("manifest.json", "notes.json", "val/b.json", "val/00012/b.json"):
        with pytest.raises(OutputPathError, match=f"^--out {data / inside}: is inside {data}, a dataset"):
            check_output_path(data / inside, kind="file", earlier=earlier)
    (tmp_path / "other").mkdir()  # another program's manifest.json does not make a dataset
    (tmp_path / "other" / "manifest.json").write_text('{"name": "web app"}')
    check_output_path(tmp_path / "other" / "b.json", kind="file", earlier=earlier)
    mine, notes = tmp_path / "b.json", tmp_path / "notes.json"
    mine.write_text(json.dumps({"rows": [], "table": ""}))
    notes.write_text(json.dumps({"rows": []}))
    check_output_path(mine, kind="file", earlier=earlier)  # an earlier output of the command: replaced
    with pytest.raises(OutputPathError, match="not an earlier output of this command"):
        check_output_path(notes, "--json", kind="file", earlier=earlier)
    (data / "manifest.json").write_text("{broken")  # still a dataset while sample folders lie beside it
    (data / "val" / "00012" / "checksums.json").write_text("{}")
    with pytest.raises(OutputPathError, match="a dataset"):
        check_output_path(data / "x.json", kind="file")
    # through a link: a link to a split or sample folder lies in the dataset all the same
    (tmp_path / "split_link").symlink_to(data / "val")
    with pytest.raises(OutputPathError, match=f"is inside {data.resolve()}, a dataset"):
        check_output_path(tmp_path / "split_link" / "x.png", kind="file")
    (data / "val" / "00012" / "im0.png").write_bytes(b"")
    (tmp_path / "sample_link").symlink_to(data / "val" / "00012")
    with pytest.raises(OutputPathError, match="a sample of a dataset"):
        check_output_path(tmp_path / "sample_link" / "eval")


def _job_parser(job, resumable: bool = False, raised: type[BaseException] | None = None) -> argparse.ArgumentParser:
    from phantom.common.cli import add_command

    top = argparse.ArgumentParser(prog="tool")
    command = add_command(top.add_subparsers(), "job", job, "a job", "tool job --out X", keeps_partial_output=resumable)
    command.add_argument("--out", required=True)
    command.add_argument("--samples", type=int, default=3)
    command.add_argument("--input", help="a file the job reads")
    command.set_defaults(raised=raised)
    return top


def _scores(args: argparse.Namespace) -> int:
    """A results command: one file per sample, then the summary; ``args.raised`` stops it after the first file."""
    for k in range(args.samples):
        Path(args.out, "samples", f"{k}.txt").parent.mkdir(parents=True, exist_ok=True)
        Path(args.out, "samples", f"{k}.txt").write_text(f"{k} of {args.samples}")
        if args.raised:
            raise args.raised("stopped")
    Path(args.out, "summary.md").write_text(f"{args.samples} samples")
    return 0


def _tree(folder: Path) -> dict[str, str]:
    return {p.relative_to(folder).as_posix(): p.read_text() for p in folder.rglob("*") if p.is_file()}


@pytest.mark.parametrize("raised, code", [(KeyboardInterrupt, 130), (RuntimeError, None)])
@pytest.mark.parametrize("resumable", [False, True])
def test_an_interrupted_or_crashed_command_leaves_no_half_written_out(tmp_path, raised, code, resumable):
    """Ctrl-C in sdmnet eval used to leave a new --out with a few maps and no metrics.json, and an earlier
    --out with some of its maps overwritten."""
    from phantom.common.cli import run_main

    def run(folder: Path) -> int | None:
        parser = _job_parser(_scores, resumable, raised)
        if code is None:
            with pytest.raises(RuntimeError, match="stopped"):  # a bug keeps its traceback
                run_main(parser, ["job", "--out", str(folder)])
            return None
        return run_main(parser, ["job", "--out", str(folder)])

    new = tmp_path / "new"
    assert run(new) == code
    assert new.exists() == resumable  # a new folder goes, unless it holds resumable work
    if resumable:
        return
    earlier = tmp_path / "earlier"
    assert run_main(_job_parser(_scores), ["job", "--out", str(earlier)]) == 0
    before = _tree(earlier)
    assert run(earlier) == code
    assert _tree(earlier) == before  # the earlier result is back, whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["earlier"]  # nothing set aside is left over


def test_a_rerun_replaces_its_results_whole_and_refuses_a_folder_it_did_not_fill(tmp_path, capsys, monkeypatch):
    """eval --limit 3 after a full eval kept the other samples' maps beside the new summary."""
    from phantom.common.cli import run_main
    from phantom.common.replace_out import RECORD_FILE

    out = tmp_path / "scores"
    assert run_main(_job_parser(_scores), ["job", "--out", str(out), "--samples", "5"]) == 0
    assert run_main(_job_parser(_scores), ["job", "--out", str(out), "--samples", "2"]) == 0
    tree = _tree(out)
    assert {k: v for k, v in tree.items() if k != RECORD_FILE} == {
        "samples/0.txt": "0 of 2",
        "samples/1.txt": "1 of 2",
        "summary.md": "2 samples",
    }
    assert json.loads(tree[RECORD_FILE])["files"] == ["samples/0.txt", "samples/1.txt", "summary.md"]
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    (out / "notes.txt").write_text("added by hand")
    for folder, words in [
        (mine, "holds files that no earlier run of this command wrote there (e.g. notes.txt)"),
        (out, "holds notes.txt, which its earlier run did not write"),
    ]:
        assert run_main(_job_parser(_scores), ["job", "--out", str(folder)]) == 2
        assert f"--out {folder}: {words}" in capsys.readouterr().err
    assert _tree(mine) == {"notes.txt": "keep"} and _tree(out)["summary.md"] == "2 samples"  # nothing moved
    (out / "notes.txt").unlink()
    monkeypatch.chdir(out)  # the working folder is never moved aside
    assert run_main(_job_parser(_scores), ["job", "--out", "."]) == 2
    assert "--out .: is the working folder or one above it" in capsys.readouterr().err
    assert _tree(out)["summary.md"] == "2 samples"


def test_what_a_results_folder_may_not_hold_or_be_is_refused_with_nothing_moved(tmp_path, capsys) -> None:
    """Found by probing the replacement: an empty folder or a link inside, a symlinked --out, an input inside it,
    --out '' (the working folder), and an earlier result left aside by a killed run that the refusal must name."""
    from phantom.common.cli import run_main
    from phantom.common.replace_out import RECORD_FILE

    def rerun(out: str | Path, *extra: str) -> str:
        assert run_main(_job_parser(_scores), ["job", "--out", str(out), *extra]) == 2
        return capsys.readouterr().err

    out = tmp_path / "scores"
    assert run_main(_job_parser(_scores), ["job", "--out", str(out)]) == 0
    before = _tree(out)
    (out / "my_notes").mkdir()
    assert "holds my_notes, which its earlier run did not write" in rerun(out)
    (out / "my_notes").rmdir()
    (out / "link").symlink_to(tmp_path)
    assert "holds link, which its earlier run did not write" in rerun(out)
    (out / "link").unlink()
    (tmp_path / "alias").symlink_to(out)
    assert f"--out {tmp_path / 'alias'}: is a link to {out}" in rerun(tmp_path / "alias")
    assert f"holds {out / 'summary.md'}, an input of this run" in rerun(out, "--input", str(out / "summary.md"))
    assert "--out '': an empty path names the working folder" in rerun("")
    assert _tree(out) == before
    (tmp_path / ".scores.previous-abc123").mkdir()  # what a SIGKILLed rerun leaves, beside its unrecorded --out
    (out / RECORD_FILE).unlink()
    assert f"is in {tmp_path / '.scores.previous-abc123'}" in rerun(out)


def test_an_interrupted_run_into_an_empty_folder_empties_it_again(tmp_path) -> None:
    """It left its partial files, and the folder then refused every rerun."""
    from phantom.common.cli import run_main

    out = tmp_path / "empty"
    out.mkdir()
    assert run_main(_job_parser(_scores, raised=KeyboardInterrupt), ["job", "--out", str(out)]) == 130
    assert out.is_dir() and not any(out.iterdir())
    assert run_main(_job_parser(_scores), ["job", "--out", str(out)]) == 0


def test_sigterm_ends_a_results_command_as_ctrl_c_does(tmp_path) -> None:
    """A job scheduler's stop (SIGTERM) left the earlier result in its hidden aside folder."""
    import os
    import signal

    from phantom.common.cli import run_main

    out = tmp_path / "scores"
    assert run_main(_job_parser(_scores), ["job", "--out", str(out)]) == 0
    before = _tree(out)

    def terminated(args: argparse.Namespace) -> int:
        Path(args.out).mkdir()
        Path(args.out, "summary.md").write_text("half")
        os.kill(os.getpid(), signal.SIGTERM)
        return 0

    assert run_main(_job_parser(terminated), ["job", "--out", str(out)]) == 130
    assert _tree(out) == before and sorted(p.name for p in tmp_path.iterdir()) == ["scores"]
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL  # the handler is the command's only


def test_a_rerun_puts_back_or_removes_what_a_killed_run_left_aside(tmp_path, capsys, caplog) -> None:
    """SIGKILL (or a power cut) ends a run without restore or finish: its hidden aside folder was left for good."""
    import shutil

    from phantom.common.cli import run_main
    from phantom.common.replace_out import RECORD_FILE

    out = tmp_path / "scores"
    assert run_main(_job_parser(_scores), ["job", "--out", str(out), "--samples", "4"]) == 0
    complete = _tree(out)
    # Killed right after setting the earlier result aside: --out is gone, the aside holds the whole result.
    out.rename(tmp_path / ".scores.previous-0a0a0a")
    assert run_main(_job_parser(_scores, raised=KeyboardInterrupt), ["job", "--out", str(out)]) == 130
    assert _tree(out) == complete and sorted(p.name for p in tmp_path.iterdir()) == ["scores"]  # back, and kept
    assert "put back the earlier result that a killed run had set aside" in caplog.text
    # Killed while removing the earlier result after the new one was recorded: a part of the aside is left, its
    # record among it. A folder of a similar name that no run of this command set aside stays: a user's own, and
    # another command's aside.
    partial = tmp_path / ".scores.previous-1b1b1b"
    (partial / "samples").mkdir(parents=True)
    (partial / "samples" / "3.txt").write_text("3 of 4")
    (partial / RECORD_FILE).write_text((out / RECORD_FILE).read_text())
    mine = tmp_path / ".scores.previous-final"
    mine.mkdir()
    other = tmp_path / ".scores.previous-3d3d3d"
    other.mkdir()
    (other / RECORD_FILE).write_text(json.dumps({"command": "tool other", "files": []}))
    assert run_main(_job_parser(_scores), ["job", "--out", str(out), "--samples", "2"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["scores", mine.name, other.name])
    assert _tree(out)["summary.md"] == "2 samples"
    mine.rmdir()
    shutil.rmtree(other)
    # Put back, then refused (an input of the run inside it): the earlier result stays, it is not a new --out.
    before = _tree(out)
    out.rename(tmp_path / ".scores.previous-4e4e4e")
    inside = ["--input", str(out / "summary.md")]
    assert run_main(_job_parser(_scores), ["job", "--out", str(out), *inside]) == 2
    assert _tree(out) == before and sorted(p.name for p in tmp_path.iterdir()) == ["scores"]
    capsys.readouterr()
    # An aside cut short while it was removed (its files no longer all there) is not put back as the result.
    (out / "summary.md").unlink()
    out.rename(tmp_path / ".scores.previous-5f5f5f")
    assert run_main(_job_parser(_scores), ["job", "--out", str(out), "--samples", "1"]) == 0
    assert _tree(out)["summary.md"] == "1 samples" and (tmp_path / ".scores.previous-5f5f5f").is_dir()
    shutil.rmtree(tmp_path / ".scores.previous-5f5f5f")
    # Killed while writing: a half-written --out without a record is not guessed at; the refusal says what to do.
    out.rename(tmp_path / ".scores.previous-2c2c2c")
    out.mkdir()
    (out / "summary.md").write_text("half")
    assert run_main(_job_parser(_scores), ["job", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"is in {tmp_path / '.scores.previous-2c2c2c'} (if {out} is only what that run began, remove it" in err
    assert _tree(out) == {"summary.md": "half"}


def test_an_empty_path_from_the_python_api_is_refused_too(tmp_path, monkeypatch) -> None:
    """``Path('')`` is ``.``: the working folder's ckpt.pt was loaded, its pairs read, a dataset rendered there."""
    from phantom.common.files import EmptyPathError, check_output_path
    from render.dataset.factory import generate
    from sdmnet.config import load_run_config
    from sdmnet.data.pairs import find_pairs
    from sdmnet.evaluation.methods import checkpoint_file
    from sdmnet.nn.checkpoint import read_checkpoint

    monkeypatch.chdir(tmp_path)
    (tmp_path / "ckpt.pt").write_bytes(b"a checkpoint of another run")
    calls = {
        "root": lambda: find_pairs("", "test"),
        "left": lambda: find_pairs(left="", right="r"),
        "preset": lambda: load_run_config(""),
        "--out": lambda: check_output_path(""),
        "checkpoint": lambda: checkpoint_file(""),
        "out": lambda: generate(None, ""),  # refused before the spec is read
    }
    for name, call in calls.items():
        with pytest.raises(EmptyPathError, match=rf"^{name} '': an empty path names the working folder; allowed: "):
            call()
    with pytest.raises(EmptyPathError, match=r"^checkpoint '': an empty path"):
        read_checkpoint("")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt.pt"]


@pytest.mark.parametrize("value", [None, 5, 2.5, b"data", ["data"]])
def test_a_path_of_the_wrong_type_from_the_python_api_is_one_line(tmp_path, monkeypatch, value) -> None:
    """None or a number gave ``Path``'s TypeError from deep inside each call; a bytes path too (every path is text)."""
    from phantom.common.files import PathTypeError, check_output_path, given_path
    from phantom.common.replace_out import replaced
    from render.dataset.factory import generate
    from sdmnet.config import load_run_config

    monkeypatch.chdir(tmp_path)
    calls = {
        "what": lambda: given_path(value, "what", "a folder path"),
        "preset": lambda: load_run_config(value),
        "--out": lambda: check_output_path(value),
        "out": lambda: generate(None, value),  # refused before the spec is read
    }
    for name, call in calls.items():
        with pytest.raises(PathTypeError) as caught:
            call()
        assert str(caught.value).startswith(f"{name} = {value!r}: allowed: ")
        assert str(caught.value).endswith("(a str or os.PathLike)") and "\n" not in str(caught.value)
    refused = pytest.raises(PathTypeError, match=rf"^out = {re.escape(repr(value))}: allowed: a folder path")
    with refused, replaced(value, "sdmnet eval"):
        pass
    assert list(tmp_path.iterdir()) == []
    assert given_path(tmp_path, "what", "a folder") == tmp_path and given_path("a/b", "what", "") == Path("a/b")
