"""``sdmnet bench`` end to end (:mod:`sdmnet.bench.run`): which workers run for each row, the precision policy,
and a real run at a tiny shape."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
import torch

from sdmnet.bench import run as bench
from sdmnet.bench import worker
from sdmnet.bench.steps import NETWORKS
from sdmnet.bench.timing import INFER_ROUNDS_PER_STEP
from sdmnet.cli import main


@pytest.mark.slow
def test_bench_runs_both_networks_at_a_tiny_shape(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """The paper recipe at the cpu scale (it has a perceptual term to time): rows, floors, FLOPs, JSON."""
    out = tmp_path / "bench.json"
    args = ["bench", "--presets", "cpu_paper", "--shape", "32x64", "--steps", "2", "--perceptual", "random"]
    mirrors = ["--mirror", "images", "features"]
    assert main([*args, *mirrors, "--precision", "float32", "--threads", "1", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    lines = printed.splitlines()
    doc = json.loads(out.read_text())
    # a training row per mirroring, one inference row (neither checkpointing nor mirroring changes inference)
    assert [(r["mode"], r["precision"], r["mirror"]) for r in doc["rows"]] == [
        ("train", "float32", "images"),
        ("train", "float32", "features"),
        ("infer", "float32", "-"),
    ]
    assert "train (off, features, heap keep)" in printed and "inference (heap keep)" in printed
    assert "resident memory" in lines[0] and "'system' policy" in lines[0]  # the header: where memory comes from
    bound = doc["rows"][-1]["psmnet"]["seconds"] / doc["rows"][-1]["features"]["seconds"]
    (inference_floor,) = floor_lines(lines, "inference (heap keep)", "2D features of both images")
    assert f"= {bound:.2f}x bounds the inference ratio" in inference_floor
    for row in doc["rows"]:
        assert row["sdmnet_window"] == [8, 44] and row["psmnet_window"] == [0, 48] and row["heap"] == "keep"
        assert row["memory_heap"] == "system" and row["device"] == "cpu" and row["device_name"] == "cpu"
        rounds = 2 * (INFER_ROUNDS_PER_STEP if row["mode"] == "infer" else 1)  # inference steps are short
        for net in ("sdmnet", "psmnet"):
            assert len(row[net]["seconds_all"]) == rounds and row[net]["peak_mb"] >= row[net]["step_mb"] > 0
        paired = [p / s for s, p in zip(row["sdmnet"]["seconds_all"], row["psmnet"]["seconds_all"], strict=True)]
        assert row["speed_ratios"] == pytest.approx(paired)
        assert row["memory_ratio"] == pytest.approx(row["psmnet"]["peak_mb"] / row["sdmnet"]["peak_mb"])
        assert f"{row['speed_ratio']:.2f}x" in printed
    assert doc["table"] in printed
    # FLOPs per step of each network, counted in one more step, and the rate of its median step
    assert doc["cpu_peak"]["cores"] == 1 and f"{doc['cpu_peak']['gflops']:.0f} GFLOP/s" in printed
    assert [line for line in lines if line.startswith("float32 peak of this CPU: 1 core x ")]
    for row in doc["rows"]:
        for net in NETWORKS:
            fig = row[net]
            assert fig["flops"] > 0 and fig["gflops_per_s"] == pytest.approx(fig["flops"] / fig["seconds"] / 1e9)
        (line,) = [
            line for line in lines if line.startswith(f"cpu_paper, float32 {bench.step_label(row)}: SDMNet FLOPs")
        ]
        share = 100 * row["sdmnet"]["gflops_per_s"] / doc["cpu_peak"]["gflops"]
        assert f"SDMNet FLOPs per step {row['sdmnet']['flops'] / 1e9:.1f} G" in line and f"= {share:.0f} % of" in line
    images, features = doc["rows"][0]["sdmnet"]["flops"], doc["rows"][1]["sdmnet"]["flops"]
    assert images > features  # mirroring the images encodes 4 images a step, the features 2
    for row in doc["rows"][:2]:  # the training rows time SDMNet's perceptual term alone in the same rounds
        term, step = row["perceptual_term"]["seconds"], row["sdmnet"]["seconds"]
        assert len(row["perceptual_term"]["seconds_all"]) == 2 and 0 < term < step
        rest = f"{row['psmnet']['seconds'] / (step - term):.2f}x"
        (line,) = floor_lines(lines, f"train (off, {row['mirror']}, heap keep)", "perceptual term alone")
        assert f" {term:.2f} s " in line and f"of its {step:.2f} s step" in line and line.endswith(f"= {rest}")
    assert "perceptual_term" not in doc["rows"][2]
    for row, images in zip(doc["rows"][:2], (4, 2), strict=True):  # the floor: features of the encoded images
        feats, term = row["features_train"]["seconds"], row["perceptual_term"]["seconds"]
        assert len(row["features_train"]["seconds_all"]) == 2 and 0 < feats < row["sdmnet"]["seconds"]
        floor = f"{row['psmnet']['seconds'] / (feats + term):.2f}x"
        (line,) = floor_lines(lines, f"train (off, {row['mirror']}, heap keep)", f"features of its {images} images")
        assert f"perceptual term {feats + term:.2f} s" in line and f"= {floor} bounds the training ratio" in line


def floor_lines(lines: list[str], label: str, part: str) -> list[str]:
    """The printed lines of the cpu preset's float32 row ``label`` that time ``part`` alone."""
    return [line for line in lines if line.startswith(f"cpu_paper, float32 {label}: SDMNet's ") and part in line]


