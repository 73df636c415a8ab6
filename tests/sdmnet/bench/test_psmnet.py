"""The PSMNet reference of ``sdmnet bench``: its outputs, its loss against a hand computation, and the bench itself."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest
import torch

from sdmnet.bench import run as bench
from sdmnet.bench.psmnet import PSMNetReference, psmnet_loss, psmnet_regression
from sdmnet.bench.run import INFER_ROUNDS_PER_STEP, interleaved, reference_max_disp
from sdmnet.cli import main
from sdmnet.config import ModelConfig

SMALL = ModelConfig(feature_channels=8, feature_blocks=(1, 1, 1, 1), volume_channels=4)


def test_outputs_are_three_maps_in_training_and_one_in_eval() -> None:
    torch.manual_seed(0)
    net = PSMNetReference(SMALL, max_disp=24)
    left, right = torch.rand(1, 1, 30, 50), torch.rand(1, 1, 30, 50)  # not multiples of 16: padded and cropped
    outs = net.train()(left, right)
    assert len(outs) == 3 and all(o.shape == (1, 1, 30, 50) for o in outs)
    assert all(float(o.detach().min()) >= 0.0 and float(o.detach().max()) <= 23.0 for o in outs)  # mean of 0..D-1
    assert net.eval()(left, right).shape == (1, 1, 30, 50)
    # A score peaked at quarter level 3 of 6 regresses to 4 * 3 + 1.5 = 13.5 px: PSMNet's trilinear upsampling
    # (align_corners=False) puts quarter level k at full-resolution level (k + 0.5) * 4 - 0.5.
    score = torch.full((1, 1, 6, 4, 4), -50.0)
    score[:, :, 3] = 50.0
    assert psmnet_regression(score, (16, 16), 24)[..., 4:12, 4:12].numpy() == pytest.approx(13.5, abs=1e-3)


def official_regression(score: torch.Tensor, out_size: tuple[int, int], max_disp: int) -> torch.Tensor:
    """PSMNet's own code path: one trilinear interpolation to (D, H, W), softmax, ``sum_d d p_d``."""
    up = torch.nn.functional.interpolate(score, size=(max_disp, *out_size), mode="trilinear", align_corners=False)
    prob = torch.softmax(up[:, 0], dim=1)
    return (prob * torch.arange(max_disp, dtype=prob.dtype).view(1, -1, 1, 1)).sum(1, keepdim=True)


@pytest.mark.parametrize("grad", [False, True])
def test_regression_is_psmnets_one_trilinear_interpolation_with_and_without_autograd(grad: bool) -> None:
    # Interpolating the levels first and then rows and columns (banded without autograd) is PSMNet's one
    # trilinear interpolation; checked against its code path in float64, value and gradient, to the float32
    # rounding of the regression (a level or pixel misplaced would be off by a large fraction of a px).
    gen = torch.Generator().manual_seed(3)
    score = (4 * torch.randn(2, 1, 10, 6, 9, generator=gen, dtype=torch.float64)).requires_grad_(grad)
    with torch.set_grad_enabled(grad):
        ours = psmnet_regression(score, (24, 36), 40)
    ref = official_regression(score, (24, 36), 40)
    torch.testing.assert_close(ours.double(), ref, atol=1e-4, rtol=0)
    if grad:
        weights = torch.rand(ref.shape, generator=gen, dtype=torch.float64)
        (g_ours,) = torch.autograd.grad((ours * weights).sum(), score)
        (g_ref,) = torch.autograd.grad((ref * weights).sum(), score)
        torch.testing.assert_close(g_ours, g_ref, atol=1e-4, rtol=0)


def test_loss_is_the_weighted_smooth_l1_of_the_three_outputs_on_labels_below_d() -> None:
    label = torch.tensor([[[[1.0, 5.0, 30.0, float("inf")]]]])
    outs = tuple(torch.tensor([[[row]]]) for row in ([1.5, 5.5, 0.0, 0.0], [3.0, 7.0, 9.0, 9.0], [0.0, 0.0, 0.0, 0.0]))
    # By hand, pixels 1 and 5 (30 >= D = 24 and inf are dropped); smooth-L1 with beta 1: 0.5 e^2 or |e| - 0.5.
    per_output = [
        (0.5 * 0.5**2 + 0.5 * 0.5**2) / 2,  # errors 0.5, 0.5
        ((2.0 - 0.5) + (2.0 - 0.5)) / 2,  # errors 2, 2
        ((1.0 - 0.5) + (5.0 - 0.5)) / 2,  # errors 1, 5
    ]
    expected = 0.5 * per_output[0] + 0.7 * per_output[1] + 1.0 * per_output[2]
    assert float(psmnet_loss(outs, label, 24)) == pytest.approx(expected)


