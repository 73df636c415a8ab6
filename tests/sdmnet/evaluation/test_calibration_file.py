"""``read_calibration``: a damaged ``calibration.json`` (wrong types, levels out of (0, 1), NaN, negative or
unusable 95 % scales) is refused in one line naming the file and the key path; a sound one, with null scales where
a level had too few val pixels, is read as written."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any

import pytest

from sdmnet.evaluation.calibration import read_calibration
from sdmnet.evaluation.methods import EvalError

LEVELS = {"0.5": 1.1, "0.68": 1.3, "0.95": 1.8, "0.99": None}  # 0.99: too few val pixels, written as null


def sound() -> dict[str, Any]:
    """A calibration.json as eval writes it (method, fitted, scales, mask_scales, procedure)."""
    return {
        "method": "run",
        "fitted": True,
        "split": "val",
        "pairs": [{"name": "00001", "split": "val", "sha256": "0" * 64}],
        "pixels": {"all": 2048, "nocc": 1817, "vessel": 600},
        "scales": {"spread_lr": dict(LEVELS), "spread": dict(LEVELS)},
        "mask_scales": {"spread_lr": {"nocc": dict(LEVELS), "vessel": {**LEVELS, "0.95": 0.6}}, "spread": {}},
        "procedure": "split conformal",
    }


def write(path: Path, doc: Any) -> Path:
    path.write_text(json.dumps(doc))  # allow_nan: NaN and Infinity as Python's json writes (and reads) them
    return path


def test_sound_file_is_read_as_written(tmp_path: Path) -> None:
    doc = sound()
    assert read_calibration(write(tmp_path / "c.json", doc), "spread_lr") == doc
    for key, value in (("mask_scales", None), ("mask_scales", {})):
        assert read_calibration(write(tmp_path / "c.json", {**doc, key: value}), "spread")["scales"] == doc["scales"]
    del doc["mask_scales"]
    assert read_calibration(write(tmp_path / "c.json", doc), "spread_lr") == doc


def set_at(doc: dict, keys: tuple[str, ...], value: Any) -> dict:
    doc = copy.deepcopy(doc)
    inner = doc
    for key in keys[:-1]:
        inner = inner[key]
    inner[keys[-1]] = value
    return doc


ENTRY = "allowed: a number >= 0, or null (too few val pixels)"
S95 = "allowed: a finite number > 0, the 95 % interval's scale (null: too few val pixels to fit one)"


@pytest.mark.parametrize(
    ("keys", "value", "expected"),
    [
        (("mask_scales",), 5, "mask_scales is 5; allowed: an object {measure: {mask: {level: scale}}}"),
        (("mask_scales", "spread_lr"), [2], 'mask_scales["spread_lr"] is [2]; allowed: an object {mask:'),
        (("mask_scales", "spread_lr", "vessel"), "x", 'mask_scales["spread_lr"]["vessel"] is "x"; allowed: an object'),
        (
            ("mask_scales", "spread_lr", "vessel", "0.95"),
            -2,
            f'mask_scales["spread_lr"]["vessel"]["0.95"] is -2; {ENTRY}',
        ),
        (("scales",), [1], "scales is [1]; allowed: an object {measure: {level: scale}}"),
        (("scales", "spread"), 5, 'scales["spread"] is 5; allowed: an object {level: scale}'),
        (("scales", "spread_lr", "0.95"), "x", f'scales["spread_lr"]["0.95"] is "x"; {ENTRY}'),
        (("scales", "spread_lr", "0.95"), [1], f'scales["spread_lr"]["0.95"] is [1]; {ENTRY}'),
        (("scales", "spread_lr", "0.95"), True, f'scales["spread_lr"]["0.95"] is true; {ENTRY}'),
        (("scales", "spread_lr", "0.95"), math.nan, f'scales["spread_lr"]["0.95"] is NaN; {ENTRY}'),
        (("scales", "spread_lr", "0.95"), -1.5, f'scales["spread_lr"]["0.95"] is -1.5; {ENTRY}'),
        (("scales", "spread", "0.5"), -math.inf, f'scales["spread"]["0.5"] is -Infinity; {ENTRY}'),
        (("scales", "spread_lr", "0.95"), None, f'scales["spread_lr"]["0.95"] is null; {S95}'),
        (("scales", "spread_lr", "0.95"), math.inf, f'scales["spread_lr"]["0.95"] is Infinity; {S95}'),
        (("scales", "spread_lr", "0.95"), 0, f'scales["spread_lr"]["0.95"] is 0; {S95}'),
        (
            ("scales", "spread_lr", "abc"),
            1.0,
            'scales["spread_lr"] has level "abc"; allowed: coverage levels in (0, 1)',
        ),
        (
            ("scales", "spread_lr", "1.5"),
            1.0,
            'scales["spread_lr"] has level "1.5"; allowed: coverage levels in (0, 1)',
        ),
        (("fitted",), "yes", 'fitted is "yes"; allowed: true or false'),
    ],
)
def test_damaged_entry_is_one_line(tmp_path: Path, keys: tuple[str, ...], value: Any, expected: str) -> None:
    path = write(tmp_path / "cal.json", set_at(sound(), keys, value))
    with pytest.raises(EvalError) as caught:
        read_calibration(path, "spread_lr")
    message = str(caught.value)
    assert "\n" not in message and message.startswith(f"{path}: {expected}"), message


def test_missing_scales_and_measure(tmp_path: Path) -> None:
    doc = sound()
    with pytest.raises(EvalError, match="no calibration of measure 'entropy' \\(it has: spread_lr, spread\\)"):
        read_calibration(write(tmp_path / "c.json", doc), "entropy")
    del doc["scales"]
    with pytest.raises(EvalError, match="no calibration of measure 'spread_lr' \\(it has no 'scales' entry\\)"):
        read_calibration(write(tmp_path / "c.json", doc), "spread_lr")
    with pytest.raises(EvalError, match="holds no fitted calibration \\(no 'fitted' entry\\)"):
        read_calibration(write(tmp_path / "c.json", {"scales": {}}), "spread_lr")
    with pytest.raises(EvalError, match="holds no fitted calibration \\(not a JSON object\\)"):
        read_calibration(write(tmp_path / "c.json", [1, 2]), "spread_lr")
