"""VGG16 convolutional features up to conv5_3 (after its ReLU) for the perceptual loss, without torchvision.

The layers keep torchvision's indices (``features.0`` ... ``features.28``), so its ImageNet checkpoint
``vgg16-397923af.pth`` loads unchanged (the classifier keys are ignored). The file is looked for, in order, at:

1. the ``vgg_path`` of the loss config,
2. the environment variable ``VEINSTEREO_VGG16``,
3. torch's hub cache, ``torch.hub.get_dir()/checkpoints/vgg16-397923af.pth``.

Get it with ``python -c "import torch; torch.hub.load_state_dict_from_url('https://download.pytorch.org/models/
vgg16-397923af.pth')"`` (which fills place 3) or download that URL anywhere and point ``VEINSTEREO_VGG16`` at it.
"""

from __future__ import annotations

import copy
import logging
import os
from pathlib import Path

import torch
from torch import nn

from phantom.common.config import UserError
from sdmnet.nn.kernels import frozen_conv_relu

log = logging.getLogger("veinstereo.sdmnet")

VGG16_FILE = "vgg16-397923af.pth"
VGG16_URL = f"https://download.pytorch.org/models/{VGG16_FILE}"
ENV_VAR = "VEINSTEREO_VGG16"
# torchvision's VGG16 configuration 'D' up to conv5_3; 'M' is a 2x2 max pooling.
LAYOUT = (64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512)
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def border_reach_cells() -> int:
    """How many conv5_3 cells next to an image border the zero padding of the convolutions changes.

    Cut an image at a column that is a multiple of 16 and every 3x3 convolution moves the change its padding
    makes one column further in, every 2x2 pooling halves it (rounding up): 2, 1, 3, 2, 5, 3, 6, 3, 6 along
    :data:`LAYOUT`. Features from that many cells on equal the uncut image's.
    """
    reach = 0
    for item in LAYOUT:
        reach = -(-reach // 2) if item == "M" else reach + 1
    return reach


class VGGWeightsError(UserError):
    """The ImageNet VGG16 checkpoint is missing or unreadable."""


class VGG16Features(nn.Module):
    """Frozen VGG16 features to relu5_3: grey (B, 1, H, W) in [0, 1] -> (B, 512 / width_div, H // 16, W // 16).

    Args:
        width_div: divide every layer's channels (1 = the real VGG16; tests use narrow copies).
    """

    def __init__(self, width_div: int = 1) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        in_ch = 3
        for item in LAYOUT:
            if item == "M":
                layers.append(nn.MaxPool2d(2, 2))
            else:
                out_ch = int(item) // width_div
                layers += [nn.Conv2d(in_ch, out_ch, 3, padding=1), nn.ReLU(inplace=True)]
                in_ch = out_ch
        self.features = nn.Sequential(*layers)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        self.requires_grad_(False)
        self.eval()
        self._bf16_copy: tuple[tuple, nn.Sequential] | None = None  # see _layers; not a submodule

    def train(self, mode: bool = True) -> VGG16Features:
        """Stays in eval mode: the perceptual network is frozen."""
        return super().train(False)

    def _layers(self, x: torch.Tensor) -> list[nn.Module]:
        """The layers to run ``x`` through: under CPU bfloat16 autocast a bfloat16 copy, cast once.

        Autocast casts a weight at every call unless it takes a gradient, and these take none: 13 casts of up
        to 2.4 M values per pass. The copy holds the same rounding of each weight; it is made again when a
        weight changes (``load_state_dict``, an in-place edit).
        """
        bf16 = x.is_cpu and torch.is_autocast_enabled("cpu") and torch.get_autocast_dtype("cpu") == torch.bfloat16
        if not bf16:
            return list(self.features)
        stamp = tuple((p.data_ptr(), p._version) for p in self.features.parameters())
        if self._bf16_copy is None or self._bf16_copy[0] != stamp:
            self._bf16_copy = (stamp, copy.deepcopy(self.features).to(torch.bfloat16))
        return list(self._bf16_copy[1])

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """conv5_3 (+ReLU) features of grey images replicated to RGB and normalised like ImageNet."""
        x = images.expand(-1, 3, -1, -1)
        x = (x - self.mean.to(x.dtype)) / self.std.to(x.dtype)
        if x.device.type == "cpu":  # oneDNN's layout: otherwise every convolution copies its input into it
            x = x.contiguous(memory_format=torch.channels_last)
            if not self.features[0].weight.is_contiguous(memory_format=torch.channels_last):
                self.features.to(memory_format=torch.channels_last)  # once; the weights are frozen
        layers = self._layers(x)
        i = 0
        while i < len(layers):
            if isinstance(layers[i], nn.Conv2d) and i + 1 < len(layers) and isinstance(layers[i + 1], nn.ReLU):
                x = frozen_conv_relu(layers[i], x)  # the ReLU as the convolution's post-op
                i += 2
            else:
                x = layers[i](x)
                i += 1
        return x


def vgg_search_paths(config_path: str = "") -> list[tuple[str, Path | None]]:
    """The places the checkpoint is looked for, in order, as (description, path or None)."""
    env = os.environ.get(ENV_VAR, "")
    hub = Path(torch.hub.get_dir()) / "checkpoints" / VGG16_FILE
    return [
        ("config vgg_path", Path(config_path) if config_path else None),
        (f"${ENV_VAR}", Path(env) if env else None),
        ("torch hub cache", hub),
    ]


def find_vgg_weights(config_path: str = "") -> Path:
    """The first existing checkpoint path of :func:`vgg_search_paths`; else one-line :class:`VGGWeightsError`."""
    places = vgg_search_paths(config_path)
    for _, path in places:
        if path is not None and path.is_file():
            return path
    looked = "; ".join(f"{name}: {path if path else 'not set'}" for name, path in places)
    raise VGGWeightsError(
        f"VGG16 ImageNet weights for the perceptual loss not found ({looked}); download {VGG16_URL} into "
        f"{places[-1][1]} or set {ENV_VAR}=FILE, or train with --perceptual random|off"
    )


def load_vgg16(path: str | Path) -> VGG16Features:
    """VGG16 features with the weights of a torchvision-format checkpoint (``features.N.weight/bias``).

    Keys other than those of the convolutions up to conv5_3 (the classifier) are ignored.
    """
    path = Path(path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # a corrupt file or another format: one line, not a traceback
        raise VGGWeightsError(f"{path}: not a readable VGG16 checkpoint ({type(exc).__name__}: {exc})") from None
    first = state.get("features.0.weight") if isinstance(state, dict) else None
    if first is None:
        raise VGGWeightsError(f"{path}: not a torchvision VGG16 checkpoint (missing key 'features.0.weight')")
    # A narrow copy (tests) has the same layout with every width divided by the same factor.
    model = VGG16Features(width_div=max(1, 64 // int(first.shape[0])))
    wanted = model.state_dict()
    missing = [key for key in wanted if key not in state]
    if missing:
        raise VGGWeightsError(f"{path}: not a torchvision VGG16 checkpoint (missing key '{missing[0]}')")
    for key, value in wanted.items():
        if tuple(state[key].shape) != tuple(value.shape):
            raise VGGWeightsError(f"{path}: key '{key}' has shape {tuple(state[key].shape)}, VGG16 needs {value.shape}")
    model.load_state_dict({key: state[key] for key in wanted})
    return model


def random_vgg16(seed: int, width_div: int = 1) -> VGG16Features:
    """A fixed, seeded random VGG16 (Kaiming-normal weights, zero biases) for runs without ImageNet weights."""
    generator = torch.Generator().manual_seed(seed)
    model = VGG16Features(width_div)
    for module in model.features:
        if isinstance(module, nn.Conv2d):
            fan_in = module.in_channels * 9
            with torch.no_grad():
                module.weight.copy_(torch.randn(module.weight.shape, generator=generator) * (2.0 / fan_in) ** 0.5)
                module.bias.zero_()
    return model


def build_perceptual_network(mode: str, config_path: str = "", seed: int = 0) -> tuple[VGG16Features | None, str]:
    """The perceptual network for ``mode`` ('imagenet', 'random', 'off') and a note of what was used."""
    if mode == "off":
        return None, "off"
    if mode == "random":
        log.warning("perceptual loss uses a seeded RANDOM VGG16 (seed %d), not ImageNet weights", seed)
        return random_vgg16(seed), f"random VGG16, seed {seed}"
    path = find_vgg_weights(config_path)
    return load_vgg16(path), f"ImageNet VGG16 from {path}"
