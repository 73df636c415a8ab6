"""Configuration of SDMNet: the network, its losses and its training, as frozen validated dataclasses.

A preset (``scenes/sdmnet_paper.toml``, ``scenes/sdmnet_cpu.toml``) has three tables, ``[model]``, ``[loss]``
and ``[train]``; a ``[model]`` table that names a ``rig`` and sets neither ``min_disp`` nor ``max_disp`` gets
the window of the rig's working range (:mod:`sdmnet.window`); other missing keys take the defaults below,
which follow the paper (section 5.1): Adam (0.9, 0.999), lr 1e-3 dropping to 1e-4 after 4000 iterations,
batch 1, 256x512 crops, D = 160, w_a 1, w_s 0.1, w_c 1.5, w_p 0.3.

Example:
    >>> cfg = load_run_config("paper")
    >>> cfg.model.min_disp, cfg.model.max_disp, cfg.train.crop_height, cfg.train.crop_width
    (116, 52, 256, 512)
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from phantom.common.config import ConfigError, from_table, load_toml, param, resolve_preset, to_dict, validate
from phantom.common.files import given_path
from sdmnet.window import resolve_model_table

PERCEPTUAL_CHOICES = ("imagenet", "random", "off")
REGION_MODES = ("fixed", "per_pixel")
PROXY_CHOICES = ("off", "sgbm")
PROXY_FILLS = ("row", "surface", "surface_only")
RECOMPUTE_CHOICES = ("off", "volume", "all")
MIRROR_CHOICES = ("images", "features")
BATCH_NORM_CHOICES = ("running", "batch")
BORDER_FILLS = ("off", "row")
VIEW_FUSIONS = ("off", "mean")
# 'auto' is resolved where a run starts on its device (sdmnet.nn.precision): a checkpoint stores float32 or bfloat16
PRECISION_CHOICES = ("float32", "bfloat16", "auto")
TRAIN_PRECISION_HELP = (
    "autocast dtype (default: the preset's); auto: bfloat16 where the device computes it natively (AMX or "
    "AVX512-BF16 CPUs, CUDA), else float32; config.json records what was used"
)
# inference (eval, compare, predict, measure) may also keep the checkpoint's own
# (sdmnet.evaluation.inference.load_predictor)
INFERENCE_PRECISIONS = ("checkpoint", *PRECISION_CHOICES)
# The model settings that change inference only (a trained checkpoint can run either way), with their values;
# each has the command flag --KEY (underscores as hyphens).
INFERENCE_SETTINGS = {"border_fill": BORDER_FILLS, "view_fusion": VIEW_FUSIONS}

# Upper bounds of the preset keys: far above any network or budget that trains, so that a typo (1e9 channels, a
# learning rate of 1e308) is one line instead of an allocation failure, a hang or a NaN at iteration 1.
MAX_PX = 16384  # image and window sizes, as the rigs' and calibrations' own limit
MAX_CHANNELS = 1024
MAX_BLOCKS = 64
MAX_WEIGHT = 1e6
MAX_ITERATIONS = 100_000_000  # as the commands' --iterations
# How a trained checkpoint may run without retraining: the keyword options of load_predictor, --precision,
# --border-fill and --view-fusion on the scoring commands, and the KEY of a ckpt:RUN,KEY=VALUE method spec.
INFERENCE_OPTIONS = ("precision", *INFERENCE_SETTINGS)


@dataclass(frozen=True)
class ModelConfig:
    """The network: 2D features, cost volume over a disparity window, 3D aggregation, soft-argmin."""

    max_disp: int = param(160, gt=0, le=MAX_PX, help="D: width of the disparity search window in px (multiple of 4)")
    min_disp: int = param(
        0, ge=-MAX_PX, le=MAX_PX, help="d_min: the window is [min_disp, min_disp + max_disp] px (multiple of 4)"
    )
    rig: str = param("", help="rig whose working range sets the window when min_disp and max_disp are not given")
    window_margin_px: int = param(
        8, ge=0, le=1024, help="spare px on both sides of the rig's working range (multiple of 4)"
    )
    feature_channels: int = param(32, gt=0, le=MAX_CHANNELS, help="channels of the 2D feature map (32 in the paper)")
    feature_blocks: tuple[int, ...] = param(
        (3, 16, 3, 3), gt=0, le=MAX_BLOCKS, help="residual blocks of the four 2D stages"
    )
    feature_width: int = param(
        32, gt=0, le=MAX_CHANNELS, help="channels of the first 2D stage w (stages w, 2w, 4w, 4w; PSMNet: 32)"
    )
    pool_windows: tuple[int, ...] = param(
        (64, 32, 16, 8),
        gt=0,
        help="spatial pyramid pooling: one branch per window, in feature px (PSMNet: 64, 32, 16, 8; [] for none)",
    )
    aggregation: str = param("hourglass", choices=("hourglass", "basic"), help="3D CNN over the cost volume")
    volume_channels: int = param(32, gt=0, le=MAX_CHANNELS, help="channels of the 3D CNN (PSMNet: 32)")
    basic_blocks: int = param(4, ge=0, le=MAX_BLOCKS, help="residual 3D blocks of the 'basic' aggregation")
    precision: str = param(
        "float32",
        choices=PRECISION_CHOICES,
        help="autocast dtype of the convolutions (regression in fp32); 'auto': bfloat16 where the device computes "
        "it natively (AMX or AVX512-BF16 CPUs, CUDA), else float32, fixed when training starts",
    )
    prefilter_sigma_px: float = param(
        0.0, ge=0.0, le=16.0, help="Gaussian pre-filter of the inputs (paper 5.4); 0 = off"
    )
    mirror: str = param(
        "images",
        choices=MIRROR_CHOICES,
        help="how the right view's disparity is matched: 'images' runs the 2D features on the mirrored images (4 "
        "feature passes), 'features' mirrors the two views' feature maps (2 passes; training only, same weights)",
    )
    batch_norm: str = param(
        "running",
        choices=BATCH_NORM_CHOICES,
        help="batch-norm statistics at inference: 'running' (PyTorch's running averages, the paper's) or 'batch' "
        "(every pass normalises by its own batch, in training and inference alike; no running averages)",
    )
    border_fill: str = param(
        "off",
        choices=BORDER_FILLS,
        help="inference: 'row' = in each row, the pixels whose predicted match lies outside the other image take "
        "the disparity of the row's first pixel whose match lies inside (KITTI's background fill); 'off' = the "
        "network's own guess there. Training is not changed",
    )
    view_fusion: str = param(
        "off",
        choices=VIEW_FUSIONS,
        help="inference: 'mean' = each view's disparity is averaged with the other view's at the matched pixel "
        "wherever the match lies inside the other image (two passes); 'off' = each view on its own. Training is "
        "not changed",
    )
    recompute: str = param(
        "off",
        choices=RECOMPUTE_CHOICES,
        help="activation checkpointing in training: 'volume' recomputes the cost volume and the 3D stages in the "
        "backward pass, 'all' also the 2D feature stages and the soft-argmin (same gradients, less memory)",
    )

    def __post_init__(self) -> None:
        validate(self)
        for key in ("max_disp", "min_disp", "window_margin_px"):
            if getattr(self, key) % 4:
                raise ConfigError(f"key '{key}' = {getattr(self, key)} must be a multiple of 4 (quarter-res volume)")
        if len(self.feature_blocks) != 4:
            raise ConfigError(f"key 'feature_blocks' = {list(self.feature_blocks)} must have 4 elements")

    @property
    def margin_px(self) -> int:
        """Columns the warp cannot fill at the largest disparity of the window: ``min_disp + max_disp``."""
        return max(self.min_disp + self.max_disp, 0)

    @property
    def disp_scale_px(self) -> float:
        """Divisor of the disparities in the smoothness and consistency terms: the window's top, ``min_disp + D``.

        For a window from 0 that is D, as before; a narrow window high up keeps the scale of its disparities
        instead of shrinking it to its width (which would weigh those terms several times more).
        """
        return float(max(self.min_disp + self.max_disp, 1))


@dataclass(frozen=True)
class LossConfig:
    """Weights and switches of the self-supervised loss (paper equations 1 to 6 and section 3.3)."""

    w_a: float = param(1.0, ge=0.0, le=MAX_WEIGHT, help="weight of the appearance term (eq. 3)")
    w_s: float = param(0.1, ge=0.0, le=MAX_WEIGHT, help="weight of the edge-aware second-order smoothness (eq. 4)")
    w_c: float = param(1.5, ge=0.0, le=MAX_WEIGHT, help="weight of the left-right cycle consistency (eq. 5)")
    w_p: float = param(0.3, ge=0.0, le=MAX_WEIGHT, help="weight of the VGG16 conv5_3 perceptual term (eq. 6)")
    alpha_ssim: float = param(0.85, ge=0.0, le=1.0, help="SSIM share of the appearance term")
    alpha_l1: float = param(0.15, ge=0.0, le=1.0, help="L1 share of the appearance term")
    alpha_grad: float = param(0.15, ge=0.0, le=1.0, help="gradient-L1 share of the appearance term")
    ssim_window: int = param(
        3,
        ge=3,
        le=15,
        help="SSIM window of the appearance term in px, odd (paper: 3); behind a rough plate a 3x3 window of the "
        "background sees mostly the plate's fine haze and the sensor noise, a wider one more of the scene",
    )
    region: bool = param(True, help="region strategy: ignore the margins the warp cannot fill")
    region_mode: str = param(
        "fixed",
        choices=REGION_MODES,
        help="how the region strategy finds those margins: 'fixed' cuts min_disp + D columns (the paper's), "
        "'per_pixel' keeps each pixel whose predicted match lies inside the other image (x - d_l >= 0)",
    )
    edge_gain: float = param(1.0, gt=0.0, le=1000.0, help="smoothness edge weight exp(-edge_gain |dI|) (paper: 1)")
    proxy: str = param("off", choices=PROXY_CHOICES, help="proxy labels: 'sgbm' = SGBM's confident matches")
    w_x: float = param(1.0, ge=0.0, le=MAX_WEIGHT, help="weight of the proxy-label term (used when proxy is not 'off')")
    proxy_fill: str = param(
        "row",
        choices=PROXY_FILLS,
        help="where the proxy has no label: 'row' = the border band takes its row's first label, 'surface' = every "
        "unlabelled pixel takes a robust quadratic surface fitted to the labels, 'surface_only' = every pixel does",
    )
    proxy_block: int = param(9, ge=3, le=21, help="block size in px of the proxy's SGBM (odd)")
    proxy_sigma_px: float = param(
        1.5, ge=0.0, le=8.0, help="Gaussian pre-filter in px of the images the proxy's SGBM matches (0 = none)"
    )
    perceptual: str = param("imagenet", choices=PERCEPTUAL_CHOICES, help="VGG16 weights: ImageNet, seeded random, off")
    vgg_path: str = param("", help="path of vgg16-397923af.pth (else $VEINSTEREO_VGG16, else the torch hub cache)")

    def __post_init__(self) -> None:
        validate(self)
        if self.proxy_block % 2 == 0:
            raise ConfigError(f"key 'proxy_block' = {self.proxy_block} must be odd (SGBM's block has a centre pixel)")
        if self.ssim_window % 2 == 0:
            raise ConfigError(f"key 'ssim_window' = {self.ssim_window} must be odd (the window has a centre pixel)")


@dataclass(frozen=True)
class TrainConfig:
    """The optimisation schedule and the data sampling."""

    iterations: int = param(8000, gt=0, le=MAX_ITERATIONS, help="training iterations")
    lr: float = param(1e-3, gt=0.0, le=1.0, help="initial learning rate")
    lr_after_drop: float = param(1e-4, gt=0.0, le=1.0, help="learning rate after the drop")
    lr_drop_at: int = param(4000, ge=0, le=MAX_ITERATIONS, help="iteration at which the learning rate drops")
    beta1: float = param(0.9, ge=0.0, lt=1.0, help="Adam beta1")
    beta2: float = param(0.999, ge=0.0, lt=1.0, help="Adam beta2")
    batch_size: int = param(1, gt=0, le=1024, help="pairs per iteration (per process under DDP)")
    crop_height: int = param(256, gt=0, le=MAX_PX, help="random crop height in px (the full image if smaller)")
    crop_width: int = param(512, gt=0, le=MAX_PX, help="random crop width in px (the full image if smaller)")
    val_crop_height: int = param(0, ge=0, le=MAX_PX, help="validation crop height in px, centred (0: crop_height)")
    val_crop_width: int = param(0, ge=0, le=MAX_PX, help="validation crop width in px, centred (0: crop_width)")
    flip_rows: float = param(
        0.0,
        ge=0.0,
        le=1.0,
        help="chance that a training crop's two views are both turned upside down (rectified, same disparities)",
    )
    seed: int = param(0, ge=0, help="seed of the weights and of the crops")
    log_every: int = param(10, gt=0, help="rewrite log.jsonl every N iterations")
    curve_every: int = param(50, gt=0, help="redraw loss_curve.png every N iterations")
    checkpoint_every: int = param(250, gt=0, help="write ckpt.pt every N iterations")
    val_every: int = param(250, ge=0, help="validate every N iterations (and at the end); 0 = never")
    val_fraction: float = param(0.1, ge=0.0, lt=1.0, help="share of the pairs held out when the data has no val split")
    val_pairs: int = param(8, gt=0, help="at most this many validation pairs (held out, or read from the val split)")
    ema_decay: float = param(
        0.0, ge=0.0, lt=1.0, help="exponential moving average of the weights for validation and inference; 0 = off"
    )

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class AugmentConfig:
    """Photometric augmentation of the training crops (for real images; off for our simulated data).

    Both views get the same brightness, contrast and gamma (the geometry is never touched); the noise is drawn
    for each view. Each factor is drawn uniformly in ``[1 - x, 1 + x]``.
    """

    enabled: bool = param(False, help="apply the augmentation below to every training crop")
    brightness: float = param(0.2, ge=0.0, lt=1.0, help="gain on the image: I * U(1 - x, 1 + x)")
    contrast: float = param(0.2, ge=0.0, lt=1.0, help="around the crop's mean: m + (I - m) * U(1 - x, 1 + x)")
    gamma: float = param(0.2, ge=0.0, lt=1.0, help="I ** U(1 - x, 1 + x)")
    noise_std: float = param(0.01, ge=0.0, le=0.5, help="Gaussian noise, std drawn in U(0, x) (image in [0, 1])")

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class RunConfig:
    """Everything a training run needs; written into every checkpoint."""

    model: ModelConfig = dataclasses.field(default_factory=ModelConfig)
    loss: LossConfig = dataclasses.field(default_factory=LossConfig)
    train: TrainConfig = dataclasses.field(default_factory=TrainConfig)
    augment: AugmentConfig = dataclasses.field(default_factory=AugmentConfig)

    def __post_init__(self) -> None:
        validate(self)


def load_run_config(preset: str | Path) -> RunConfig:
    """Load a preset by name (``paper``, ``cpu``, ``cpu_paper``: ``scenes/sdmnet_NAME.toml``) or by path.

    Raises:
        ConfigError: an unknown preset, an unknown key or a value out of range, in one line.
    """
    text = str(given_path(preset, "preset", "'paper', 'cpu', 'cpu_paper' or a TOML file"))
    path = Path(text)
    if not path.exists() and not path.suffix:
        try:
            path = resolve_preset(f"sdmnet_{text}")
        except ConfigError:
            raise ConfigError(
                f"unknown preset '{text}': use 'paper', 'cpu', 'cpu_paper' or a TOML file "
                f"(looked for scenes/sdmnet_{text}.toml)"
            ) from None
    elif not path.exists():
        raise ConfigError(f"{path}: preset file not found")
    data = load_toml(path)
    if isinstance(data.get("model"), dict):
        data["model"] = resolve_model_table(data["model"], str(path))
    return from_table(RunConfig, data, source=str(path))


def run_config_from_dict(data: dict[str, Any], source: str = "<checkpoint>") -> RunConfig:
    """Rebuild a :class:`RunConfig` from :func:`to_dict` output (a checkpoint's stored config)."""
    return from_table(RunConfig, data, source=source)


RUN_SECTIONS = tuple(f.name for f in dataclasses.fields(RunConfig))


def with_overrides(config: RunConfig, **sections: Mapping[str, Any] | None) -> RunConfig:
    """A copy of ``config`` with some fields of ``model``, ``loss``, ``train`` or ``augment`` replaced.

    Each section is rebuilt as a preset's table is read (:func:`phantom.common.config.from_table`), so an override
    from Python is checked as a preset's key is: its name, its type and its range. An empty or None section
    changes nothing.

    Raises:
        ConfigError: ``config`` not a :class:`RunConfig`, an unknown section or key, a section that is not a
            mapping, a value of another type or out of range; one line naming the section, the key and what is
            allowed.
    """
    if not isinstance(config, RunConfig):
        raise ConfigError(f"with_overrides: config = {config!r}: allowed: a RunConfig (load_run_config)")
    parts = {}
    for name, changes in sections.items():
        if name not in RUN_SECTIONS:
            raise ConfigError(f"with_overrides: unknown section '{name}'; allowed: {', '.join(RUN_SECTIONS)}")
        if changes is not None and not isinstance(changes, Mapping):
            raise ConfigError(
                f"with_overrides: {name} = {changes!r}: allowed: a mapping {{key: value}} of [{name}] keys, or None"
            )
        named = [key for key in changes or {} if not isinstance(key, str)]
        if named:
            raise ConfigError(f"with_overrides: key {named[0]!r} of [{name}] is no key name; allowed: str keys")
        if changes:
            current = getattr(config, name)
            table = {f.name: getattr(current, f.name) for f in dataclasses.fields(current) if f.init}
            table.update(changes)  # unknown keys are refused by name, with the allowed ones
            parts[name] = from_table(type(current), table, source="with_overrides", section=name)
    return dataclasses.replace(config, **parts)


__all__ = [
    "BATCH_NORM_CHOICES",
    "MIRROR_CHOICES",
    "PERCEPTUAL_CHOICES",
    "PRECISION_CHOICES",
    "PROXY_CHOICES",
    "PROXY_FILLS",
    "RECOMPUTE_CHOICES",
    "REGION_MODES",
    "RUN_SECTIONS",
    "TRAIN_PRECISION_HELP",
    "AugmentConfig",
    "LossConfig",
    "ModelConfig",
    "RunConfig",
    "TrainConfig",
    "load_run_config",
    "run_config_from_dict",
    "to_dict",
    "with_overrides",
]