def fake_workers(monkeypatch: pytest.MonkeyPatch) -> list[dict]:
    """Replace the bench's worker processes by rows of fixed figures (1 s per step; 100 and 150 MB above the
    resident set, peaks twice that); returns the jobs of the calls, as dicts, filled as the bench runs."""
    calls: list[dict] = []

    def fake_measure(job: worker.Job) -> dict:
        options = dataclasses.asdict(job)
        calls.append(options)
        row = {key: options[key] for key in ("heap", "mode", "recompute", "mirror")}
        if options["part"] == "time":
            return row | {n: {"seconds": 1.0, "seconds_all": [1.0]} for n in NETWORKS} | {"speed_ratio": 1.0}
        mb = {"sdmnet": 100.0, "psmnet": 150.0}[options["memory_of"]]
        return row | {options["memory_of"]: {"peak_mb": 2 * mb, "step_mb": mb}}

    monkeypatch.setattr(worker, "measure", fake_measure)
    return calls


@pytest.mark.parametrize("device", ["cpu", "cuda:0"])
def test_memory_is_measured_per_network_in_its_own_worker_under_the_system_heap(monkeypatch, device: str) -> None:
    """Under `keep` a step's resident set depends on how the heap fragmented, which differs from one fresh process
    to the next, so memory comes from one more worker per network under `system`, whatever heap the timing ran
    under."""
    calls = fake_workers(monkeypatch)
    rows = bench.run_bench(["cpu"], ["float32"], ["off"], heaps=["keep", "system"], steps=1, device=device)
    assert {c["device"] for c in calls} == {device}  # every worker, timing and memory, on the device asked for
    expected = []
    for heap in ("keep", "system"):
        for mode in ("train", "infer"):
            expected += [(mode, heap, "time", None), (mode, "system", "memory", "sdmnet")]
            expected.append((mode, "system", "memory", "psmnet"))
    assert [(c["mode"], c["heap"], c["part"], c["memory_of"] if c["part"] == "memory" else None) for c in calls] == (
        expected
    )
    assert all(c["preset"] == "cpu" and (c["height"], c["width"]) == bench.preset_shape("cpu") for c in calls)
    assert [row["heap"] for row in rows] == ["keep", "keep", "system", "system"]
    for row in rows:
        assert row["memory_heap"] == ("system" if device == "cpu" else "cuda allocated") and row["sdmnet"] == {
            "seconds": 1.0,
            "seconds_all": [1.0],
            "peak_mb": 200.0,
            "step_mb": 100.0,
        }
        assert row["memory_ratio"] == pytest.approx(1.5) and row["step_memory_ratio"] == pytest.approx(1.5)


def test_memory_figures_say_whose_they_are() -> None:
    assert bench.memory_heap("cuda:0") == "cuda allocated" and bench.memory_heap("cpu") == "system"
    row = bench.merge_memory(
        {"sdmnet": {"seconds": 1.0}},
        {"sdmnet": {"peak_mb": 200.0, "step_mb": 0.0}, "psmnet": {"peak_mb": 300.0, "step_mb": 5.0}},
    )
    assert row["sdmnet"] == {"seconds": 1.0, "peak_mb": 200.0, "step_mb": 0.0} and row["memory_ratio"] == 1.5
    assert row["step_memory_ratio"] == pytest.approx(5.0 / 1e-9)  # a step that held nothing more: no division by 0


