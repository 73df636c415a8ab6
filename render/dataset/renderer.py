"""A dataset is one renderer: one Mitsuba variant, one denoiser that ran, one set of package versions.

``manifest.json`` (and each shard's progress file) holds ``renderer``, the record
(:func:`render.provenance.renderer_record`) that every sample of the folder shares; each sample's ``meta.json``
holds the record of its own render. The checks, each one line that names the file and the key with both values,
raised before anything is written:

- a resume whose process would render with another record (:func:`settle_renderer`; with ``--backend ray`` the
  driver renders nothing, so there the workers alone are checked);
- a worker, local process or Ray task, whose install would render with another record, before it renders, and a
  sample whose ``meta.json`` records another one, before it is put in place (:func:`check_worker`,
  :func:`check_rendered`);
- shard progress files or finished samples that already disagree with one another.

A dataset made before the record existed has none in its manifest. Its samples' ``meta.json`` carry the same facts
(the variant and the denoiser their worker ran, the versions it had), so the record is rebuilt from the finished
samples and written into the manifest by the next run; they must agree with one another. Where no sample carries
one (a folder of samples not rendered by Mitsuba), the process that goes on records its own.
``vein-factory validate`` reports every sample whose record differs (:func:`renderer_problems`).
"""

from __future__ import annotations

import json
import os
import socket
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from phantom.common.config import DatasetError, first_difference
from render.provenance import current_renderer, sample_renderer

RENDERER_KEY = "renderer"


class RendererMismatchError(DatasetError):
    """Samples of another renderer (variant, denoiser, versions) than their dataset's, as one line."""


def _difference(there: dict[str, Any], here: dict[str, Any], where: tuple[str, str]) -> str | None:
    """``renderer.KEY: 'A' there, 'B' now`` (``where`` names the two sides), or None where the records agree."""
    diff = first_difference(there, here)
    if diff is None:
        return None
    key, old, new = diff
    return f"{RENDERER_KEY}.{key}: {old!r} {where[0]}, {new!r} {where[1]}"


def read_sample_renderer(folder: Path) -> dict[str, str] | None:
    """The renderer record of a sample folder's ``meta.json`` (None: unreadable, or not a Mitsuba render)."""
    try:
        meta = json.loads((folder / "meta.json").read_text())
    except (OSError, ValueError):
        return None
    return sample_renderer(meta)


def manifest_renderer(recorded: Iterable[tuple[Path, Any]]) -> tuple[Path, dict[str, Any]] | None:
    """The one record that the manifests of a folder (``(path, its renderer or None)``) hold, with its file.

    Raises:
        RendererMismatchError: two manifests (shard progress files) hold different records.
    """
    first: tuple[Path, dict[str, Any]] | None = None
    for path, record in recorded:
        if not isinstance(record, dict):
            continue
        if first is None:
            first = (path, record)
            continue
        diff = _difference(first[1], record, (f"in {first[0].name}", f"in {path.name}"))
        if diff:
            raise RendererMismatchError(
                f"{path}: this shard was rendered by another renderer than {first[0]} ({diff}); the folder would "
                "mix renderers: render the shards with one install, or --overwrite to render it again"
            )
    return first


