"""The words of ``sdmnet bench`` (:mod:`sdmnet.bench.report`) on rows of known figures: the table's cells, each
floor and ratio, the FLOP rates against the CPU's peak, the header's facts, and the JSON."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sdmnet.bench import report as bench_report
from sdmnet.bench.timing import INFER_ROUNDS_PER_STEP


def figures(seconds: list[float], peak_mb: float = 0.0, step_mb: float = 0.0) -> dict:
    """A network's figures as a worker returns them (the median of three rounds is the middle one)."""
    return {"seconds": sorted(seconds)[1], "seconds_all": seconds, "peak_mb": peak_mb, "step_mb": step_mb}


def with_flops(fig: dict, flops: float) -> dict:
    """``fig`` with the FLOPs of one step and the rate of its median step, as a time worker adds them."""
    return fig | {"flops": flops, "gflops_per_s": flops / fig["seconds"] / 1e9}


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


CPUINFO_AVX2 = """processor\t: 0
cpu MHz\t\t: 2800.000
flags\t\t: fpu sse2 avx avx2 fma
processor\t: 1
cpu MHz\t\t: 3000.000
flags\t\t: fpu sse2 avx avx2 fma
"""


def test_the_cpu_peak_is_cores_clock_fma_units_lanes_and_two_flops_per_fma() -> None:
    assert bench_report.cpu_peak_gflops(2, 3.0) == 192.0  # 2 x 3 GHz x 2 FMA x 8 lanes x 2
    assert bench_report.cpu_peak_gflops(2, 3.0, lanes=16) == 384.0  # AVX-512
    assert bench_report.cpu_peak_gflops(4, 2.5, fma_units=1, lanes=16) == 320.0
    peak = bench_report.cpu_peak(2, CPUINFO_AVX2)  # the highest clock of the cores
    assert peak == {
        "cores": 2,
        "ghz": 3.0,
        "clock": "cpu MHz",
        "fma_units": 2,
        "lanes": 8,
        "isa": "AVX2",
        "gflops": 192.0,
    }
    avx512 = bench_report.cpu_peak(2, CPUINFO_AVX2.replace("avx2 fma", "avx2 fma avx512f avx512bw"))
    assert (avx512["lanes"], avx512["isa"], avx512["gflops"]) == (16, "AVX-512", 384.0)
    no_clock = bench_report.cpu_peak(1, "processor\t: 0\nflags\t\t: avx2 avx512vl\n")  # avx512vl is not avx512f
    assert (no_clock["ghz"], no_clock["clock"], no_clock["lanes"], no_clock["gflops"]) == (3.0, "assumed", 8, 96.0)


def test_the_peak_line_shows_its_product() -> None:
    line = bench_report.peak_line(bench_report.cpu_peak(2, CPUINFO_AVX2))
    assert line.startswith(
        "float32 peak of this CPU: 2 cores x 3.00 GHz x 2 FMA x 8 lanes x 2 = 192 GFLOP/s "
        "(AVX2; half that if the two threads share one physical core); FLOPs per step by torch's FlopCounterMode"
    )
    assumed = bench_report.peak_line(bench_report.cpu_peak(4, ""))
    assert "4 cores x 3.00 GHz (assumed: no cpu MHz in /proc/cpuinfo) x 2 FMA x 8 lanes x 2 = 384 GFLOP/s" in assumed
    assert "(AVX2; half that if the 4 threads run two to a physical core)" in assumed
    assert "(AVX2)" in bench_report.peak_line(bench_report.cpu_peak(1, CPUINFO_AVX2))


def test_each_rows_flops_are_its_rate_and_share_of_the_peak() -> None:
    """SDMNet 45.6 GFLOP in its 1 s step: 45.6 GFLOP/s, 23.75 % of 192; PSMNet 19.2 GFLOP in 2 s: 9.6, 5 %."""
    made_up = row("train")
    made_up["sdmnet"] = with_flops(made_up["sdmnet"], 45.6e9)
    made_up["psmnet"] = with_flops(made_up["psmnet"], 19.2e9)
    line = bench_report.flops_line(made_up, bench_report.cpu_peak(2, CPUINFO_AVX2))
    assert line == (
        "cpu, float32 train (off, features, heap keep): SDMNet FLOPs per step 45.6 G, 45.6 GFLOP/s = 24 % of peak; "
        "PSMNet FLOPs per step 19.2 G, 9.6 GFLOP/s = 5 % of peak"
    )
    on_gpu = bench_report.flops_line(made_up, None)  # a GPU's rate is no share of the CPU's peak
    assert on_gpu.endswith("SDMNet FLOPs per step 45.6 G, 45.6 GFLOP/s; PSMNet FLOPs per step 19.2 G, 9.6 GFLOP/s")


def test_the_report_prints_the_header_table_and_floors_and_writes_the_json(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    rows = [
        row(
            "train", encoded_images=4, features_train=figures([0.3, 0.4, 0.5]), perceptual_term=figures([0.5, 0.6, 0.7])
        ),
        row("infer", features=figures([0.4, 0.5, 0.6])),
    ]
    for each, flops in zip(rows, (30e9, 10e9), strict=True):
        each["sdmnet"], each["psmnet"] = with_flops(each["sdmnet"], flops), with_flops(each["psmnet"], 2 * flops)
    peak = bench_report.cpu_peak(7)  # this machine's /proc/cpuinfo, for 7 threads
    out = tmp_path / "bench.json"
    table = bench_report.report(rows, 2, "random", out)
    printed = capsys.readouterr().out.splitlines()
    header = printed[0]
    assert "2 interleaved timed rounds" in header and f"({2 * INFER_ROUNDS_PER_STEP} for inference)" in header
    assert "perceptual=random" in header and "7 threads" in header and "bfloat16" not in header
    assert "resident memory" in header and "'system' policy" in header  # the cpu's peak: the resident set
    assert "\n".join(printed[1 : 1 + len(rows) + 2]) == table
    assert printed[1 + len(rows) + 2] == bench_report.peak_line(peak) and "7 cores x " in bench_report.peak_line(peak)
    floors = printed[1 + len(rows) + 3 :]
    assert floors == [
        bench_report.training_bound_line(rows[0]),
        bench_report.perceptual_term_line(rows[0]),
        bench_report.flops_line(rows[0], peak),
        bench_report.inference_bound_line(rows[1]),
        bench_report.flops_line(rows[1], peak),
    ]
    assert "SDMNet FLOPs per step 30.0 G, 30.0 GFLOP/s" in floors[2] and "PSMNet FLOPs per step 20.0 G" in floors[4]
    assert json.loads(out.read_text()) == {"rows": rows, "table": table, "cpu_peak": peak}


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