def test_the_loss_trains_every_weight() -> None:
    torch.manual_seed(0)
    net = PSMNetReference(SMALL, max_disp=16).train()
    left, right = torch.rand(1, 1, 32, 48), torch.rand(1, 1, 32, 48)
    psmnet_loss(net(left, right), torch.full((1, 1, 32, 48), 6.0), 16).backward()
    missing = [n for n, p in net.named_parameters() if p.grad is None or not torch.any(p.grad != 0)]
    assert not missing


def test_reference_window_is_the_rigs_search_range() -> None:
    assert reference_max_disp("paper", 168) == 160
    assert reference_max_disp("cpu", 44) == 48
    assert reference_max_disp("", 42) == 44


@pytest.mark.slow
def test_bench_runs_both_networks_at_a_tiny_shape(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "bench.json"
    args = ["bench", "--presets", "cpu", "--shape", "32x64", "--steps", "2", "--perceptual", "random"]
    mirrors = ["--mirror", "images", "features"]
    assert main([*args, *mirrors, "--precision", "float32", "--threads", "1", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    doc = json.loads(out.read_text())
    # a training row per mirroring, one inference row (neither checkpointing nor mirroring changes inference)
    assert [(r["mode"], r["precision"], r["mirror"]) for r in doc["rows"]] == [
        ("train", "float32", "images"),
        ("train", "float32", "features"),
        ("infer", "float32", "-"),
    ]
    assert "train (off, features, heap keep)" in printed and "inference (heap keep)" in printed
    assert "each network in a process of its own under the C heap's 'system' policy" in printed
    bound = doc["rows"][-1]["psmnet"]["seconds"] / doc["rows"][-1]["features"]["seconds"]
    assert f"features s = {bound:.2f}x bounds" in printed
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
    for row in doc["rows"][:2]:  # the training rows time SDMNet's perceptual term alone in the same rounds
        term, step = row["perceptual_term"]["seconds"], row["sdmnet"]["seconds"]
        assert len(row["perceptual_term"]["seconds_all"]) == 2 and 0 < term < step
        rest = f"{row['psmnet']['seconds'] / (step - term):.2f}x"
        assert f"train (off, {row['mirror']}, heap keep): SDMNet's perceptual term alone" in printed
        assert f"forward and backward) {term:.2f} s" in printed and f"(SDMNet s - term s) = {rest}" in printed
    assert "perceptual_term" not in doc["rows"][2]
    for row, images in zip(doc["rows"][:2], (4, 2), strict=True):  # the floor: features of the encoded images
        feats, term = row["features_train"]["seconds"], row["perceptual_term"]["seconds"]
        assert len(row["features_train"]["seconds_all"]) == 2 and 0 < feats < row["sdmnet"]["seconds"]
        floor = f"{row['psmnet']['seconds'] / (feats + term):.2f}x"
        assert f"train (off, {row['mirror']}, heap keep): SDMNet's 2D features of its {images} images alone" in printed
        assert f"with the perceptual term {feats + term:.2f} s; PSMNet s / that = {floor} bounds" in printed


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
    figures = bench.memory_round(step("sdmnet"))
    warm, sampled = seen["sdmnet"][len(before) :]  # a warm-up step, then the sampled one with the thread
    assert sampled == warm + 1 and figures["peak_mb"] >= figures["step_mb"] >= 0


def fake_workers(monkeypatch: pytest.MonkeyPatch) -> list[dict]:
    """Replace the bench's worker processes by rows of fixed figures (1 s per step; 100 and 150 MB above the
    resident set, peaks twice that); returns the list of the calls' options, filled as the bench runs."""
    calls: list[dict] = []

    def fake_measure(**options):
        calls.append(options)
        row = {key: options[key] for key in ("heap", "mode", "recompute", "mirror")}
        if options["part"] == "time":
            return row | {n: {"seconds": 1.0, "seconds_all": [1.0]} for n in bench.NETWORKS} | {"speed_ratio": 1.0}
        mb = {"sdmnet": 100.0, "psmnet": 150.0}[options["memory_of"]]
        return row | {options["memory_of"]: {"peak_mb": 2 * mb, "step_mb": mb}}

    monkeypatch.setattr(bench, "measure", fake_measure)
    return calls


@pytest.mark.parametrize("device", ["cpu", "cuda:0"])
def test_memory_is_measured_per_network_in_its_own_worker_under_the_system_heap(monkeypatch, device: str) -> None:
    """Under `keep` a step's resident set depends on how the heap fragmented (PSMNet's step at the cpu preset
    took 468-1577 MB over fresh processes, 476-501 MB under `system`), so memory comes from one more worker per
    network under `system`, whatever heap the timing ran under."""
    calls = fake_workers(monkeypatch)
    rows = bench.run_bench(["cpu"], ["float32"], ["off"], heaps=["keep", "system"], steps=1, device=device)
    assert {c["device"] for c in calls} == {device}  # every worker, timing and memory, on the device asked for
    expected = []
    for heap in ("keep", "system"):
        for mode in ("train", "infer"):
            expected += [(mode, heap, "time", None), (mode, "system", "memory", "sdmnet")]
            expected.append((mode, "system", "memory", "psmnet"))
    assert [(c["mode"], c["heap"], c["part"], c.get("memory_of")) for c in calls] == expected
    assert [row["heap"] for row in rows] == ["keep", "keep", "system", "system"]
    for row in rows:
        assert row["memory_heap"] == ("system" if device == "cpu" else "cuda allocated") and row["sdmnet"] == {
            "seconds": 1.0,
            "seconds_all": [1.0],
            "peak_mb": 200.0,
            "step_mb": 100.0,
        }
        assert row["memory_ratio"] == pytest.approx(1.5) and row["step_memory_ratio"] == pytest.approx(1.5)


@pytest.mark.parametrize("native", [True, False])
def test_bfloat16_is_timed_by_default_only_where_the_device_computes_it(
    monkeypatch, caplog: pytest.LogCaptureFixture, native: bool
) -> None:
    """Emulated bfloat16 times the emulation, slowly (on an AVX2-only CPU one cpu-preset training row took 18
    minutes), so a bare ``sdmnet bench`` leaves it out there and says so; asked for by name it runs, after a
    warning."""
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
    left_out = [r.getMessage() for r in caplog.records if "bfloat16 left out" in r.getMessage()]
    assert left_out == (
        [] if native else [f"bench: bfloat16 left out: {why} (--precision float32 bfloat16 times it anyway)"]
    )
    # without a terminal each finished row is a line, in place of the progress bar
    done = [r.getMessage() for r in caplog.records if " done (" in r.getMessage()]
    assert len(done) == 2 * len(expected) and done[0].startswith(
        f"bench: row 1 of {len(done)} done (cpu, float32 train ("
    )
    assert done[-1].startswith(
        f"bench: row {len(done)} of {len(done)} done (cpu, {expected[-1]} inference (heap keep))"
    )

    caplog.clear()
    assert bench.bench_precisions(["bfloat16", "float32", "bfloat16"], "cpu") == ["bfloat16", "float32"]
    warned = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    emulation = f"bench: the bfloat16 rows time an emulation: {why}; a bfloat16 step takes several times a float32"
    assert warned == ([] if native else [f"{emulation} one there (README, Speed)"])
    caplog.clear()
    assert bench.bench_precisions(["float32"], "cpu") == ["float32"] and not caplog.records


def test_a_device_without_cuda_is_one_line_before_any_worker(monkeypatch, capsys: pytest.CaptureFixture) -> None:
    def no_worker(**options):
        raise AssertionError("a worker started")

    monkeypatch.setattr(bench, "measure", no_worker)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert main(["bench", "--presets", "cpu", "--device", "cuda"]) == 2
    assert "--device cuda: CUDA is not available on this machine (use --device cpu)" in capsys.readouterr().err
    assert main(["bench", "--presets", "cpu", "--device", "tpu"]) == 2
    assert "--device tpu: allowed: cpu, cuda, cuda:N" in capsys.readouterr().err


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
    out = interleaved({"sdmnet": fake.step, "psmnet": fake.step}, rounds=2, sync=bench.synchronizer("cuda:0"))
    assert fake.calls == ["step", "synchronize cuda:0"] * (2 + 2 * 2)  # warm-ups, then 2 rounds of both
    assert all(s >= 0.05 for n in bench.NETWORKS for s in out[n]["seconds_all"])  # the queued work is counted
    fake.calls.clear()
    figures = bench.memory_round(fake.step, "cuda:0")
    assert fake.calls == ["step", "synchronize cuda:0", "reset", "step", "synchronize cuda:0"]
    assert figures == {"peak_mb": pytest.approx(420.0), "step_mb": pytest.approx(120.0)}
    assert bench.memory_heap("cuda:0") == "cuda allocated" and bench.memory_heap("cpu") == "system"
    row = {"device": "cuda:0", "device_name": "NVIDIA H100"}
    assert "on cuda:0 (NVIDIA H100), TF32 off (float32 is IEEE float32), every timed step synchronised" in (
        bench.memory_wording(row)
    )
    assert "torch.cuda.max_memory_allocated" in bench.memory_wording(row)
    assert "resident memory" in bench.memory_wording({"device": "cpu"})