@pytest.mark.parametrize("native", [True, False])
def test_bfloat16_is_timed_by_default_only_where_the_device_computes_it(
    monkeypatch, caplog: pytest.LogCaptureFixture, native: bool
) -> None:
    """Emulated bfloat16 times the emulation, slowly, so a bare ``sdmnet bench`` leaves it out there and says so;
    asked for by name it runs, after a warning."""
    import sys

    import sdmnet.cli.bench
    import sdmnet.nn.precision

    why = "a CPU with AMX" if native else "this CPU has neither AMX nor AVX512-BF16"
    monkeypatch.setattr(sdmnet.nn.precision, "native_bfloat16", lambda device: (native, why))
    monkeypatch.setattr(sdmnet.cli.bench, "report", lambda *args: "")  # the fake rows lack the table's fields
    monkeypatch.setattr(sys.stderr, "isatty", lambda: False)
    calls = fake_workers(monkeypatch)
    with caplog.at_level("INFO", logger="veinstereo"):
        assert main(["bench", "--presets", "cpu", "--steps", "1"]) == 0
    expected = ["float32", "bfloat16"] if native else ["float32"]
    assert list(dict.fromkeys(c["precision"] for c in calls)) == expected
    left_out = [r for r in caplog.records if "bfloat16 left out" in r.getMessage()]
    assert len(left_out) == (0 if native else 1)
    for record in left_out:  # why, and the option that times it anyway
        assert record.levelname == "WARNING" and why in record.getMessage()
        assert "--precision float32 bfloat16" in record.getMessage()
    # without a terminal each finished row is a line, in place of the progress bar
    done = [r.getMessage() for r in caplog.records if " done (" in r.getMessage()]
    assert len(done) == 2 * len(expected)
    assert done[0].startswith(f"bench: row 1 of {len(done)} done (cpu, float32 train (")
    assert done[-1].startswith(
        f"bench: row {len(done)} of {len(done)} done (cpu, {expected[-1]} inference (heap keep))"
    )

    caplog.clear()
    assert bench.bench_precisions(["bfloat16", "float32", "bfloat16"], "cpu") == ["bfloat16", "float32"]
    warned = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert len(warned) == (0 if native else 1)
    for message in warned:  # why, that the rows time an emulation, and where the speed figures are
        assert why in message and "time an emulation" in message and "docs/speed.md" in message
    caplog.clear()
    assert bench.bench_precisions(["float32"], "cpu") == ["float32"] and not caplog.records


def test_a_device_without_cuda_is_one_line_before_any_worker(monkeypatch, capsys: pytest.CaptureFixture) -> None:
    def no_worker(job: worker.Job) -> dict:
        raise AssertionError("a worker started")

    monkeypatch.setattr(worker, "measure", no_worker)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert main(["bench", "--presets", "cpu", "--device", "cuda"]) == 2
    (err,) = capsys.readouterr().err.strip().splitlines()  # one line: the option, why, what to use instead
    assert "--device cuda" in err and "CUDA is not available" in err and "--device cpu" in err
    assert main(["bench", "--presets", "cpu", "--device", "tpu"]) == 2
    (err,) = capsys.readouterr().err.strip().splitlines()
    assert "--device tpu" in err and "cpu, cuda, cuda:N" in err


def test_each_preset_is_timed_at_its_own_training_crop() -> None:
    """The bench's default shape is the preset's crop: paper 256x512, cpu 64x256 (bands), cpu_paper 128x256."""
    from sdmnet.bench.run import preset_shape

    for name, shape in {"paper": (256, 512), "cpu": (64, 256), "cpu_paper": (128, 256)}.items():
        assert preset_shape(name) == shape


def test_a_search_wider_than_the_images_is_a_warning(caplog: pytest.LogCaptureFixture) -> None:
    """The paper rig's 160 px and the window [116, 168] over 64 px wide images: warned; the cpu crop: not."""
    from sdmnet.bench.run import check_psmnet_max_disp

    with caplog.at_level("WARNING"):
        check_psmnet_max_disp(0, "paper", (32, 64))
        check_psmnet_max_disp(0, "cpu", None)  # [8, 44] and [0, 48) over the 256 px crop
        check_psmnet_max_disp(0, "paper", None)  # the 512 px crop
    warned = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert len(warned) == 1
    assert "up to 168 px (SDMNet's window [116, 168], PSMNet's [0, 160))" in warned[0]
    assert "the 64 px images (--shape 32x64)" in warned[0]
