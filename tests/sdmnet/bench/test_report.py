"""The words of ``sdmnet bench`` (:mod:`sdmnet.bench.report`) on rows of known figures: the table's cells, each
floor and ratio, the header's facts, and the JSON."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sdmnet.bench import report as bench_report
from sdmnet.bench.timing import INFER_ROUNDS_PER_STEP


def figures(seconds: list[float], peak_mb: float = 0.0, step_mb: float = 0.0) -> dict:
    """A network's figures as a worker returns them (the median of three rounds is the middle one)."""
    return {"seconds": sorted(seconds)[1], "seconds_all": seconds, "peak_mb": peak_mb, "step_mb": step_mb}


def row(mode: str, **extra) -> dict:
    """A row of the cpu preset: SDMNet 1 s per step (0.8-1.2), PSMNet 2 s (1.6-2.4), 200 and 300 MB peaks."""
    base = {
        "preset": "cpu",
        "mode": mode,
        "precision": "float32",
        "shape": [1, 1, 128, 256],
        "sdmnet_window": [8, 44],
        "psmnet_window": [0, 48],
        "recompute": "off" if mode == "train" else "-",
        "mirror": "features" if mode == "train" else "-",
        "heap": "keep",
        "threads": 7,
        "device": "cpu",
        "sdmnet": figures([0.8, 1.0, 1.2], 200.0, 100.0),
        "psmnet": figures([1.6, 2.0, 2.4], 300.0, 150.0),
        "speed_ratio": 2.0,
        "speed_ratios": [1.5, 2.0, 2.5],
        "memory_ratio": 1.5,
        "step_memory_ratio": 1.5,
    }
    return base | extra


def test_a_row_is_labelled_by_what_it_timed() -> None:
    assert bench_report.step_label(row("train")) == "train (off, features, heap keep)"
    assert bench_report.step_label(row("infer", heap="system")) == "inference (heap system)"


def test_the_table_has_one_line_per_row_with_its_figures() -> None:
    lines = bench_report.format_table([row("train"), row("infer")]).splitlines()
    assert len(lines) == 2 + 2 and lines[1].count("|---") == 8  # header, rule, a line per row
    cells = [cell.strip() for cell in lines[2].strip("|").split("|")]
    assert cells == [
        "cpu, 128x256",
        "float32",
        "train (off, features, heap keep)",
        "[8, 44] 1.00 (0.80-1.20)",  # SDMNet's window is closed, PSMNet's [0, D) open
        "[0, 48) 2.00 (1.60-2.40)",
        "2.00x (1.50-2.50)",
        "200 / 300 (100 / 150)",
        "1.50x (1.50x)",
    ]
    assert "inference (heap keep)" in lines[3]


def test_each_floor_is_psmnets_step_over_the_part_timed_alone() -> None:
    infer = row("infer", features=figures([0.4, 0.5, 0.6]))
    line = bench_report.inference_bound_line(infer)
    assert "0.50 s (0.40-0.60)" in line and "= 4.00x" in line  # 2 s / 0.5 s
    train = row(
        "train", encoded_images=4, features_train=figures([0.3, 0.4, 0.5]), perceptual_term=figures([0.5, 0.6, 0.7])
    )
    line = bench_report.training_bound_line(train)
    assert "of its 4 images" in line and "0.40 s (0.30-0.50)" in line
    assert "perceptual term 1.00 s" in line and "= 2.00x" in line  # 2 s / (0.4 s + 0.6 s)
    alone = bench_report.training_bound_line(row("train", encoded_images=2, features_train=figures([0.3, 0.4, 0.5])))
    assert "perceptual term" not in alone and "= 5.00x" in alone  # 2 s / 0.4 s
    line = bench_report.perceptual_term_line(train)
    assert "0.60 s (0.50-0.70) of its 1.00 s step" in line and line.endswith("= 5.00x")  # 2 s / (1 s - 0.6 s)
    whole = bench_report.perceptual_term_line(row("train", perceptual_term=figures([1.0, 1.1, 1.2])))
    assert whole.endswith("the term took the whole step)")


def test_the_report_prints_the_header_table_and_floors_and_writes_the_json(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    rows = [
        row(
            "train", encoded_images=4, features_train=figures([0.3, 0.4, 0.5]), perceptual_term=figures([0.5, 0.6, 0.7])
        ),
        row("infer", features=figures([0.4, 0.5, 0.6])),
    ]
    out = tmp_path / "bench.json"
    table = bench_report.report(rows, 2, "random", out)
    printed = capsys.readouterr().out.splitlines()
    header = printed[0]
    assert "2 interleaved timed rounds" in header and f"({2 * INFER_ROUNDS_PER_STEP} for inference)" in header
    assert "perceptual=random" in header and "7 threads" in header and "bfloat16" not in header
    assert "resident memory" in header and "'system' policy" in header  # the cpu's peak: the resident set
    assert "\n".join(printed[1 : 1 + len(rows) + 2]) == table
    floors = printed[1 + len(rows) + 2 :]
    assert floors == [
        bench_report.training_bound_line(rows[0]),
        bench_report.perceptual_term_line(rows[0]),
        bench_report.inference_bound_line(rows[1]),
    ]
    assert json.loads(out.read_text()) == {"rows": rows, "table": table}


def test_the_header_says_where_the_memory_figures_come_from() -> None:
    cuda = bench_report.memory_wording({"device": "cuda:0", "device_name": "NVIDIA H100"})
    assert "cuda:0 (NVIDIA H100)" in cuda and "TF32 off" in cuda and "synchronised" in cuda
    assert "torch.cuda.max_memory_allocated" in cuda and "resident" not in cuda
    cpu = bench_report.memory_wording({"device": "cpu"})
    assert "resident memory" in cpu and "'system' policy" in cpu and "cuda" not in cpu


@pytest.mark.parametrize("native", [True, False])
def test_a_bfloat16_row_says_whether_the_device_computes_it(monkeypatch, native: bool) -> None:
    import sdmnet.nn.precision

    monkeypatch.setattr(sdmnet.nn.precision, "native_bfloat16", lambda device: (native, "the reason"))
    assert bench_report.bfloat16_note([row("train")]) == ""
    note = bench_report.bfloat16_note([row("train"), row("train", precision="bfloat16")])
    assert note == f"; bfloat16 {'native' if native else 'emulated'} (the reason)"
