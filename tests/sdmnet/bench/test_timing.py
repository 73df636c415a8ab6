"""How ``sdmnet bench`` times and measures (:mod:`sdmnet.bench.timing`): interleaved rounds without the memory
sampler, steps timed to the GPU's end, memory from the allocator on CUDA."""

from __future__ import annotations

import threading
import time

import pytest
import torch

from sdmnet.bench import timing
from sdmnet.bench.steps import NETWORKS
from sdmnet.bench.timing import INFER_ROUNDS_PER_STEP, interleaved, memory_round, synchronizer, timed_rounds


def test_rounds_alternate_and_the_ratio_is_taken_within_each_round(monkeypatch) -> None:
    """On a clock that only the steps move, SDMNet takes 1, 3 and 1 s, PSMNet 2 s every round: the ratios are
    2, 2/3 and 2, their median is reported, and the order flips from round to round."""
    clock, order = [0.0], []
    durations = {"sdmnet": iter([9.0, 1.0, 3.0, 1.0]), "psmnet": iter([9.0, 2.0, 2.0, 2.0])}  # warm-up first

    def step(name: str):
        def run() -> None:
            order.append(name)
            clock[0] += next(durations[name])

        return run

    monkeypatch.setattr(timing.time, "perf_counter", lambda: clock[0])
    out = interleaved({name: step(name) for name in NETWORKS}, rounds=3)
    warm_up, rounds = order[:2], order[2:]
    assert warm_up == ["sdmnet", "psmnet"] and rounds == ["sdmnet", "psmnet", "psmnet", "sdmnet", "sdmnet", "psmnet"]
    assert out["sdmnet"]["seconds_all"] == [1.0, 3.0, 1.0] and out["sdmnet"]["seconds"] == 1.0  # warm-up untimed
    assert out["speed_ratios"] == pytest.approx([2.0, 2 / 3, 2.0]) and out["speed_ratio"] == pytest.approx(2.0)


def test_inference_rows_run_more_rounds_than_training_rows() -> None:
    assert timed_rounds(3, "train") == 3
    assert timed_rounds(3, "infer") == 3 * INFER_ROUNDS_PER_STEP > 3


def test_timed_rounds_run_without_the_memory_sampler() -> None:
    """The sampler's thread competes for the cores, so only the memory round, in a worker of its own, has it."""
    seen: dict[str, list[int]] = {"sdmnet": [], "psmnet": []}

    def step(name: str):
        def run() -> None:
            seen[name].append(threading.active_count())
            bytearray(8 << 20)  # something to sample

        return run

    out = interleaved({name: step(name) for name in seen}, rounds=3)
    for name, counts in seen.items():
        assert len(counts) == 1 + 3 and len(set(counts)) == 1  # warm-up and timed rounds, no sampler
        assert len(out[name]["seconds_all"]) == 3 and "peak_mb" not in out[name]
    assert "memory_ratio" not in out
    before = list(seen["sdmnet"])
    figures = memory_round(step("sdmnet"))
    warm, sampled = seen["sdmnet"][len(before) :]  # a warm-up step, then the sampled one with the thread
    assert sampled == warm + 1 and figures["peak_mb"] >= figures["step_mb"] >= 0


class FakeCuda:
    """torch.cuda's clock and allocator statistics for a machine without a GPU: a step "queues" work that only
    :meth:`synchronize` finishes, and allocates ``step_mb`` on top of ``held_mb``."""

    def __init__(self, held_mb: float, step_mb: float) -> None:
        self.held, self.step_mb, self.peak, self.queued = held_mb * 2**20, step_mb * 2**20, 0.0, 0.0
        self.calls: list[str] = []

    def step(self) -> None:
        self.calls.append("step")
        self.peak = max(self.peak, self.held + self.step_mb)
        self.queued += 0.05  # seconds of GPU work the call returns before

    def synchronize(self, device) -> None:
        self.calls.append(f"synchronize {device}")
        time.sleep(self.queued)
        self.queued = 0.0

    def memory_allocated(self, device) -> float:
        return self.held

    def reset_peak_memory_stats(self, device) -> None:
        self.calls.append("reset")
        self.peak = self.held

    def max_memory_allocated(self, device) -> float:
        return self.peak


def test_on_cuda_steps_are_timed_to_the_gpus_end_and_memory_is_the_allocators(monkeypatch) -> None:
    """A CUDA call returns before its work is done: untimed, a step would look as fast as launching it. And the
    resident set of the process says nothing of the GPU's memory: the allocator's peak over the step does."""
    fake = FakeCuda(held_mb=300.0, step_mb=120.0)
    for name in ("synchronize", "memory_allocated", "reset_peak_memory_stats", "max_memory_allocated"):
        monkeypatch.setattr(torch.cuda, name, getattr(fake, name))
    out = interleaved({"sdmnet": fake.step, "psmnet": fake.step}, rounds=2, sync=synchronizer("cuda:0"))
    assert fake.calls == ["step", "synchronize cuda:0"] * (2 + 2 * 2)  # warm-ups, then 2 rounds of both
    assert all(s >= 0.05 for n in NETWORKS for s in out[n]["seconds_all"])  # the queued work is counted
    fake.calls.clear()
    figures = memory_round(fake.step, "cuda:0")
    assert fake.calls == ["step", "synchronize cuda:0", "reset", "step", "synchronize cuda:0"]
    assert figures == {"peak_mb": pytest.approx(420.0), "step_mb": pytest.approx(120.0)}
