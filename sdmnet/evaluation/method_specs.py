"""Method specs, as ``sdmnet compare --method`` and :mod:`sdmnet.api` take them: ``[NAME=]KIND[:VALUE]``.

``ckpt:RUN`` (an SDMNet run folder or ``ckpt.pt``; ``ckpt:RUN,KEY=VALUE,...`` sets that checkpoint's own inference
options, :data:`sdmnet.config.INFERENCE_OPTIONS`, over the command's: ``nofusion=ckpt:RUN,view_fusion=off`` beside
``ckpt:RUN`` scores one run both ways in one comparison), ``sgbm`` (tuned on ``DATA/val``, never on the scored split;
stored parameters reused only while ``DATA/val``'s content hash is the one they were tuned on),
``sgbm:PARAMS.json`` (used as asked; its ``tuning`` record says ``tuned_on_hash`` and whether it is that of
``DATA/val``, ``tuned_on_matches``, with one warning line when not),
``predictions:DIR`` (a folder of a user's disparities, :mod:`sdmnet.evaluation.prediction_folder`).

Also the methods of one ``sdmnet compare`` (:func:`comparison_methods`: the runs, SGBM, then each spec), made in the
order :func:`build_checked` gives so that the checkpoints' seen-in-training check (:func:`check_before_scoring`,
:func:`sdmnet.evaluation.scoring.check_unseen`) runs before SGBM tunes and stores its parameters: a comparison
refused for seen pairs tunes and writes nothing.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

from sdmnet.config import INFERENCE_OPTIONS
from sdmnet.data.pairs import find_pairs
from sdmnet.evaluation.methods import EvalError, load_checkpoint_method
from sdmnet.evaluation.prediction_folder import PredictionFolder
from sdmnet.evaluation.scoring import check_unseen, is_checkpoint_method, scored_records

KINDS = ("ckpt", "sgbm", "predictions")
# Characters a method name may not hold: it names the folder OUT/methods/NAME and a cell of comparison.md.
NAME_FORBIDDEN = ("/", "\\", "|", "\n", "\r", "\x00")
SPEC_FORMS = "[NAME=]ckpt:RUN[,KEY=VALUE...], [NAME=]sgbm, [NAME=]sgbm:PARAMS.json or [NAME=]predictions:DIR"


def parse_spec(spec: str) -> tuple[str | None, str, str | None]:
    """``[NAME=]KIND[:VALUE]`` as ``(name or None, kind, value or None)``; one line for a bad spec. A name holds
    no ``:``, so in ``ckpt:RUN,view_fusion=off`` the ``=`` is the option's."""
    name, sep, rest = spec.partition("=")
    if not sep or ":" in name:
        name, rest = None, spec
    kind, _, value = rest.partition(":")
    kind = {"checkpoint": "ckpt", "pred": "predictions"}.get(kind, kind)
    if kind not in KINDS or (name is not None and not name) or (kind != "sgbm" and not value):
        raise EvalError(f"--method {spec!r}: expected {SPEC_FORMS}")
    if name is not None:
        check_method_name(name, f"--method {spec!r}")
    return name, kind, value or None


def check_method_name(name: str, where: str = "method") -> str:
    """``name`` if it can name a method's folder under ``OUT/methods/`` and a table cell; else one line.

    A name with a path separator or ``..`` would write the method's files outside ``OUT`` (``../x``) or in a
    folder of another method; ``|`` and line breaks would break comparison.md's table.
    """
    if not name.strip() or name in (".", "..") or any(c in name for c in NAME_FORBIDDEN):
        raise EvalError(
            f"{where}: method name {name!r} cannot name a folder under OUT/methods/; allowed: a non-empty name "
            "without / \\ | or line breaks, other than . and .."
        )
    return name


