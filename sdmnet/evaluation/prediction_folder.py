"""A folder of disparities that a user already has, scored like any other method (``sdmnet eval --predictions``).

One left-view disparity per sample of the split, matched to the samples by name, in any of these forms:

- ``DIR/NAME/disp0.pfm`` (Middlebury style, one folder per sample; also ``DIR/NAME/disp0TAG.pfm`` as the
  Middlebury SDK writes it, when it is the only ``disp0*.pfm`` there),
- ``DIR/NAME.pfm``,
- ``DIR/NAME.png``: a KITTI submission PNG, uint16 grey, ``disparity * 256``, 0 = no prediction,
- ``DIR/NAME.npy``: an (H, W) float array.

``NAME`` is the sample's name in the split (our folders ``00004``; KITTI frames ``000000_10``, the image's file
name). PFM and ``.npy`` use inf or nan for pixels without a prediction; like KITTI's devkit, such pixels are
filled by background interpolation before scoring and counted in ``density_pct``.

Optional uncertainty: ``DIR/NAME/unc0.pfm`` beside ``DIR/NAME/disp0.pfm``, an (H, W) map of the same size,
larger = less sure, read as a spread in px (a standard deviation, for the coverage of its intervals); it is scored
by :mod:`sdmnet.evaluation.confidence` (sparsification, AUSE, AURG). A folder holds the scored split only, so its
intervals are not calibrated on val: their coverage is that of the Gaussian reading of the map.

Optional timing, seconds per sample (for the ``s / pair`` column, labelled ``reported by FILE``: they are the
folder's figures, measured however its maker measured them, not timed here):

- ``DIR/timings.json``: a JSON object ``{"NAME": seconds, ...}`` (or any file given as ``timings=``),
- Middlebury's ``DIR/NAME/timeTAG.txt`` (or ``time.txt``): one number, seconds.

The folder holds only left-view disparities, so the reconstruction scores (SSIM, L1) of a prediction folder cover
the left view only (``ssim_left``/``l1_left``; ``right_view`` is False in the method's config).

Every problem is one line naming the file: a missing prediction, an extra one (a name that is not a sample of the
split), two forms for one sample, an unreadable file, a wrong size, a disparity of the image's width or more
(a map in x 16 or x 256 fixed point, not px), a bad timing file.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from render.formats import FormatError, read_pfm
from render.formats.kitti import read_kitti_disparity
from sdmnet.data.readers import EvalSample
from sdmnet.evaluation.methods import EvalError, check_span
from sdmnet.evaluation.uncertainty import check_spread

SUFFIXES = (".pfm", ".png", ".npy")
SUFFIX_FORMS = ".pfm (px), .png (KITTI uint16, disparity x 256) or .npy (an (H, W) float array in px)"
FORMS = "NAME/disp0.pfm, NAME.pfm, NAME.png (KITTI uint16 / 256) or NAME.npy"
TIMINGS_FILE = "timings.json"
UNCERTAINTY_FILE = "unc0.pfm"
UNCERTAINTY_DEFINITION = (
    "the folder's own per-pixel uncertainty, NAME/unc0.pfm beside NAME/disp0.pfm: larger = less sure, read as a "
    "spread in px (a standard deviation) for the intervals"
)
UNCERTAINTY_MEASURES = {"uncertainty": UNCERTAINTY_DEFINITION}
MIDDLEBURY_TIMES = "Middlebury NAME/time*.txt"


def _sample_folder_file(folder: Path) -> Path | None:
    """The one ``disp0*.pfm`` of a per-sample folder (``disp0.pfm`` first), None if there is none."""
    exact = folder / "disp0.pfm"
    if exact.is_file():
        return exact
    found = sorted(folder.glob("disp0*.pfm"))
    if len(found) > 1:
        raise EvalError(f"{folder}: {len(found)} disparity files ({', '.join(p.name for p in found)}); keep one")
    return found[0] if found else None


def prediction_files(folder: Path) -> dict[str, Path]:
    """Every prediction in ``folder`` by sample name (see the module docstring); one line for two forms of one name."""
    found: dict[str, Path] = {}
    for entry in sorted(folder.iterdir()):
        if entry.name.startswith("."):
            continue
        if entry.is_dir():
            path = _sample_folder_file(entry)
            name = entry.name
        elif entry.suffix.lower() in SUFFIXES:
            path, name = entry, entry.stem
        else:
            continue
        if path is None:
            continue
        if name in found:
            first = found[name].relative_to(folder)
            raise EvalError(f"{folder}: sample {name} has two predictions, {first} and {entry.name}; keep one")
        found[name] = path
    return found


def read_prediction(path: str | Path, *, disparity: bool = True) -> np.ndarray:
    """One prediction file as (H, W) float32 px, non-finite where there is none; one line if it is unreadable, or,
    for a ``disparity`` (not an uncertainty map), if it reaches the map's width (:func:`check_span`: a map in x 16
    or x 256 fixed point scored an MAE of thousands of px without a word)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:  # np.load took any other file, and said a text file "contains pickled data"
        raise EvalError(f"{path}: {suffix or 'no suffix'!r} is not a prediction format; allowed: {SUFFIX_FORMS}")
    try:
        if suffix == ".pfm":
            disp = read_pfm(path)
        elif suffix == ".png":
            disp = read_kitti_disparity(path)
        else:
            disp = np.load(path, allow_pickle=False)
    except FormatError as exc:
        raise EvalError(f"unreadable prediction: {exc}") from None
    except (OSError, ValueError) as exc:
        raise EvalError(f"{path}: unreadable prediction ({str(exc).splitlines()[0]})") from None
    if disp.ndim != 2 or not np.issubdtype(disp.dtype, np.number):
        raise EvalError(f"{path}: a prediction must be an (H, W) disparity map, got {disp.dtype} {disp.shape}")
    disp = np.asarray(disp, dtype=np.float32)
    return check_span(disp, str(path)) if disparity else disp