def settle_renderer(
    root: Path,
    recorded: tuple[Path, dict[str, Any]] | None,
    kept: Iterable[dict[str, Any]],
    here: Callable[[], dict[str, str]],
    *,
    adds_samples: bool,
    check_here: bool,
) -> dict[str, Any] | None:
    """The dataset's renderer record, after the checks a resume needs (nothing is written here).

    Args:
        root: the dataset folder; recorded: what its manifests hold (:func:`manifest_renderer`).
        kept: the finished samples that are kept (manifest entries with ``path``).
        here: this process's record (:func:`render.provenance.current_renderer`), asked only when needed.
        adds_samples: this run renders samples (else it only verifies a finished folder).
        check_here: this process's record must be the dataset's (false for Ray, whose workers are checked).

    Returns:
        the record (the manifests', else the kept samples', else this process's where it renders); None where
        nothing records one and nothing is rendered.

    Raises:
        RendererMismatchError: kept samples disagree with the dataset's record or one another, or this process
            would add samples of another record.
    """
    source, record = (str(recorded[0]), recorded[1]) if recorded else (None, None)
    if record is None or adds_samples:  # an old manifest's record is rebuilt from its samples; a resume checks them
        for entry in kept:
            meta = root / entry["path"] / "meta.json"
            found = read_sample_renderer(meta.parent)
            if found is None:
                continue
            if record is None:
                source, record = str(meta), found
                continue
            diff = _difference(record, found, (f"in {source}", "here"))
            if diff:
                raise RendererMismatchError(
                    f"{meta}: sample {entry['index']} was rendered by another renderer ({diff}), so this folder mixes "
                    "renderers already; `vein-factory validate` lists the samples, --overwrite renders it again"
                )
    if not adds_samples:
        return record
    if record is None:
        return here()
    if check_here:
        diff = _difference(record, here(), ("there", "now"))
        if diff:
            raise RendererMismatchError(
                f"{source}: this dataset was rendered by another renderer than this process's ({diff}); resuming would "
                "mix them: finish it with the install that began it, use another --out, or --overwrite to render it "
                "again"
            )
    return record


def check_worker(expected: dict[str, Any] | None, denoise: str, dataset_file: str, index: int) -> None:
    """Stop a worker (before it writes anything) whose install would render sample ``index`` with another record.

    Args:
        expected: the dataset's record (None: nothing to check); denoise: the preset's requested denoiser.
        dataset_file: the manifest that holds the record, named in the message.
    """
    if expected is None:
        return
    diff = _difference(expected, current_renderer(denoise), ("in the dataset", "here"))
    if diff:
        raise RendererMismatchError(
            f"{dataset_file}: worker {socket.gethostname()} pid {os.getpid()} would render sample {index} with another "
            f"renderer than the dataset's ({diff}); give every worker the dataset's install, or use another --out"
        )


def check_rendered(expected: dict[str, Any] | None, meta: Any, dataset_file: str, index: int) -> None:
    """Stop before a rendered sample is put in place when its ``meta.json`` records another renderer."""
    found = sample_renderer(meta)
    if expected is None or found is None:
        return
    diff = _difference(expected, found, ("in the dataset", "in its meta.json"))
    if diff:
        raise RendererMismatchError(
            f"{dataset_file}: sample {index} was rendered by another renderer than the dataset's ({diff}); it was "
            "not kept: give every worker the dataset's install, or use another --out"
        )


def renderer_problems(root: Path, manifest: dict[str, Any], entries: Iterable[dict[str, Any]]) -> tuple[list, list]:
    """``vein-factory validate``'s lines on renderers: (problems, notes).

    Every finished sample whose ``meta.json`` records another renderer than ``manifest.json`` is a problem. A
    manifest without a record (made before records existed) is compared with its first sample that has one,
    and a note says so; samples without a record (not rendered by Mitsuba) are not compared.
    """
    record, source = manifest.get(RENDERER_KEY), "manifest.json"
    notes: list[str] = []
    problems: list[str] = []
    for entry in entries:
        name = entry.get("path", f"sample {entry.get('index')}")
        found = read_sample_renderer(root / name)
        if found is None:
            continue
        if not isinstance(record, dict):
            record, source = found, f"{name}/meta.json"
            notes.append(
                f"manifest.json records no renderer (made before renderer records): samples compared with {source}"
            )
            continue
        diff = _difference(found, record, ("here", f"in {source}"))
        if diff:
            problems.append(f"{name}/meta.json: rendered by another renderer than the dataset's ({diff})")
    if isinstance(record, dict):
        notes.append("renderer: " + ", ".join(f"{k} {v}" for k, v in record.items()))
    return problems, notes


__all__ = [
    "RENDERER_KEY",
    "RendererMismatchError",
    "check_rendered",
    "check_worker",
    "manifest_renderer",
    "read_sample_renderer",
    "renderer_problems",
    "settle_renderer",
]