def method_from_spec(
    spec: str,
    *,
    data: str | Path,
    fmt: str | None = None,
    out: str | Path = ".",
    device: str = "cpu",
    sgbm_params: str | Path | None = None,
    name: str | None = None,
    split: str = "test",
    tune_data: str | Path | None = None,
    store_with_data: bool = False,
    inference: Mapping[str, str] | None = None,
) -> Callable:
    """The method a ``--method`` spec names (see :data:`SPEC_FORMS`).

    Args:
        spec: ``[NAME=]ckpt:RUN``, ``[NAME=]sgbm``, ``[NAME=]sgbm:PARAMS.json`` or ``[NAME=]predictions:DIR``.
        data: the dataset (SGBM is tuned on samples of it that ``split`` does not hold,
            :func:`sdmnet.evaluation.sgbm.sgbm_for_split`).
        fmt: the dataset format, or None to detect it.
        out: where tuned SGBM parameters go (``out/sgbm_params.json``).
        device: torch device of a checkpoint.
        sgbm_params: parameter JSON for plain ``sgbm`` (refused if tuned on a scored sample).
        name: a name that overrides the spec's.
        split: the scored split (SGBM never tunes on it).
        tune_data: a folder to tune plain ``sgbm`` on instead of ``DATA/val``.
        store_with_data: store tuned parameters as ``DATA/sgbm_params.json`` instead of under ``out``.
        inference: a checkpoint's inference options (``precision``, ``border_fill``, ``view_fusion`` of
            ``sdmnet.evaluation.inference.load_predictor``; missing: the run's own). A ``ckpt:RUN,KEY=VALUE`` spec's
            own options (:func:`checkpoint_spec`) take precedence.
    """
    spec_name, kind, value = parse_spec(spec)
    name = name or spec_name
    if kind == "ckpt":
        run, own = checkpoint_spec(value, spec)
        return load_checkpoint_method(run, device, name, {**(inference or {}), **own})
    if kind == "predictions":
        return PredictionFolder(value, name)
    from sdmnet.evaluation.sgbm import sgbm_for_split

    matcher = sgbm_for_split(
        data,
        split,
        fmt,
        out=out,
        params_file=value or sgbm_params,
        tune_data=None if value else tune_data,
        store_with_data=store_with_data,
    )
    if name:
        matcher.name = name
    return matcher


def checkpoint_spec(value: str, spec: str | None = None) -> tuple[str, dict[str, str]]:
    """A ``ckpt:`` spec's value ``RUN[,KEY=VALUE...]`` as ``(RUN, {KEY: VALUE})``, KEY one of
    :data:`sdmnet.config.INFERENCE_OPTIONS` (each once); one line naming the spec otherwise. A value that is an
    existing path as a whole is that path, commas and all. The values are checked where the checkpoint loads
    (:func:`sdmnet.evaluation.inference.load_predictor`)."""
    if "," not in value or Path(value).exists():
        return value, {}
    run, *pieces = value.split(",")
    options: dict[str, str] = {}
    for piece in pieces:
        key, sep, option = piece.partition("=")
        if not sep or key not in INFERENCE_OPTIONS or not option or key in options:
            allowed = ", ".join(f"{k}=VALUE" for k in INFERENCE_OPTIONS)
            why = f"{piece!r} is no checkpoint option; allowed, each once: {allowed}"
            raise EvalError(f"--method {spec or value!r}: {why}")
        options[key] = option
    return run, options


def predictions_spec(value: str) -> str:
    """``--predictions NAME=DIR`` (or ``DIR``, named after the folder) as the method spec ``NAME=predictions:DIR``."""
    name, sep, folder = value.partition("=")
    return f"{name}=predictions:{folder}" if sep else f"predictions:{value}"


def check_before_scoring(
    data: str | Path,
    split: str,
    methods: Sequence[Callable],
    *,
    fmt: str | None = None,
    limit: int | None = None,
    skip_bad: bool = False,
    allow_seen: bool = False,
) -> None:
    """:func:`sdmnet.evaluation.scoring.check_unseen` for the checkpoint methods among ``methods``, before the
    others are built (SGBM tunes and stores its parameters): a refusal leaves nothing behind."""
    if not any(is_checkpoint_method(m) for m in methods):
        return
    found = find_pairs(data, split, fmt, skip_bad=skip_bad, whole=False)
    records = scored_records(found.pairs[:limit], found.split)
    check_unseen(
        methods, records, held_out=found.held_out, allow_seen=allow_seen, data=str(data), split=split, warn=False
    )


