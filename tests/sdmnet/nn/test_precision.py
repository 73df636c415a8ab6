"""``precision = "auto"``: bfloat16 exactly where the CPU has bfloat16 units, fixed once per run, kept on resume."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from sdm_synthetic import write_dataset

from phantom.common.config import ConfigError
from sdmnet.cli import main
from sdmnet.config import LossConfig, ModelConfig, RunConfig, TrainConfig
from sdmnet.nn import precision
from sdmnet.nn.checkpoint import CheckpointError, load_checkpoint_config
from sdmnet.nn.model import SDMNet
from sdmnet.training.train import Trainer

TINY = {
    "max_disp": 16,
    "feature_channels": 8,
    "feature_blocks": (1, 1, 1, 1),
    "aggregation": "basic",
    "basic_blocks": 1,
    "volume_channels": 4,
}


def tiny_run(precision_value: str, iterations: int = 2) -> RunConfig:
    train = TrainConfig(iterations=iterations, crop_height=32, crop_width=64, log_every=1, curve_every=2)
    return RunConfig(
        model=ModelConfig(precision=precision_value, **TINY), loss=LossConfig(perceptual="off"), train=train
    )


@pytest.fixture
def units(monkeypatch):
    """Pretend this CPU has the given bfloat16 units (``()``: none)."""

    def set_units(found: tuple[str, ...]) -> None:
        monkeypatch.setattr(precision, "cpu_bfloat16_units", lambda: found)

    return set_units


def test_cpu_units_agree_with_the_kernels_cpu_flags() -> None:
    """PyTorch's capability query and the kernel's /proc/cpuinfo name the same units on this machine."""
    flags = precision._cpuinfo_flags()
    if not flags:
        pytest.skip("no /proc/cpuinfo")
    found = precision.cpu_bfloat16_units()
    assert ("AVX512-BF16" in found) == ("avx512_bf16" in flags)
    assert ("AMX" in found) == ("amx_tile" in flags)
    native, why = precision.native_bfloat16("cpu")
    assert native == bool(found) and why.startswith("this CPU has")


def test_without_torchs_query_the_flags_of_cpuinfo_decide(tmp_path: Path, monkeypatch) -> None:
    cpuinfo = tmp_path / "cpuinfo"
    monkeypatch.setattr(precision, "CPUINFO", cpuinfo)
    monkeypatch.delattr(torch.cpu, "_is_amx_tile_supported", raising=False)
    precision.cpu_bfloat16_units.cache_clear()
    try:
        assert precision.cpu_bfloat16_units() == ()  # no file: no flags
        precision.cpu_bfloat16_units.cache_clear()
        cpuinfo.write_text("processor\t: 0\nflags\t\t: fpu avx2 avx512f avx512_bf16 amx_bf16 amx_tile\n\n")
        assert precision.cpu_bfloat16_units() == ("AMX", "AVX512-BF16")
        precision.cpu_bfloat16_units.cache_clear()
        cpuinfo.write_text("processor\t: 0\nflags\t\t: fpu avx2 avx512f avx512_vnni\n")  # Ice Lake: AVX-512 only
        assert precision.cpu_bfloat16_units() == ()
    finally:
        precision.cpu_bfloat16_units.cache_clear()


def test_auto_is_bfloat16_only_with_bfloat16_units(units) -> None:
    units(("AMX",))
    assert precision.resolve_precision("auto", "cpu") == "bfloat16"
    units(())
    assert precision.resolve_precision("auto", "cpu") == "float32"
    for fixed in ("float32", "bfloat16"):  # an explicit value is never overruled
        assert precision.resolve_precision(fixed, "cpu") == fixed
    with pytest.raises(ValueError, match="allowed float32, bfloat16, auto"):
        precision.resolve_precision("float16", "cpu")
    with pytest.raises(ConfigError, match="precision"):
        ModelConfig(precision="float16")


@pytest.mark.parametrize("found, expected", [(("AMX",), "bfloat16"), ((), "float32")])
def test_an_auto_model_computes_what_the_resolved_one_does(units, found, expected) -> None:
    units(found)
    torch.manual_seed(0)
    auto = SDMNet(ModelConfig(precision="auto", **TINY)).eval()
    fixed = SDMNet(ModelConfig(precision=expected, **TINY)).eval()
    other = SDMNet(ModelConfig(precision="float32" if expected == "bfloat16" else "bfloat16", **TINY)).eval()
    fixed.load_state_dict(auto.state_dict())
    other.load_state_dict(auto.state_dict())
    gen = torch.Generator().manual_seed(1)
    left, right = torch.rand(1, 1, 32, 64, generator=gen), torch.rand(1, 1, 32, 64, generator=gen)
    with torch.no_grad():
        got, want, not_it = auto(left, right), fixed(left, right), other(left, right)
    assert torch.equal(got, want)
    assert not torch.equal(got, not_it)  # the two precisions do differ, so the check above can fail


def test_training_stores_the_precision_it_used_and_a_resume_keeps_it(tmp_path: Path, units) -> None:
    data = write_dataset(tmp_path / "data", n=2, height=32, width=64)
    units(())
    Trainer(tiny_run("auto"), data, tmp_path / "plain", progress=False).train()
    assert load_checkpoint_config(tmp_path / "plain" / "ckpt.pt").model.precision == "float32"
    note = json.loads((tmp_path / "plain" / "config.json").read_text())["precision"]
    assert note["requested"] == "auto" and note["used"] == "float32" and "neither AMX nor AVX512-BF16" in note["why"]

    units(("AVX512-BF16",))
    run = tmp_path / "bf16"
    first = Trainer(tiny_run("auto"), data, run, progress=False)
    first.train()
    assert first.config.model.precision == "bfloat16"
    assert load_checkpoint_config(run / "ckpt.pt").model.precision == "bfloat16"

    units(())  # the run moves to a machine without bfloat16 units: it goes on in bfloat16, as it began
    resumed = Trainer(tiny_run("auto", iterations=3), data, run, resume=True, progress=False)
    assert resumed.config.model.precision == "bfloat16" and resumed.iteration == 2
    resumed.train()
    assert resumed.iteration == 3
    assert json.loads((run / "config.json").read_text())["precision"]["used"] == "bfloat16"
    with pytest.raises(CheckpointError, match="precision"):  # an explicit other precision is refused, as before
        Trainer(tiny_run("float32", iterations=4), data, run, resume=True, progress=False)


def test_cli_precision_overrides_the_preset(tmp_path: Path, units) -> None:
    data = write_dataset(tmp_path / "data", n=2, height=32, width=64)
    preset = tmp_path / "tiny.toml"
    model = {**TINY, "feature_blocks": list(TINY["feature_blocks"]), "precision": "bfloat16"}
    lines = ["[model]", *(f"{key} = {json.dumps(value)}" for key, value in model.items())]
    lines += ["[loss]", 'perceptual = "off"', "[train]", "iterations = 1", "crop_height = 32", "crop_width = 64"]
    preset.write_text("\n".join(lines) + "\n")
    units(())
    run = tmp_path / "run"
    assert main(["train", "--data", str(data), "--preset", str(preset), "--out", str(run), "--precision", "auto"]) == 0
    note = json.loads((run / "config.json").read_text())["precision"]
    assert note == {"requested": "auto", "used": "float32", "why": note["why"]}
    assert main(["train", "--data", str(data), "--preset", str(preset), "--out", str(tmp_path / "b")]) == 0
    assert json.loads((tmp_path / "b" / "config.json").read_text())["precision"]["used"] == "bfloat16"


@pytest.fixture
def tf32_allowed():
    """PyTorch's defaults on a GPU with TF32: cuDNN's float32 convolutions may use it (matrix products too, here).

    Both are process-wide flags (torch.backends.cuda.matmul's has no attribute monkeypatch could restore), so the
    fixture puts back what it found.
    """
    before = torch.backends.cudnn.allow_tf32, torch.backends.cuda.matmul.allow_tf32
    torch.backends.cudnn.allow_tf32 = torch.backends.cuda.matmul.allow_tf32 = True
    yield
    torch.backends.cudnn.allow_tf32, torch.backends.cuda.matmul.allow_tf32 = before


def test_float32_on_cuda_is_ieee_float32_and_the_cpu_is_left_alone(tf32_allowed) -> None:
    assert precision.exact_float32("cpu") is False
    assert torch.backends.cudnn.allow_tf32 and torch.backends.cuda.matmul.allow_tf32  # nothing to change there
    assert precision.exact_float32(torch.device("cuda", 0)) is True
    assert not torch.backends.cudnn.allow_tf32 and not torch.backends.cuda.matmul.allow_tf32
    assert precision.exact_float32("cuda") is False  # already off: nothing changed


def test_training_inference_and_the_bench_each_set_float32_for_their_device(
    tmp_path: Path, monkeypatch, tf32_allowed
) -> None:
    import sdmnet.evaluation.inference
    import sdmnet.training.distributed
    from sdmnet.bench.steps import build_steps
    from sdmnet.evaluation.inference import load_predictor

    seen: list[tuple[str, torch.device]] = []
    for module, name in (
        (sdmnet.training.distributed, "train"),
        (sdmnet.evaluation.inference, "inference"),
        (precision, "bench"),
    ):
        monkeypatch.setattr(module, "exact_float32", lambda dev, name=name: seen.append((name, torch.device(dev))))
    data = write_dataset(tmp_path / "data", n=2, height=32, width=64)
    Trainer(tiny_run("float32", iterations=1), data, tmp_path / "run", progress=False).train()
    load_predictor(tmp_path / "run" / "ckpt.pt", device="cpu")
    build_steps("cpu", "infer", "float32", (32, 64), "off", "preset", 0, device="cpu")
    assert seen == [("train", torch.device("cpu")), ("inference", torch.device("cpu")), ("bench", torch.device("cpu"))]
