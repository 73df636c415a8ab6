"""What a dataset is made of: :class:`DatasetSpec`, its sample plan and seeds, and its resolved configuration.

Sample ``k`` gets the seed ``SeedSequence([dataset_seed, k])`` and the folder ``{split}/{k:05d}``, fixed before
any work starts (:func:`plan_samples`); :func:`resolve_spec` is the configuration written into the manifest, and
:func:`config_identity` the part of it that decides the files. The factory itself is :mod:`render.dataset.factory`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from phantom.common.config import (
    DatasetError,
    check_seed,
    check_types,
    load_toml,
    param,
    resolve_preset,
    to_dict,
    validate,
)

SPLITS = ("train", "val", "test")
FORMATS = ("middlebury", "kitti")
# The packages whose versions shape a dataset's files (read without importing them).
DATASET_PACKAGES = ("veinstereo", "mitsuba", "drjit", "numpy", "trimesh", "opencv-python-headless")


@dataclass(frozen=True)
class DatasetSpec:
    """What a dataset is made of; two runs with equal specs make byte-identical labels."""

    scene: str = param("acrylic", help="scene preset: a TOML file or a name in scenes/")
    rig: str = param("paper", help="rig preset in scenes/rigs.toml (or a TOML file)")
    quality: str = param("final", help="render quality preset in scenes/quality.toml")
    n: int = param(48, ge=1, le=10_000_000, help="number of stereo pairs")
    split: tuple[int, int, int] = param((40, 4, 4), ge=0, help="train/val/test counts, summing to n")
    seed: int = param(1, ge=0, help="dataset seed; sample k is seeded with SeedSequence([seed, k])")
    formats: tuple[str, ...] = param(("middlebury",), choices=None, help="middlebury, plus kitti if asked")
    kitti_grey: bool = param(False, help="KITTI export as grey image_0/image_1 instead of image_2/image_3")
    keep_meshes: bool = param(False, help="also write each sample's PLY meshes")

    def __post_init__(self) -> None:
        for name in ("scene", "rig", "quality"):  # a path is as good as its text
            if isinstance(getattr(self, name), Path):
                object.__setattr__(self, name, str(getattr(self, name)))
        if isinstance(self.split, list):
            object.__setattr__(self, "split", tuple(self.split))
        check_types(self, "DatasetSpec")
        validate(self)
        check_seed(self.seed)  # SeedSequence takes more, but the records and the CLI's --seed stop at 2**63 - 1
        if sum(self.split) != self.n:
            raise DatasetError(
                f"--split {'/'.join(map(str, self.split))} adds up to {sum(self.split)}, but --n is {self.n}"
            )
        for name in self.formats:
            if name not in FORMATS:
                raise DatasetError(f"--format {name!r} is not known; allowed: {', '.join(FORMATS)}")
        if not self.formats or len(set(self.formats)) != len(self.formats):  # the manifest records them as given
            raise DatasetError(
                f"formats = {self.formats!r}: allowed: one or more of {', '.join(FORMATS)}, each at most once"
            )
        if self.kitti_grey and "kitti" not in self.formats:
            raise DatasetError("--kitti-grey shapes the KITTI export, which only --format kitti writes; add it")


def parse_split(text: str) -> tuple[int, int, int]:
    """``"40/4/4"`` as ``(40, 4, 4)``; anything else (a tuple, None included) is a one-line :class:`DatasetError`."""
    if not isinstance(text, str):
        raise DatasetError(
            f"--split {text!r}: allowed: the text TRAIN/VAL/TEST, e.g. '40/4/4' (DatasetSpec takes the counts)"
        )
    parts = text.split("/")
    try:
        values = tuple(int(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 3 or min(values) < 0:
        raise DatasetError(f"--split {text!r} must be three counts TRAIN/VAL/TEST, e.g. 40/4/4")
    return values  # type: ignore[return-value]


def parse_shard(text: str | None) -> tuple[int, int] | None:
    """``"i/N"`` (0 <= i < N) as ``(i, N)``: this job renders the samples whose index is ``i`` modulo ``N``."""
    if text is None:
        return None
    if not isinstance(text, str):
        raise DatasetError(f"--shard {text!r}: allowed: None or the text I/N with 0 <= I < N, e.g. '0/4'")
    try:
        i, n = (int(p) for p in text.split("/"))
    except ValueError:
        raise DatasetError(f"--shard {text!r} must be I/N with 0 <= I < N, e.g. 0/4") from None
    if not 0 <= i < n:
        raise DatasetError(f"--shard {text!r} is out of range; allowed: I/N with 0 <= I < N")
    return i, n


def sample_seed(dataset_seed: int, index: int) -> int:
    """The seed of sample ``index``: the first 32-bit word of ``SeedSequence([dataset_seed, index])``."""
    return int(np.random.SeedSequence([dataset_seed, index]).generate_state(1, dtype=np.uint32)[0])


def plan_samples(spec: DatasetSpec) -> list[dict[str, Any]]:
    """Every sample's index, split, index inside its split, folder (relative to the dataset) and seed."""
    digits = max(5, len(str(spec.n - 1)))
    entries = []
    index = 0
    for split, count in zip(SPLITS, spec.split, strict=True):
        for local in range(count):
            entries.append(
                {
                    "index": index,
                    "split": split,
                    "split_index": local,
                    "path": f"{split}/{index:0{digits}d}",
                    "seed": sample_seed(spec.seed, index),
                    "status": "pending",
                }
            )
            index += 1
    return entries


# ------------------------------------------------------------------------------------------ configuration
def _resolve_quality(name: str) -> dict[str, Any]:
    from render.scene.quality import load_quality

    return to_dict(load_quality(name))


def resolve_spec(spec: DatasetSpec) -> dict[str, Any]:
    """The dataset's resolved configuration as written into the manifest.

    Raises:
        UserError: a preset that is not found, or any of its tables with a bad key or value (one line), checked
            here so that nothing is written for a configuration that cannot render.
    """
    from render.rig import load_rig
    from render.sample_worker import load_scene_tables

    scene_path = resolve_preset(spec.scene).resolve()
    rig = load_rig(spec.rig)
    load_scene_tables(scene_path)
    return {
        "scene": {"path": str(scene_path), "resolved": load_toml(scene_path)},
        "rig": {"name": spec.rig, "resolved": to_dict(rig)},
        "quality": {"name": spec.quality, "resolved": _resolve_quality(spec.quality)},
        "n": spec.n,
        "split": dict(zip(SPLITS, spec.split, strict=True)),
        "seed": spec.seed,
        "formats": list(spec.formats),
        "kitti_grey": spec.kitti_grey,
        "keep_meshes": spec.keep_meshes,
    }


def config_identity(config: dict[str, Any]) -> dict[str, Any]:
    """The parts of the config that decide the files (the scene's content, not where the file lies)."""
    ident = dict(config)
    ident["scene"] = config["scene"]["resolved"]
    return ident
