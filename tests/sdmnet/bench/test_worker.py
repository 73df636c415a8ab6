"""The worker process of ``sdmnet bench`` (:mod:`sdmnet.bench.worker`): its one JSON job, the clear error of a bad
one, and what it measures for each part of a row."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import pytest
import torch

from sdmnet.bench import steps as bench_steps
from sdmnet.bench import worker
from sdmnet.bench.timing import INFER_ROUNDS_PER_STEP
from sdmnet.bench.worker import Job, parse_job

JOB = Job(preset="cpu", mode="infer", precision="float32", height=32, width=64)


def test_a_job_goes_through_its_json_unchanged() -> None:
    job = dataclasses.replace(JOB, mode="train", steps=2, heap="system", part="memory", memory_of="psmnet")
    assert parse_job(job.to_json()) == job
    assert json.loads(job.to_json())["memory_of"] == "psmnet"
    # the fields left out take the defaults of the command line
    small = parse_job('{"preset": "cpu", "mode": "infer", "precision": "float32", "height": 32, "width": 64}')
    assert small == JOB and (small.steps, small.heap, small.part, small.device) == (3, "keep", "time", "cpu")


@pytest.mark.parametrize(
    ("text", "named"),
    [
        ("{preset: cpu", "not JSON"),
        ('["cpu", "infer"]', "not list"),
        ('{"preset": "cpu"}', "missing field(s) mode, precision, height, width"),
        (json.dumps({**json.loads(JOB.to_json()), "stpes": 3}), "unknown key 'stpes'"),
        (
            json.dumps({**json.loads(JOB.to_json()), "mode": "eval"}),
            "key 'mode' = 'eval' is out of range; allowed: one of 'train', 'infer'",
        ),
        (
            json.dumps({**json.loads(JOB.to_json()), "memory_of": "gcnet"}),
            "key 'memory_of' = 'gcnet' is out of range; allowed: one of 'sdmnet', 'psmnet'",
        ),
        (json.dumps({**json.loads(JOB.to_json()), "height": "32"}), "key 'height' = '32' must be an integer"),
        (json.dumps({**json.loads(JOB.to_json()), "steps": True}), "key 'steps' = True must be an integer"),
        (json.dumps({**json.loads(JOB.to_json()), "steps": 0}), "key 'steps' = 0 is out of range; allowed: >= 1"),
        (json.dumps({**json.loads(JOB.to_json()), "preset": 3}), "key 'preset' = 3 must be a string"),
    ],
)
def test_a_bad_job_names_what_is_wrong(text: str, named: str) -> None:
    with pytest.raises(ValueError) as err:
        parse_job(text)
    assert named in str(err.value)


def test_the_worker_command_is_one_line_and_a_failure_on_a_bad_job(capsys: pytest.CaptureFixture) -> None:
    assert worker.main(['{"preset": "cpu"}']) == 1
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.strip().splitlines() == [
        "bench job: missing field(s) mode, precision, height, width"
    ]
    assert worker.main([]) == 1 and "got 0 arguments" in capsys.readouterr().err
    assert worker.main([JOB.to_json(), "--steps"]) == 1 and "got 2 arguments" in capsys.readouterr().err


def test_a_failed_worker_is_one_error_with_its_last_line() -> None:
    class Unparsable(Job):
        def to_json(self) -> str:
            return '{"preset": "cpu", "mode": "infer"}'

    with pytest.raises(RuntimeError) as err:
        worker.measure(Unparsable(**dataclasses.asdict(JOB)))
    assert "cpu/infer" in str(err.value) and str(err.value).endswith("missing field(s) precision, height, width")
    # the module itself is the entry: no argument parser
    done = subprocess.run([sys.executable, "-m", "sdmnet.bench.worker", "--help"], capture_output=True, text=True)
    assert done.returncode == 1 and "not JSON" in done.stderr and done.stdout == ""


def fake_steps(calls: list[str]):
    """:func:`sdmnet.bench.steps.build_steps` with steps that record their calls and run one Conv2d 1 -> 4, 3x3
    on a 1x1x8x8 image (4608 FLOPs) for SDMNet, two for PSMNet."""
    conv, image = torch.nn.Conv2d(1, 4, 3, padding=1), torch.rand(1, 1, 8, 8)

    def build(preset, mode, precision, shape, perceptual, recompute, psmnet_max_disp, mirror, device):
        def step(name: str):
            def run() -> None:
                calls.append(name)
                for _ in range(1 if name == "sdmnet" else 2):
                    conv(image)

            return run

        info = {"preset": preset, "mode": mode, "shape": [1, 1, *shape], "mirror": mirror, "device": device}
        return {"sdmnet": step("sdmnet"), "psmnet": step("psmnet")}, info

    return build


def test_a_time_job_times_both_networks_interleaved_and_a_memory_job_one(monkeypatch) -> None:
    calls: list[str] = []
    monkeypatch.setattr(bench_steps, "build_steps", fake_steps(calls))
    job = dataclasses.replace(JOB, steps=2, heap="system", mirror="images")
    row = worker.run_job(job)
    rounds = 2 * INFER_ROUNDS_PER_STEP  # an inference row
    # a warm-up, the timed rounds, then one more step of each whose FLOPs are counted
    assert len(calls) == 2 * (1 + rounds + 1) and calls[-2:] == ["sdmnet", "psmnet"]
    assert len(row["sdmnet"]["seconds_all"]) == rounds
    assert row["heap"] == "system" and row["shape"] == [1, 1, 32, 64] and row["mirror"] == "images"
    assert len(row["speed_ratios"]) == rounds and "peak_mb" not in row["sdmnet"]
    for name, flops in (("sdmnet", 4608.0), ("psmnet", 2 * 4608.0)):
        fig = row[name]
        assert fig["flops"] == flops and fig["gflops_per_s"] == pytest.approx(flops / fig["seconds"] / 1e9)

    calls.clear()
    row = worker.run_job(dataclasses.replace(job, mode="train", part="memory", memory_of="psmnet"))
    assert calls == ["psmnet", "psmnet"]  # a warm-up, then the sampled step; SDMNet not run at all, no FLOPs
    assert "sdmnet" not in row and row["psmnet"]["peak_mb"] >= row["psmnet"]["step_mb"]
    assert "flops" not in row["psmnet"]
