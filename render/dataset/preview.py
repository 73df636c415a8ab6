"""A contact sheet of a dataset: a few samples side by side, to look at before training on them.

One row per sample: left image, right image, left disparity in colour (turbo colormap over one range shared
by the whole sheet, black = no label), vessel mask (each vessel id its own colour), occlusion mask (white
visible in both views, grey occluded in the right view, black no label). A colour scale bar with its
disparity values in px runs along the bottom. OpenCV draws everything (no matplotlib).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from phantom.common.config import DatasetError, UserError, is_count
from phantom.common.files import given_path
from render.formats import image_to_float, load_sample, png_text, read_manifest, read_png, write_png
from render.formats.colour import colorize_disparity
from render.formats.manifest import check_dataset_folder, sample_folder

COLUMNS = ("left", "right", "disparity", "vessels", "occlusion")
HEADER_PX = 22
LABEL_PX = 90
BAR_PX = 44
GAP_PX = 4
MIN_TILE_WIDTH = 192
SHEET_TEXT = {"Software": "vein-factory preview"}  # stored in the sheet, so a rerun knows its own earlier sheet


@dataclass
class SheetLayout:
    """Where each tile lies on the sheet: ``tiles[(row, column)] = (top, left)`` in px, tile size, range."""

    tile_height: int
    tile_width: int
    scale: int
    disparity_range: tuple[float, float]
    samples: list[str]
    tiles: dict[tuple[int, int], tuple[int, int]] = field(default_factory=dict)
    bar: tuple[int, int, int] = (0, 0, 0)  # top, left, width of the colour bar


def colorize_ids(ids: np.ndarray) -> np.ndarray:
    """(H, W) integer ids as RGB uint8: 0 black, each id > 0 a bright colour of its own (golden-angle hues)."""
    import cv2

    ids = np.asarray(ids).astype(np.int64)
    hue = ((ids * 0.618034) % 1.0 * 179).astype(np.uint8)
    hsv = np.stack([hue, np.full_like(hue, 200), np.where(ids > 0, 255, 0).astype(np.uint8)], axis=-1)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)


def _grey(image: np.ndarray) -> np.ndarray:
    grey = (
        np.clip(np.rint(image_to_float(image) * 255.0), 0, 255).astype(np.uint8) if image.dtype != np.uint8 else image
    )
    return np.repeat(grey[..., None], 3, axis=2)


def _text(sheet: np.ndarray, text: str, origin: tuple[int, int], scale: float = 0.42) -> None:
    import cv2

    cv2.putText(sheet, text, origin, cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)


def pick_samples(root: Path, count: int) -> list[Path]:
    """Up to ``count`` finished samples spread evenly over the dataset (manifest order)."""
    done = [e for e in read_manifest(root / "manifest.json")["samples"] if e.get("status") == "done"]
    if not done:
        return []
    picks = np.unique(np.linspace(0, len(done) - 1, min(count, len(done))).round().astype(int))
    return [sample_folder(root, done[i]) for i in picks]


def contact_sheet(folders: list[Path]) -> tuple[np.ndarray, SheetLayout]:
    """Draw the contact sheet of the given sample folders.

    Returns:
        the sheet as (H, W, 3) RGB uint8, and its :class:`SheetLayout`.

    Raises:
        DatasetError: no folder given (a sheet of no row has no size).
    """
    import cv2

    if not folders:
        raise DatasetError("contact_sheet: no sample folder given; allowed: one or more sample folders")
    samples = [load_sample(f) for f in folders]
    height, width = samples[0].im0.shape
    scale = max(1, -(-MIN_TILE_WIDTH // width))
    th, tw = height * scale, width * scale
    finite = [s.disp0[np.isfinite(s.disp0)] for s in samples if s.disp0 is not None]
    finite = [f for f in finite if f.size]
    lo = float(min(f.min() for f in finite)) if finite else 0.0
    hi = float(max(f.max() for f in finite)) if finite else 1.0
    sheet_w = LABEL_PX + len(COLUMNS) * (tw + GAP_PX)
    sheet_h = HEADER_PX + len(samples) * (th + GAP_PX) + BAR_PX
    sheet = np.zeros((sheet_h, sheet_w, 3), np.uint8)
    layout = SheetLayout(th, tw, scale, (lo, hi), [str(f) for f in folders])
    for c, title in enumerate(COLUMNS):
        _text(sheet, title, (LABEL_PX + c * (tw + GAP_PX) + 4, HEADER_PX - 7))
    for r, sample in enumerate(samples):
        top = HEADER_PX + r * (th + GAP_PX)
        _text(sheet, Path(sample.path).parent.name + "/" + Path(sample.path).name, (4, top + 14), 0.38)
        blank = np.zeros((height, width), np.uint8)
        tiles = (
            _grey(sample.im0),
            _grey(sample.im1),
            colorize_disparity(sample.disp0, lo, hi) if sample.disp0 is not None else _grey(blank),
            colorize_ids(sample.vessel0) if sample.vessel0 is not None else _grey(blank),
            _grey(sample.mask0nocc) if sample.mask0nocc is not None else _grey(blank),
        )
        for c, tile in enumerate(tiles):
            left = LABEL_PX + c * (tw + GAP_PX)
            sheet[top : top + th, left : left + tw] = cv2.resize(tile, (tw, th), interpolation=cv2.INTER_NEAREST)
            layout.tiles[(r, c)] = (top, left)
    bar_top = HEADER_PX + len(samples) * (th + GAP_PX) + 4
    bar_left, bar_w = LABEL_PX, len(COLUMNS) * (tw + GAP_PX) - GAP_PX
    ramp = np.linspace(lo, hi, bar_w)[None, :].repeat(12, axis=0)
    sheet[bar_top : bar_top + 12, bar_left : bar_left + bar_w] = colorize_disparity(ramp, lo, hi)
    layout.bar = (bar_top, bar_left, bar_w)
    _text(sheet, "disparity px", (4, bar_top + 10), 0.38)
    for frac in (0.0, 0.25, 0.5, 0.75, 1.0):
        x = bar_left + round(frac * (bar_w - 1))
        sheet[bar_top + 12 : bar_top + 17, x] = 255
        label = f"{lo + frac * (hi - lo):.2f}"
        (text_w, _), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.38, 1)
        _text(sheet, label, (min(max(x - text_w // 2, 0), sheet_w - text_w - 2), bar_top + 30), 0.38)
    return sheet, layout


def check_sheet_path(out: str | Path, what: str = "out") -> Path:
    """``out`` as a Path if it can name a contact sheet, else one line: a value that is not a path, the empty string,
    or a suffix other than ``.png`` (the sheet's bytes are PNG, which a ``.jpg`` name would misstate)."""
    path = given_path(out, what, "a path ending in .png")
    if path.suffix.lower() != ".png":
        raise DatasetError(f"{what} {out}: the contact sheet is a PNG image; allowed: a path ending in .png")
    return path


def write_preview(root: str | Path, out: str | Path, count: int = 4) -> SheetLayout:
    """Write the contact sheet of up to ``count`` samples of the dataset ``root`` as a PNG at ``out``.

    ``count`` must be an integer >= 1 and ``out`` a ``.png`` path (:func:`check_sheet_path`), checked before any
    sample is read: ``count=-1`` or ``2.5`` failed inside numpy.
    """
    root = check_dataset_folder(root)
    if not is_count(count, 1):
        raise DatasetError(f"count = {count!r}: allowed: an integer >= 1 (the samples on the sheet)")
    out = check_sheet_path(out)
    folders = pick_samples(root, count)
    if not folders:
        raise DatasetError(f"{root}: no finished sample to preview")
    sheet, layout = contact_sheet(folders)
    write_png(out, sheet, text=SHEET_TEXT)
    return layout


def is_sheet(path: Path) -> bool:
    """Whether ``path`` is a contact sheet this module wrote, which a rerun may replace: one with its ``tEXt``
    chunk, or one written before the sheet carried it (:func:`is_untagged_sheet`), so that a rerun of the main job
    in an older output folder goes on."""
    return png_text(path).get("Software") == SHEET_TEXT["Software"] or is_untagged_sheet(path)


def is_untagged_sheet(path: Path) -> bool:
    """Whether ``path`` is an RGB PNG laid out as a sheet: ``LABEL_PX + 5 (w + GAP_PX)`` px wide for a tile width
    ``w >= MIN_TILE_WIDTH``, and black in every gap column between the tiles, below the titles and above the bar
    (what no photograph or figure of another program is)."""
    try:
        image = read_png(path)
    except UserError:
        return False
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[0] <= HEADER_PX + BAR_PX:
        return False
    span, columns = image.shape[1] - LABEL_PX, len(COLUMNS)
    tile = span // columns - GAP_PX
    if span % columns or tile < MIN_TILE_WIDTH:
        return False
    body = image[HEADER_PX:-BAR_PX]
    gaps = [
        body[:, LABEL_PX + c * (tile + GAP_PX) + tile : LABEL_PX + (c + 1) * (tile + GAP_PX)]
        for c in range(columns - 1)
    ]
    return not any(gap.any() for gap in gaps)


__all__ = [
    "COLUMNS",
    "SHEET_TEXT",
    "SheetLayout",
    "check_sheet_path",
    "colorize_disparity",
    "colorize_ids",
    "contact_sheet",
    "is_sheet",
    "is_untagged_sheet",
    "pick_samples",
    "write_preview",
]
