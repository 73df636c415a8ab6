"""What a training run records of the pairs it is fed, and the check a resume makes against those records.

``config.json`` and every checkpoint hold ``training_pairs`` (the pairs that give gradients), ``validation_pairs``
(those that choose ``best.pt``), each a list of :class:`sdmnet.provenance.PairRecord` dicts (name, split, content
hash), and ``dataset_hash``: :func:`split_records` makes them, :func:`dataset_hash` names the data folder from its
manifest, :func:`pair_difference` says how two lists of pair records differ, and :func:`check_resume_pairs` refuses
a resume whose checkpoint trained on other pairs (or predates the records) with one line. :func:`check_run_folder`
refuses a run folder that is not one (another command's results, a config.json of another kind) before anything is
written.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from phantom.common.config import UserError
from phantom.common.replace_out import RECORD_FILE, recorded_command
from sdmnet.nn.checkpoint import PAIR_KEYS, CheckpointError, stored_pairs
from sdmnet.provenance import PairRecord, pair_records
from sdmnet.training.validation import ValidationSplit

log = logging.getLogger("veinstereo.sdmnet")


def split_records(split: ValidationSplit, data_dir: str | Path | None) -> dict[str, Any]:
    """``training_pairs``, ``validation_pairs`` (content hashes of every pair of ``split``: each image is read once)
    and ``dataset_hash`` (of ``data_dir``, None for none), as ``config.json`` and the checkpoints hold them."""
    start = time.perf_counter()
    records = {
        "training_pairs": [r.as_dict() for r in pair_records(split.train, split.train_split)],
        "validation_pairs": [r.as_dict() for r in pair_records(split.val, split.val_split)],
        "dataset_hash": dataset_hash(data_dir),
    }
    count = len(split.train) + len(split.val)
    log.info("content hashes of %d pairs in %.1f s", count, time.perf_counter() - start)
    return records


def check_resume_pairs(ckpt: dict[str, Any], provenance: dict[str, Any], ckpt_path: Path) -> None:
    """A one-line :class:`CheckpointError` unless ``ckpt`` (read from ``ckpt_path``) trained on the pairs found now
    (``provenance``: :func:`split_records` of this run), by content and order.

    A checkpoint without pair records (written before runs recorded them) is refused too: nothing says which
    pairs its first iterations saw, so none could be vouched for.
    """
    for key in PAIR_KEYS:
        then = stored_pairs(ckpt, key, str(ckpt_path))
        if then is None:
            raise CheckpointError(
                f"{ckpt_path}: predates pair records (no '{key}'), so this resume cannot check that it "
                "trains on the same pairs; start a new run (another --out)"
            )
        now = stored_pairs(provenance, key)
        assert now is not None
        difference = pair_difference(now, then)
        if difference:
            what = "training" if key == "training_pairs" else "validation"
            raise CheckpointError(
                f"{ckpt_path}: trained on other pairs: {what} {difference}; a resume needs the same pairs "
                "(start a new run with another --out)"
            )


def dataset_hash(root: str | Path | None) -> str | None:
    """The dataset hash of a data folder, from its ``manifest.json``; None without a readable manifest.

    The manifest's own ``dataset_hash`` where it records one; else the SHA-256 of the file checksums it lists for
    its finished samples (one ``PATH/FILE SHA256`` line each, sorted), so two folders of the same rendered files
    hash the same and a re-rendered or edited one does not. Folders of other layouts (KITTI, Middlebury, two
    image folders) have no manifest: None.
    """
    if root is None:
        return None
    try:
        manifest = json.loads((Path(root) / "manifest.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(manifest, dict):
        return None
    if isinstance(manifest.get("dataset_hash"), str):
        return manifest["dataset_hash"]
    samples = manifest.get("samples")
    if not isinstance(samples, list):
        return None
    lines = sorted(
        f"{entry['path']}/{name} {digest}"
        for entry in samples
        if isinstance(entry, dict) and entry.get("status") == "done" and isinstance(entry.get("files"), dict)
        for name, digest in entry["files"].items()
    )
    return hashlib.sha256("\n".join(lines).encode()).hexdigest() if lines else None


def pair_difference(now: Sequence[PairRecord], then: Sequence[PairRecord]) -> str | None:
    """The first difference of two pair lists by content (in order: the batches follow the order), or None.

    A pair renamed but of the same content at the same place is no difference; one whose content changed under its
    name, one listed only ``now`` (added), only ``then`` (removed), or the same pairs in another order are.

    Returns:
        e.g. ``pair 00003 (split train) changed: content 0c1d2e3f4a5b then, 9a8b7c6d5e4f now``, or None.
    """
    now_hashes, then_hashes = {r.sha256 for r in now}, {r.sha256 for r in then}
    for i in range(max(len(now), len(then))):
        a = now[i] if i < len(now) else None
        b = then[i] if i < len(then) else None
        if a is not None and b is not None and a.sha256 == b.sha256:
            continue
        if a is not None and b is not None and a.name == b.name and a.sha256 not in then_hashes:
            return (
                f"pair {a.name} (split {a.split or 'none'}) changed: content {b.sha256[:12]} then, {a.sha256[:12]} now"
            )
        if a is not None and a.sha256 not in then_hashes:
            return f"pair {a.name} (split {a.split or 'none'}) was added"
        if b is not None and b.sha256 not in now_hashes:
            return f"pair {b.name} (split {b.split or 'none'}) was removed"
        first = a if a is not None else b
        return f"pair {first.name} (split {first.split or 'none'}) is at another place (the pairs are in another order)"
    return None


RUN_FILES = ("ckpt.pt", "best.pt", "config.json", "log.jsonl", "loss_curve.png")
"""What a training run writes into its folder (each atomically, through a hidden ``.NAME.*.tmp*`` first)."""


def _run_file(name: str) -> bool:
    return name in RUN_FILES or any(name.startswith(f".{run}.") and ".tmp" in name for run in RUN_FILES)


def _run_config(path: Path) -> bool:
    """Whether ``path`` is the ``config.json`` of a training run (its ``config`` table with ``model`` and ``train``)."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return False
    return isinstance(doc, dict) and isinstance(doc.get("config"), dict) and {"model", "train"} <= set(doc["config"])