def check_not_a_run(folder: Path) -> None:
    """One line where a path given as a prediction folder is a file or a training run's folder (``ckpt.pt``): a
    checkpoint was said to be "not found", and a run folder's ``loss_curve.png`` an extra prediction."""
    spec = f"'ckpt:{folder}' (a method of sdmnet compare or of the Python API; sdmnet eval --checkpoint {folder})"
    if folder.is_file():
        hint = f"; to score the checkpoint give {spec}" if folder.suffix == ".pt" else ""
        raise EvalError(f"{folder}: is a file, not a prediction folder{hint}; allowed: a folder of {FORMS}")
    if (folder / "ckpt.pt").is_file():
        raise EvalError(
            f"{folder}: holds ckpt.pt, a training run's folder, not a prediction folder; to score its checkpoint "
            f"give {spec}"
        )


def _seconds(value: object, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
        raise EvalError(f"{where}: seconds must be a number >= 0, got {value!r}")
    return float(value)


def read_timings_json(path: Path) -> dict[str, float]:
    """``{"NAME": seconds}`` from a JSON object; one line if it is not one."""
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise EvalError(f"{path}: timing file not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise EvalError(f"{path}: unreadable timing file ({exc})") from None
    if not isinstance(doc, dict):
        raise EvalError(f'{path}: timing file must be a JSON object {{"NAME": seconds, ...}}')
    return {str(k): _seconds(v, f"{path}: {k}") for k, v in doc.items()}


def read_time_txt(path: Path) -> float:
    """Middlebury's ``timeTAG.txt``: one number, seconds."""
    text = path.read_text().strip()
    try:
        value = float(text)
    except ValueError:
        raise EvalError(f"{path}: a Middlebury time file holds one number (seconds), got {text[:40]!r}") from None
    return _seconds(value, str(path))


class PredictionFolder:
    """A prediction folder as a method: ``predict_sample(sample)`` reads the sample's file instead of running.

    Attributes:
        name: the method's name (default: the folder's name).
        folder: the prediction folder.
        files: ``{sample name: prediction file}``.
        timings: ``{sample name: seconds}`` from the timing file(s), empty without one.
        timing: what its seconds are: ``reported by FILE`` (or the Middlebury files), ``none (no timing file)``.
        uncertainty_measures: ``{"uncertainty": definition}`` (scored where a sample has ``unc0.pfm``).
        interval_measures: ``("uncertainty",)``.
        config: what ``metrics.json`` records as ``method_config``.
    """

    uncertainty_measures = UNCERTAINTY_MEASURES
    interval_measures = ("uncertainty",)

    def __init__(self, folder: str | Path, name: str | None = None, timings: str | Path | None = None) -> None:
        """Find the predictions and the timing file; one line if the folder or the timing file is unusable.

        Args:
            folder: the prediction folder.
            name: the method's name; default the folder's name.
            timings: a JSON file ``{"NAME": seconds}``; default ``DIR/timings.json`` or Middlebury's
                ``DIR/NAME/time*.txt`` where present.
        """
        self.folder = Path(folder)
        check_not_a_run(self.folder)
        if not self.folder.is_dir():
            raise EvalError(f"{self.folder}: prediction folder not found")
        self.name = name or self.folder.resolve().name
        self.files = prediction_files(self.folder)
        if not self.files:
            raise EvalError(f"{self.folder}: no predictions found (looked for {FORMS})")
        self.timings, self.timing_source = self._find_timings(timings)
        self.timing = self._timing_label()
        self.config = {
            "predictions": str(self.folder),
            "forms": sorted({self._form(p) for p in self.files.values()}),
            "timings": self.timing_source,
            "right_view": False,
        }

    def _timing_label(self) -> str:
        """What the ``s / pair`` column shows for this folder (:func:`sdmnet.evaluation.scoring.timing_label`)."""
        if not self.timing_source:
            return "none (no timing file)"
        if self.timing_source == MIDDLEBURY_TIMES:
            return f"reported by {self.folder}/NAME/time*.txt (Middlebury)"
        return f"reported by {self.timing_source}"

    def _form(self, path: Path) -> str:
        if path.parent != self.folder:
            return "NAME/disp0.pfm"
        return {".pfm": "NAME.pfm", ".png": "NAME.png (KITTI uint16 / 256)", ".npy": "NAME.npy"}[path.suffix.lower()]

    def _find_timings(self, timings: str | Path | None) -> tuple[dict[str, float], str | None]:
        if timings is not None:
            return read_timings_json(Path(timings)), str(timings)
        if (self.folder / TIMINGS_FILE).is_file():
            return read_timings_json(self.folder / TIMINGS_FILE), str(self.folder / TIMINGS_FILE)
        out = {}
        for name, path in self.files.items():
            if path.parent == self.folder:
                continue
            times = sorted(path.parent.glob("time*.txt"))
            if len(times) > 1:
                listed = ", ".join(p.name for p in times)
                raise EvalError(f"{path.parent}: {len(times)} time files ({listed}); keep one")
            if times:
                out[name] = read_time_txt(times[0])
        return out, (MIDDLEBURY_TIMES if out else None)

    def check(self, names: Sequence[str], scored: Sequence[str] | None = None) -> None:
        """One line for a prediction of a name outside the split, or a scored sample without a prediction.

        Args:
            names: every sample name of the split (a prediction for any other name is an extra file).
            scored: the names actually scored (``--limit``); default all of ``names``.

        Also one line where some scored samples have an ``unc0.pfm`` and others do not.
        """
        known = set(names)
        extra = [n for n in self.files if n not in known]
        if extra:
            shown = ", ".join(sorted(known)[:4]) + (", ..." if len(known) > 4 else "")
            raise EvalError(
                f"{self.files[extra[0]]}: extra prediction, '{extra[0]}' is not a sample of the split "
                f"({len(extra)} such file(s); the split holds {len(known)}: {shown})"
            )
        wanted = names if scored is None else scored
        missing = [n for n in wanted if n not in self.files]
        if missing:
            raise EvalError(
                f"{self.folder}: no prediction for sample {missing[0]} ({len(missing)} missing; "
                f"expected {FORMS.replace('NAME', missing[0])})"
            )
        late = [n for n in wanted if self.timings and n not in self.timings]
        if late:
            raise EvalError(f"{self.timing_source}: no time for sample {late[0]} ({len(late)} missing)")
        with_unc = {n: self._spread_file(self.files[n]) is not None for n in wanted}
        if any(with_unc.values()) and not all(with_unc.values()):  # scored on some samples would read as on all
            lacking = [n for n, has in with_unc.items() if not has]
            raise EvalError(
                f"{self.folder}: {UNCERTAINTY_FILE} for {len(with_unc) - len(lacking)} of the {len(with_unc)} scored "
                f"samples, none for {lacking[0]} ({len(lacking)} lacking); allowed: one beside every "
                "NAME/disp0.pfm, or none"
            )

    def predict_sample(self, sample: EvalSample) -> tuple[np.ndarray, None, float | None, dict[str, np.ndarray]]:
        """The sample's left-view disparity read from its file, no right view, its seconds (None if untimed) and
        ``{"uncertainty": map}`` where the sample's folder holds an ``unc0.pfm`` (else ``{}``)."""
        path = self.files.get(sample.name)
        if path is None:
            raise EvalError(f"{self.folder}: no prediction for sample {sample.name} (expected {FORMS})")
        disp = self._sized(read_prediction(path), path, sample)
        unc_path = self._spread_file(path)
        maps = {}
        if unc_path is not None:
            spread = self._sized(read_prediction(unc_path, disparity=False), unc_path, sample, "uncertainty map")
            maps["uncertainty"] = check_spread(spread, disp, unc_path, EvalError)
        return disp, None, self.timings.get(sample.name), maps

    def _spread_file(self, prediction: Path) -> Path | None:
        """``NAME/unc0.pfm`` beside a ``NAME/disp0.pfm`` prediction, where there is one."""
        unc = prediction.parent / UNCERTAINTY_FILE
        return unc if prediction.parent != self.folder and unc.is_file() else None

    @staticmethod
    def _sized(image: np.ndarray, path: Path, sample: EvalSample, kind: str = "prediction") -> np.ndarray:
        """``image`` if it has the sample's size, else one line naming the file."""
        if image.shape != sample.left.shape:
            h, w = image.shape
            raise EvalError(
                f"{path}: {kind} is {w}x{h} px but sample {sample.name}'s images are "
                f"{sample.left.shape[1]}x{sample.left.shape[0]} (W x H)"
            )
        return image


__all__ = [
    "FORMS",
    "SUFFIX_FORMS",
    "PredictionFolder",
    "check_not_a_run",
    "prediction_files",
    "read_prediction",
    "read_time_txt",
    "read_timings_json",
]
