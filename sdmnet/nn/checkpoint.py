"""The stored form of a trained SDMNet: the checkpoint file that training writes and scoring reads.

A checkpoint is a ``torch.save`` dict tagged ``"format": CHECKPOINT_FORMAT``. Scoring needs ``model`` (the
state dict), ``config`` (the resolved run configuration as a plain dict), ``iteration`` and ``perceptual``;
training adds the optimiser, scheduler, RNG states and validation facts a bit-for-bit resume needs (see
:meth:`sdmnet.training.train.Trainer.state`), and what it trained on: ``training_pairs`` and
``validation_pairs`` (lists of :class:`sdmnet.provenance.PairRecord` dicts: name, split, content hash) and
``dataset_hash`` (the data folder's, from its manifest, or None). Checkpoints written before these were recorded
lack the keys; :func:`stored_pairs` then says None (unknown). Reading and writing live here, beside the network,
so that scoring reads a checkpoint without importing the training stack.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from phantom.common.config import ConfigError, UserError
from phantom.common.files import atomic_path, given_path
from sdmnet.config import RunConfig, run_config_from_dict
from sdmnet.provenance import PairRecord

CHECKPOINT_FORMAT = "sdmnet-checkpoint-1"
PAIR_KEYS = ("training_pairs", "validation_pairs")  # the pair records a checkpoint and config.json hold


class CheckpointError(UserError):
    """A checkpoint that is missing, unreadable or of another configuration."""


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load an SDMNet checkpoint on the CPU; one-line :class:`CheckpointError` for anything else: not ours, without
    its ``config`` or ``model``, or with weights that are not finite (a run that diverged predicts NaN maps, which
    would be scored as a method's output)."""
    path = given_path(path, "checkpoint", "a checkpoint file")
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # a truncated or foreign file: one line, not a traceback
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(exc).__name__})") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: not an SDMNet checkpoint (expected format '{CHECKPOINT_FORMAT}')")
    for key in ("config", "model"):
        if not isinstance(ckpt.get(key), dict):
            raise CheckpointError(f"{path}: no '{key}' table; allowed: a checkpoint as sdmnet train writes it")
    weights = {"model": ckpt["model"]}
    if isinstance(ckpt.get("ema"), dict) and isinstance(ckpt["ema"].get("weights"), dict):
        weights["ema"] = ckpt["ema"]["weights"]
    for table, state in weights.items():
        for name, value in state.items():
            if torch.is_tensor(value) and value.is_floating_point() and not bool(torch.isfinite(value).all()):
                bad = int((~torch.isfinite(value)).sum())
                raise CheckpointError(
                    f"{path}: {table} weight {name} has {bad} NaN or infinite values (the run diverged); "
                    "allowed: finite weights (an earlier checkpoint, e.g. best.pt)"
                )
    return ckpt


def write_checkpoint(state: dict[str, Any], path: str | Path) -> Path:
    """Write ``state`` (a dict tagged with :data:`CHECKPOINT_FORMAT`) to ``path`` atomically: a reader never sees
    half a file, and a run killed while writing keeps its previous checkpoint."""
    if state.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"checkpoint state must carry format '{CHECKPOINT_FORMAT}', got {state.get('format')!r}")
    path = Path(path)
    with atomic_path(path) as tmp:
        torch.save(state, tmp)
    return path


def stored_config(ckpt: dict[str, Any], source: str) -> RunConfig:
    """The :class:`RunConfig` stored in ``ckpt`` (as :func:`read_checkpoint` returns it); ``source`` names the file
    in a :class:`ConfigError`."""
    return run_config_from_dict(ckpt["config"], source)


def load_checkpoint_config(path: str | Path) -> RunConfig:
    """The resolved :class:`RunConfig` stored in a checkpoint (one line if it no longer validates)."""
    ckpt = read_checkpoint(path)
    try:
        return stored_config(ckpt, str(path))
    except ConfigError as exc:
        raise CheckpointError(f"{path}: checkpoint of another SDMNet configuration ({exc})") from None


def stored_pairs(
    ckpt: dict[str, Any], key: str = "training_pairs", source: str = "checkpoint"
) -> list[PairRecord] | None:
    """The pair records ``ckpt`` holds under ``key`` (one of :data:`PAIR_KEYS`), or None where it predates them;
    ``source`` names the file in an error.

    Raises:
        CheckpointError: the key holds something that is not a list of pair records.
    """
    if key not in PAIR_KEYS:
        raise ValueError(f"key must be one of {PAIR_KEYS}, got {key!r}")
    records = ckpt.get(key)
    if records is None:
        return None
    try:
        return [PairRecord.from_dict(record) for record in records]
    except (KeyError, TypeError, AttributeError):
        raise CheckpointError(f"{source}: key '{key}' is not a list of pair records (name, split, sha256)") from None