def check_run_folder(out_dir: Path, resume: bool) -> None:
    """Refuse, in one line, a run folder that a fresh run (or a resume) must not write into; clear a stopped one.

    A resume needs ``ckpt.pt``; a fresh run refuses one (it would be overwritten), a folder of another command's
    results (its :data:`phantom.common.replace_out.RECORD_FILE`), a ``config.json`` that is not a run's, and a
    run's file without a run's ``config.json`` beside it. What a run stopped before its first checkpoint left
    (``config.json``, ``log.jsonl``, ``best.pt``, the curve, a temporary file) is removed with a warning naming
    the files, so that none of it stays beside the new run's (a ``best.pt`` the new run never replaces). Other
    files (a log that ``tee`` or a scheduler writes there) are left as they are.

    Raises:
        UserError: one line naming the folder and the file in the way.
    """
    ckpt = out_dir / "ckpt.pt"
    if ckpt.exists() and not resume:
        raise UserError(f"{ckpt} exists: pass --resume to continue that run or choose another --out")
    if resume and not ckpt.exists():
        raise CheckpointError(f"{ckpt}: nothing to resume (no checkpoint in {out_dir})")
    if resume or not out_dir.is_dir():
        return
    names = sorted(path.name for path in out_dir.iterdir())
    if RECORD_FILE in names:
        recorded = recorded_command(out_dir)
        command = "another command" if recorded is None else f"`{recorded}`"
        raise UserError(f"{out_dir}: holds the results of {command}; a training run needs a folder of its own")
    stale = [name for name in names if _run_file(name)]
    if "config.json" in names and not _run_config(out_dir / "config.json"):
        raise UserError(
            f"{out_dir}: holds a config.json that is not a training run's; allowed: a new or empty folder, or a run "
            "folder (with ckpt.pt to --resume)"
        )
    if stale and "config.json" not in names:
        raise UserError(
            f"{out_dir}: holds {stale[0]} but no training run's config.json beside it; move it out, or use a new --out"
        )
    if stale:
        for name in stale:
            (out_dir / name).unlink()
        log.warning(
            "%s: removed %s, left by a run stopped before its first checkpoint; starting afresh",
            out_dir,
            ", ".join(stale),
        )


__all__ = [
    "RUN_FILES",
    "check_resume_pairs",
    "check_run_folder",
    "dataset_hash",
    "pair_difference",
    "split_records",
]