def build_checked(makers: Sequence[tuple[bool, Callable[[], Callable]]], check: Callable[[list], None]) -> list:
    """The methods of ``makers`` (``(tunes, make)`` each) in their order: first every one that does not tune, then
    ``check`` on those, then the tuning ones (whose making writes files)."""
    made: dict[int, Callable] = {i: make() for i, (tunes, make) in enumerate(makers) if not tunes}
    check(list(made.values()))
    made.update({i: make() for i, (tunes, make) in enumerate(makers) if tunes})
    return [made[i] for i in range(len(makers))]


def comparison_methods(
    data: str | Path,
    split: str,
    out: str | Path,
    *,
    runs: Sequence[str | Path] = (),
    sgbm: bool = False,
    specs: Sequence[str] = (),
    fmt: str | None = None,
    device: str = "cpu",
    inference: Mapping[str, str] | None = None,
    sgbm_params: str | Path | None = None,
    tune_data: str | Path | None = None,
    store_with_data: bool = False,
    skip_bad: bool = False,
    limit: int | None = None,
    allow_seen: bool = False,
) -> list[Callable]:
    """The methods of one comparison, in table order: the runs, then SGBM, then each ``NAME=KIND:VALUE`` spec.

    The checkpoints are loaded and checked first (:func:`check_before_scoring`), SGBM tuned after: a comparison
    refused for seen pairs tunes and writes nothing.

    Args:
        data: the dataset folder (SGBM is tuned on its val split, never on ``split``).
        split: the split to score.
        out: the output folder (where tuned SGBM parameters are stored unless ``store_with_data``).
        runs: SDMNet run folders or checkpoint files.
        sgbm: add OpenCV SGBM after the runs.
        specs: named methods (:func:`sdmnet.evaluation.method_specs.method_from_spec`).
        fmt: the dataset format, or None to detect it.
        device: torch device of the checkpoints.
        inference: the checkpoints' inference options (:func:`method_from_spec`).
        sgbm_params: an SGBM parameter JSON to use as it is (None: tuned).
        tune_data: tune SGBM on this folder instead.
        store_with_data: store tuned parameters as ``DATA/sgbm_params.json``.
        skip_bad: leave out pairs that cannot be read while tuning.
        limit: the number of scored samples (the first ones), for the check.
        allow_seen: let checkpoints score pairs they trained on, or a folder without split folders.
    """
    from sdmnet.evaluation.sgbm import sgbm_for_split

    makers: list[tuple[bool, Callable[[], Callable]]] = [
        (False, lambda run=run: load_checkpoint_method(run, device, inference=inference)) for run in runs
    ]
    if sgbm:
        options = {
            "params_file": sgbm_params,
            "tune_data": tune_data,
            "store_with_data": store_with_data,
            "skip_bad": skip_bad,
        }
        makers.append((True, lambda: sgbm_for_split(data, split, fmt, out=out, **options)))
    for spec in specs:
        tunes = parse_spec(spec)[1] == "sgbm"
        makers.append(
            (
                tunes,
                lambda spec=spec: method_from_spec(
                    spec,
                    data=data,
                    fmt=fmt,
                    out=out,
                    device=device,
                    inference=inference,
                    sgbm_params=sgbm_params,
                    split=split,
                    tune_data=tune_data,
                    store_with_data=store_with_data,
                ),
            )
        )
    checks = {"fmt": fmt, "limit": limit, "skip_bad": skip_bad, "allow_seen": allow_seen}
    return build_checked(makers, lambda made: check_before_scoring(data, split, made, **checks))


__all__ = [
    "KINDS",
    "SPEC_FORMS",
    "build_checked",
    "check_before_scoring",
    "checkpoint_spec",
    "comparison_methods",
    "method_from_spec",
    "parse_spec",
    "predictions_spec",
]
