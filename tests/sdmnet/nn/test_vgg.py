"""VGG16 loading: torchvision key layout, the search order of the weights file, one-line errors."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from sdmnet.nn.vgg import (
    VGG16_FILE,
    VGGWeightsError,
    build_perceptual_network,
    find_vgg_weights,
    load_vgg16,
    random_vgg16,
)

CONV_INDICES = (0, 2, 5, 7, 10, 12, 14, 17, 19, 21, 24, 26, 28)
POOL_AFTER = {2, 7, 14, 21}


def write_narrow_checkpoint(path: Path, width_div: int = 16) -> dict[str, torch.Tensor]:
    """A torchvision-layout VGG16 state dict with every width divided by ``width_div`` (and classifier keys)."""
    widths = [64, 64, 128, 128, 256, 256, 256, 512, 512, 512, 512, 512, 512]
    gen = torch.Generator().manual_seed(0)
    state, in_ch = {}, 3
    for idx, width in zip(CONV_INDICES, widths, strict=True):
        out_ch = width // width_div
        state[f"features.{idx}.weight"] = torch.randn(out_ch, in_ch, 3, 3, generator=gen) * 0.2
        state[f"features.{idx}.bias"] = torch.randn(out_ch, generator=gen) * 0.1
        in_ch = out_ch
    state["classifier.0.weight"] = torch.zeros(2, 2)
    torch.save(state, path)
    return state


def reference_features(state: dict[str, torch.Tensor], grey: torch.Tensor) -> torch.Tensor:
    """VGG16 to relu5_3 written directly with torch.nn.functional from the state dict."""
    x = grey.expand(-1, 3, -1, -1)
    mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
    x = (x - mean) / std
    for idx in CONV_INDICES:
        x = F.relu(F.conv2d(x, state[f"features.{idx}.weight"], state[f"features.{idx}.bias"], padding=1))
        if idx in POOL_AFTER:
            x = F.max_pool2d(x, 2)
    return x


def test_loader_reads_torchvision_keys_and_computes_conv5_3(tmp_path: Path) -> None:
    path = tmp_path / VGG16_FILE
    state = write_narrow_checkpoint(path)
    model = load_vgg16(path)
    image = torch.rand(1, 1, 32, 48, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        out = model(image)
    assert out.shape == (1, 32, 2, 3)
    # float32 summation order: the model runs oneDNN's channels-last kernels, the reference the default layout
    torch.testing.assert_close(out, reference_features(state, image), atol=1e-3, rtol=2e-4)
    assert not any(p.requires_grad for p in model.parameters())


def test_search_order_config_then_env_then_hub(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    hub = tmp_path / "hub"
    (hub / "checkpoints").mkdir(parents=True)
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(hub))
    env_file, cfg_file = tmp_path / "env.pth", tmp_path / "cfg.pth"
    for f in (env_file, cfg_file, hub / "checkpoints" / VGG16_FILE):
        f.write_bytes(b"x")
    monkeypatch.setenv("VEINSTEREO_VGG16", str(env_file))
    assert find_vgg_weights(str(cfg_file)) == cfg_file
    assert find_vgg_weights("") == env_file
    monkeypatch.delenv("VEINSTEREO_VGG16")
    assert find_vgg_weights("") == hub / "checkpoints" / VGG16_FILE


def test_missing_weights_is_one_line_that_says_where_and_how(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path / "empty"))
    monkeypatch.delenv("VEINSTEREO_VGG16", raising=False)
    with pytest.raises(VGGWeightsError) as info:
        build_perceptual_network("imagenet", "")
    text = str(info.value)
    assert "\n" not in text
    assert str(tmp_path / "empty" / "checkpoints" / VGG16_FILE) in text
    assert "https://download.pytorch.org/models/vgg16-397923af.pth" in text and "VEINSTEREO_VGG16" in text
    bad = tmp_path / "bad.pth"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(VGGWeightsError, match="not a readable VGG16 checkpoint"):
        load_vgg16(bad)


def test_random_and_off_modes() -> None:
    net, note = build_perceptual_network("off")
    assert net is None and note == "off"
    first, second = random_vgg16(3, width_div=16), random_vgg16(3, width_div=16)
    assert all(torch.equal(a, b) for a, b in zip(first.parameters(), second.parameters(), strict=True))
    assert not torch.equal(random_vgg16(4, width_div=16).features[0].weight, first.features[0].weight)


def test_bfloat16_features_use_weights_cast_once_and_recast_when_they_change(tmp_path: Path) -> None:
    """Under bfloat16 autocast the frozen weights are cast once, not at every call: the same features as
    autocast's own casts, and a new checkpoint or an edited weight is cast again."""
    model = random_vgg16(0, width_div=16)
    images = torch.rand(2, 1, 32, 48, generator=torch.Generator().manual_seed(2))

    def features(cached: bool) -> torch.Tensor:
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
            if cached:
                return model(images)
            layers = model._layers
            model._layers = lambda x: list(model.features)  # autocast's casts at every call
            try:
                return model(images)
            finally:
                model._layers = layers

    first = features(True)
    assert first.dtype == torch.bfloat16 and torch.equal(first, features(False))
    assert model._bf16_copy is not None and model._bf16_copy[1][0].weight.dtype == torch.bfloat16
    copy_made = model._bf16_copy[1]
    features(True)
    assert model._bf16_copy[1] is copy_made  # not cast again
    state = write_narrow_checkpoint(tmp_path / VGG16_FILE)
    model.load_state_dict({k: v for k, v in state.items() if k.startswith("features.")})
    loaded = features(True)
    assert not torch.equal(loaded, first) and torch.equal(loaded, features(False))
    with torch.no_grad():
        model.features[0].bias.add_(1.0)
    assert torch.equal(features(True), features(False)) and not torch.equal(features(True), loaded)
    with torch.no_grad():
        assert model(images).dtype == torch.float32  # float32 runs the module's own weights
