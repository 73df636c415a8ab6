"""The options that several ``sdmnet`` commands share, each declared once.

The argument groups of the scoring commands (the data, the method, the device and SGBM's tuning) and the
training options that train, bench, ablation and the loader bench all take (``--preset``, ``--perceptual``,
``--vgg``). Where commands differ in a default, the choices or the help, the one declaration takes them as
parameters, so each command keeps its own while the option is spelled in one place.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from phantom.common.cli import SEED, float_range, int_range, path_arguments
from phantom.common.config import UserError
from sdmnet.config import BORDER_FILLS, INFERENCE_OPTIONS, INFERENCE_PRECISIONS, VIEW_FUSIONS
from sdmnet.data.pairs import FORMATS
from sdmnet.evaluation.intervals import MAX_RESAMPLES, Bootstrap

# What an empty path argument is refused with (phantom.common.cli.path_arguments): what the option takes.
CHECKPOINT = "a checkpoint file or run folder"
PRESET = "a preset name (paper, cpu, cpu_paper) or a TOML file"
SGBM_PARAMS = "an SGBM parameter JSON file"


# ------------------------------------------------------------------------------------------ scoring
def add_data_arguments(parser: argparse.ArgumentParser) -> None:
    """``--data``, ``--split``, ``--format``, ``--error-max``, ``--limit``, ``--skip-bad``, ``--allow-seen``."""
    parser.add_argument(
        "--data", required=True, help="dataset folder (ours, left/ + right/, KITTI 2012/2015/raw, Middlebury 2014)"
    )
    parser.add_argument("--split", default="test", help="split to score (train, val, test)")
    parser.add_argument("--format", choices=FORMATS, help="dataset format (default: detected)")
    parser.add_argument(
        "--error-max", type=float_range(0.0, low_open=True), default=3.0, help="top of the error colour scale in px"
    )
    parser.add_argument("--limit", type=int_range(1), help="score only the first N samples")
    parser.add_argument("--skip-bad", action="store_true", help="leave out unreadable or unmatched pairs (logged)")
    parser.add_argument(
        "--allow-seen",
        action="store_true",
        help="score a checkpoint on pairs it trained on (matched by content) or on a folder without split folders "
        "(a transductive setting); the count is still recorded as seen_in_training",
    )
    path_arguments(parser, data="a dataset folder")


def add_device_arguments(parser: argparse.ArgumentParser, whose: str = "the checkpoint") -> None:
    """``--device``, ``--precision``, ``--border-fill`` and ``--view-fusion``: where, at what autocast precision and
    with which inference-only model settings checkpoints run (:func:`inference_options` gathers the last three)."""
    parser.add_argument("--device", default="cpu", help=f"torch device of {whose} (cpu, cuda)")
    parser.add_argument(
        "--precision",
        default="checkpoint",
        choices=INFERENCE_PRECISIONS,
        help=f"autocast precision of {whose}: 'checkpoint' (default) the one it was trained at; 'auto' bfloat16 "
        "where the device computes it natively (AMX or AVX512-BF16 CPUs, CUDA), else float32. Another precision "
        "than the training's moves disparities by rounding",
    )
    parser.add_argument(
        "--border-fill",
        default="checkpoint",
        choices=("checkpoint", *BORDER_FILLS),
        help=f"what {whose} give where a pixel's match lies outside the other image (x < d): 'checkpoint' "
        "(default) as the run's model.border_fill says; 'row' the row's first matched disparity; 'off' the "
        "network's own guess",
    )
    parser.add_argument(
        "--view-fusion",
        default="checkpoint",
        choices=("checkpoint", *VIEW_FUSIONS),
        help=f"how {whose} combine their two views' maps: 'checkpoint' (default) as the run's model.view_fusion "
        "says; 'mean' each view averaged with the other at its match; 'off' each view alone",
    )


def inference_options(args: argparse.Namespace) -> dict[str, str]:
    """The keyword arguments of :func:`sdmnet.evaluation.inference.load_predictor` that the device arguments give,
    ``device`` apart: :data:`sdmnet.config.INFERENCE_OPTIONS`."""
    return {key: getattr(args, key) for key in INFERENCE_OPTIONS}


def add_method_arguments(parser: argparse.ArgumentParser) -> argparse._MutuallyExclusiveGroup:
    """``--checkpoint`` | ``--method sgbm``, ``--device``, ``--precision``; returns the exclusive group."""
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--checkpoint", help="SDMNet checkpoint (RUN/ckpt.pt or the run folder)")
    group.add_argument("--method", choices=("sgbm",), help="a classical baseline instead of a checkpoint")
    add_device_arguments(parser)
    path_arguments(parser, checkpoint=CHECKPOINT)
    return group


def add_tuning_arguments(parser: argparse.ArgumentParser) -> None:
    """``--sgbm-params``, ``--tune-data``, ``--store-tuning``: where SGBM's parameters come from."""
    parser.add_argument(
        "--sgbm-params",
        help="SGBM parameter JSON to use as it is (refused if it was tuned on a scored sample); default: tuned on "
        "DATA/val, or the defaults where DATA has no val split",
    )
    parser.add_argument("--tune-data", help="tune SGBM on this folder (its val split, else all of it) instead")
    parser.add_argument(
        "--store-tuning", action="store_true", help="store tuned parameters as DATA/sgbm_params.json (default: --out)"
    )
    path_arguments(parser, sgbm_params=SGBM_PARAMS, tune_data="a dataset folder")


# ----------------------------------------------------------------------------------------- training
def add_preset_argument(
    parser: argparse.ArgumentParser, help: str, *, default: str | Sequence[str] = "cpu", many: bool = False
) -> None:
    """``--preset NAME`` (``paper``, ``cpu`` or a TOML file), or ``--presets NAME ...`` with ``many``."""
    if many:
        presets = [default] if isinstance(default, str) else list(default)
        parser.add_argument("--presets", nargs="+", default=presets, help=help)
        path_arguments(parser, presets=PRESET)
    else:
        parser.add_argument("--preset", default=default, help=help)
        path_arguments(parser, preset=PRESET)


def add_perceptual_argument(
    parser: argparse.ArgumentParser, choices: Sequence[str], help: str, *, default: str | None = None
) -> None:
    """``--perceptual``: the weights of the perceptual term's VGG16 (``imagenet``, ``random``) or ``off``."""
    parser.add_argument("--perceptual", choices=list(choices), default=default, help=help)


def add_vgg_argument(parser: argparse.ArgumentParser, help: str) -> None:
    """``--vgg PATH``: where the ImageNet VGG16 weights of the perceptual term are (empty: looked up)."""
    parser.add_argument("--vgg", default="", help=help)


# ---------------------------------------------------------------------------------------- intervals
def add_bootstrap_arguments(parser: argparse.ArgumentParser) -> None:
    """``--bootstrap N`` (resamples) and ``--bootstrap-seed S`` of the confidence intervals."""
    parser.add_argument(
        "--bootstrap", type=int, default=Bootstrap.resamples, help="bootstrap resamples of the 95 %% intervals"
    )
    parser.add_argument("--bootstrap-seed", type=SEED, default=Bootstrap.seed, help="seed of the bootstrap draws")


def bootstrap_from_args(args: argparse.Namespace) -> Bootstrap:
    """The :class:`Bootstrap` of a command line; one line (exit 2) for a bad value."""
    if not 1 <= args.bootstrap <= MAX_RESAMPLES:
        raise UserError(f"--bootstrap {args.bootstrap}: the number of resamples must be >= 1 and <= {MAX_RESAMPLES}")
    return Bootstrap(resamples=args.bootstrap, seed=args.bootstrap_seed)
