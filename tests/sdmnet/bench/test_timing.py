"""How ``sdmnet bench`` times and measures (:mod:`sdmnet.bench.timing`): interleaved rounds without the memory
sampler, steps timed to the GPU's end, memory from the allocator on CUDA, FLOPs per step by hand count."""

from __future__ import annotations

import threading
import time

import pytest
import torch

from sdmnet.bench import timing
from sdmnet.bench.steps import NETWORKS
from sdmnet.bench.timing import (
    INFER_ROUNDS_PER_STEP,
    add_flops,
    count_flops,
    interleaved,
    memory_round,
    synchronizer,
    timed_rounds,
)
from sdmnet.nn import kernels

# One Conv2d 1 -> 4, 3x3, padding 1, on a 1x1x8x8 image: each of the 4 x 64 outputs is 9 multiply-adds (the
# counter counts the padded taps too), 2 FLOPs each.
CONV_FLOPS = 2 * 4 * 9 * 64  # 4608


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


def tiny_conv() -> tuple[torch.nn.Conv2d, torch.Tensor]:
    torch.manual_seed(0)
    return torch.nn.Conv2d(1, 4, 3, padding=1), torch.rand(1, 1, 8, 8)


def test_the_flops_of_a_convolution_are_the_hand_count() -> None:
    """Forward: 4608. Backward: the weights' gradient sums, for each of the 4 x 9 weights, its tap over the 64
    outputs (36 x 64 multiply-adds = 4608 FLOPs); the image's gradient spreads each of the 4 x 64 output gradients
    over its 9 taps (another 4608). The bias's sums and the optimiser's update are elementwise: not counted."""
    conv, image = tiny_conv()
    assert CONV_FLOPS == 4608 and count_flops(lambda: conv(image)) == CONV_FLOPS
    opt = torch.optim.Adam(conv.parameters(), lr=1e-3)

    def train_step(x: torch.Tensor) -> None:
        opt.zero_grad(set_to_none=True)
        conv(x).square().mean().backward()
        opt.step()

    assert count_flops(lambda: train_step(image)) == 2 * CONV_FLOPS  # forward and the weights' gradient
    assert count_flops(lambda: train_step(image.clone().requires_grad_())) == 3 * CONV_FLOPS  # and the image's
    with torch.inference_mode():
        assert count_flops(lambda: conv(image)) == CONV_FLOPS


@pytest.mark.skipif(not kernels.ONEDNN_POINTWISE, reason="this build has no oneDNN pointwise convolution")
def test_the_onednn_convolutions_the_kernels_call_count_as_convolutions() -> None:
    """PyTorch's counter has no formula for the oneDNN ops :mod:`sdmnet.nn.kernels` calls directly: they would
    count 0 FLOPs without the bench's own."""
    conv, image = tiny_conv()
    with torch.no_grad():
        assert count_flops(lambda: kernels.fused_conv(conv, image, relu=True)) == CONV_FLOPS
        assert count_flops(lambda: kernels.fused_conv(conv, image, torch.rand(1, 4, 8, 8), relu=True)) == CONV_FLOPS
    conv3d, volume = kernels.Conv3d(1, 4, 3, padding=1), torch.rand(1, 1, 4, 8, 8)
    assert count_flops(lambda: conv3d(volume)) == 2 * 4 * 27 * (4 * 64)  # mkldnn_convolution: 27 taps per output
    up, low = kernels.ConvTranspose3d(4, 2, 3, stride=2, padding=1, output_padding=1), torch.rand(1, 4, 2, 4, 4)
    with torch.no_grad():  # transposed: each of the 4 x 32 inputs goes to 2 x 27 outputs
        assert count_flops(lambda: up(low)) == 2 * (4 * 32) * (2 * 27)


def test_each_network_gets_its_flops_per_step_and_its_rate_over_the_median_step() -> None:
    conv, image = tiny_conv()
    calls: list[str] = []

    def step(name: str, convs: int):
        def run() -> None:
            calls.append(name)
            for _ in range(convs):
                conv(image)

        return run

    figures = {"sdmnet": {"seconds": 2e-6}, "psmnet": {"seconds": 4e-6}, "speed_ratio": 2.0}
    out = add_flops(figures, {"sdmnet": step("sdmnet", 1), "psmnet": step("psmnet", 3), "features": step("f", 1)})
    assert calls == ["sdmnet", "psmnet"]  # one step of each network, nothing else
    assert out["sdmnet"] == {"seconds": 2e-6, "flops": 4608.0, "gflops_per_s": pytest.approx(4608 / 2e-6 / 1e9)}
    assert out["psmnet"]["flops"] == 3 * 4608 and out["psmnet"]["gflops_per_s"] == pytest.approx(3.456)
