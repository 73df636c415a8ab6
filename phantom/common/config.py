"""Frozen, validated configuration dataclasses loaded from TOML presets.

Every component of veinstereo (phantom, rig, renderer, model, training) has one frozen dataclass. Its fields
carry their allowed range in the field metadata (see :func:`param`); :func:`from_table` builds one from a
TOML table, rejecting unknown keys, wrong types and values out of range with a single line that names the
file, the key, the value and what is allowed. :func:`to_dict` gives the resolved configuration back as plain
JSON/TOML types so that it can be written beside every output.

Example:
    >>> from dataclasses import dataclass
    >>> @dataclass(frozen=True)
    ... class Tube:
    ...     diameter_mm: float = param(3.5, gt=0.0, help="tube diameter")
    >>> from_table(Tube, {"diameter_mm": 2.0}, source="demo.toml").diameter_mm
    2.0
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import os
import tomllib
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

from phantom.common.config_types import field_types, type_name, type_problem

T = TypeVar("T")

_META = "veinstereo"


class UserError(Exception):
    """Bad input from the user: the command line prints its one-line message and exits non-zero."""


class ConfigError(UserError, ValueError):
    """A configuration problem, worded as one line for the user (file, key, value, allowed range)."""


class DatasetError(UserError, ValueError):
    """A dataset request or folder that cannot be used, worded as one line."""


def first_difference(old: Any, new: Any, key: str = "") -> tuple[str, Any, Any] | None:
    """The first place, in sorted key order, where two nested dicts differ.

    Args:
        old, new: nested dicts (or plain values) to compare.
        key: the dotted key of ``old`` and ``new`` themselves ("" at the top).

    Returns:
        ``(dotted key, old value, new value)`` of the first difference, or None where they are equal.
    """
    if isinstance(old, dict) and isinstance(new, dict):
        for name in sorted(set(old) | set(new)):
            found = first_difference(old.get(name), new.get(name), f"{key}.{name}" if key else name)
            if found:
                return found
        return None
    return None if old == new else (key, old, new)


def param(
    default: Any = dataclasses.MISSING,
    *,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    choices: tuple[Any, ...] | None = None,
    help: str = "",
    default_factory: Any = dataclasses.MISSING,
) -> Any:
    """A dataclass field with an allowed range or set of choices, checked by :func:`validate`.

    For tuple-valued fields the bounds apply to every element.
    """
    meta = {_META: {"ge": ge, "gt": gt, "le": le, "lt": lt, "choices": choices, "help": help}}
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def allowed_text(field: dataclasses.Field) -> str:
    """Human-readable allowed range of a field, e.g. ``> 0 and <= 10`` or ``one of 'a', 'b'``."""
    rule = field.metadata.get(_META, {})
    if rule.get("choices") is not None:
        return "one of " + ", ".join(repr(c) for c in rule["choices"])
    parts = [
        f"{op} {rule[key]}"
        for key, op in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<="))
        if rule.get(key) is not None
    ]
    return " and ".join(parts) if parts else "any value of the declared type"


def _in_range(value: Any, rule: Mapping[str, Any]) -> bool:
    if rule.get("choices") is not None:
        return value in rule["choices"]
    if not isinstance(value, int | float) or isinstance(value, bool):
        return True
    if isinstance(value, float) and not math.isfinite(value):  # a config built in Python: inf passes "> 0"
        return False
    checks = (
        ("gt", lambda v, b: v > b),
        ("ge", lambda v, b: v >= b),
        ("lt", lambda v, b: v < b),
        ("le", lambda v, b: v <= b),
    )
    return all(rule.get(key) is None or ok(value, rule[key]) for key, ok in checks)


def validate(instance: Any, prefix: str = "") -> None:
    """Check every field of a config dataclass against its annotated type and declared range; raise
    :class:`ConfigError`.

    Call it from ``__post_init__``; nested dataclasses validate themselves when they are constructed. A config
    read from TOML has its types checked as it is converted (:func:`from_table`); the type check here is for one
    built in Python, where ``iterations="5"`` or ``region="no"`` (a true value) would otherwise pass.
    """
    hints = field_types(type(instance))
    for field in dataclasses.fields(instance):
        value = getattr(instance, field.name)
        problem = type_problem(hints[field.name], value)
        if problem is not None:
            raise ConfigError(f"key '{prefix}{field.name}' = {value!r} {problem}")
        rule = field.metadata.get(_META)
        if not rule:
            continue
        values = value if isinstance(value, tuple | list) and rule.get("choices") is None else (value,)
        for item in values:
            if item is not None and not _in_range(item, rule):
                raise ConfigError(
                    f"key '{prefix}{field.name}' = {value!r} is out of range; allowed: {allowed_text(field)}"
                )


SEED_MAX = 2**63 - 1


def is_count(value: Any, low: int = 1) -> bool:
    """Whether ``value`` is an integer (not a bool) >= ``low``: a worker, thread or sample count."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool) and value >= low


def check_seed(seed: Any, name: str = "seed") -> int:
    """``seed`` if it is an integer in [0, 2**63 - 1] (what NumPy's ``SeedSequence`` and our records take), else
    one :class:`ConfigError` line: a float would be truncated without a word, a negative one is NumPy's error."""
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or not 0 <= int(seed) <= SEED_MAX:
        raise ConfigError(f"{name} = {seed!r}: allowed: an integer >= 0 and <= {SEED_MAX}")
    return int(seed)


def check_flags(flags: Mapping[str, Any], error: type[UserError] = ConfigError) -> None:
    """Refuse, in one ``error`` line naming it, a switch of a Python call that is not a bool: ``overwrite="no"`` is
    truthy, and would remove what it was meant to keep (``sdmnet.api`` checks ``allow_seen`` the same way)."""
    for key, value in flags.items():
        if type_problem(bool, value) is not None:  # a NumPy bool passes, as in a config's bool field
            raise error(f"{key} = {value!r}: allowed: True or False")


def check_types(instance: Any, source: str) -> None:
    """Raise :class:`ConfigError` for a field of a config dataclass whose value is not of its annotated type.

    For configs built in Python rather than read from TOML (:func:`from_table` checks those as it converts):
    the same rules, e.g. an integer field refuses ``"1"`` and ``1.5``, a 3-tuple field a pair.
    """
    hints = typing.get_type_hints(type(instance))
    for field in dataclasses.fields(instance):
        _coerce(hints[field.name], getattr(instance, field.name), field.name, source)


def check_ranges(instance: Any, *names: str) -> None:
    """Raise :class:`ConfigError` for a ``(low, high)`` field whose low end exceeds its high end (None is skipped)."""
    for name in names:
        value = getattr(instance, name)
        if value is not None and value[0] > value[1]:
            raise ConfigError(f"key '{name}' = {tuple(value)!r} is not a range; allowed: first value <= second value")


def check_extents(instance: Any, *names: str) -> None:
    """Raise :class:`ConfigError` for a ``(low, high)`` extent of a box or surface that is empty (``low >= high``):
    a plate of zero width renders no plate, a background of zero size leaves the image unlabelled."""
    for name in names:
        value = getattr(instance, name)
        if value[0] >= value[1]:
            raise ConfigError(
                f"key '{name}' = {tuple(value)!r} is an empty extent; allowed: first value < second value"
            )


def _coerce(tp: Any, value: Any, key: str, source: str) -> Any:
    """Convert a TOML value to the annotated type ``tp`` or raise a one-line :class:`ConfigError`."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{source}: key '{key}' must be a table, got {value!r}")
        return from_table(tp, value, source=source, section=key)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(arg, value, key, source)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if errors else f"{source}: key '{key}' has a bad value {value!r}")
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{source}: key '{key}' = {value!r} must be a list ({type_name(tp)})")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, key, source) for v in value)
        if len(value) != len(args):
            raise ConfigError(f"{source}: key '{key}' = {value!r} must have {len(args)} elements")
        return tuple(_coerce(a, v, key, source) for a, v in zip(args, value, strict=True))
    if tp in (float, int, bool):  # NumPy scalars (a config built in Python) count as their kind, and become it
        problem = type_problem(tp, value)
        if problem is not None:
            raise ConfigError(f"{source}: key '{key}' = {value!r} {problem}")
        if tp is float and not math.isfinite(value):  # TOML has inf and nan literals; no setting of ours means either
            raise ConfigError(f"{source}: key '{key}' = {value!r} must be a finite number")
        return tp(value)
    if tp is str:
        if isinstance(value, os.PathLike) and isinstance(os.fspath(value), str):  # a Path given from Python
            return os.fspath(value)
        if not isinstance(value, str):
            raise ConfigError(f"{source}: key '{key}' = {value!r} must be a string")
        return value
    if tp is Any:
        return value
    raise TypeError(f"unsupported config field type {tp!r} for key '{key}'")


def from_table(cls: type[T], table: Mapping[str, Any], *, source: str = "<config>", section: str = "") -> T:
    """Build the frozen dataclass ``cls`` from a TOML table.

    Args:
        cls: a dataclass type whose ``__post_init__`` calls :func:`validate`.
        table: the parsed TOML table; missing keys take the dataclass defaults.
        source: the file name used in error messages.
        section: the dotted path of ``table`` inside the file, used in error messages.

    Raises:
        ConfigError: on an unknown key, a wrong type or a value out of range, naming file, key and value.
    """
    prefix = f"{section}." if section else ""
    if not isinstance(table, Mapping):  # `phantom = 5`, or `[[phantom]]` (a list of tables)
        raise ConfigError(f"{source}: [{section or 'top level'}] must be a table, got {table!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise ConfigError(
            f"{source}: unknown key '{prefix}{unknown[0]}'; allowed keys in "
            f"[{section or 'top level'}]: {', '.join(sorted(fields))}"
        )
    kwargs = {name: _coerce(hints[name], table[name], prefix + name, source) for name in table}
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        text = str(exc)
        if text.startswith("key '"):
            text = "key '" + prefix + text[len("key '") :]
        raise ConfigError(f"{source}: {text}") from None


def check_tables(data: Mapping[str, Any], path: str | Path, allowed: Sequence[str]) -> None:
    """Refuse a top-level key of a TOML file that no loader reads: a misspelt ``[material]`` would else be ignored
    and the defaults rendered without a word (one :class:`ConfigError` line naming the file and the key)."""
    unknown = sorted(set(data) - set(allowed))
    if unknown:
        raise ConfigError(f"{path}: unknown table [{unknown[0]}]; allowed tables: {', '.join(allowed)}")


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file, turning a missing file or a syntax error into a one-line :class:`ConfigError`."""
    if not isinstance(path, str | Path):
        raise ConfigError(f"{path!r}: allowed: a TOML file's path (str or pathlib.Path)")
    path = Path(path)
    try:
        with path.open("rb") as handle:
            return tomllib.load(handle)
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder, not a TOML file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not valid TOML (not UTF-8 text; is it the file you meant?)") from None


def preset_file_table(name_or_path: Any, section: str) -> tuple[str, dict[str, Any], Path] | None:
    """A preset given as a TOML file of one's own: ``(table name, table with its ``name``, path)``; None for a name.

    The table's ``name`` defaults to the file's stem for a ``[section]`` table, else to the table's own name.

    Raises:
        ConfigError: ``name_or_path`` neither a str nor a path, or a file :func:`own_preset_table` refuses.
    """
    if not isinstance(name_or_path, str | Path):
        raise ConfigError(f"{section} {name_or_path!r}: allowed: a {section} name or a TOML file's path (str or Path)")
    path = Path(name_or_path)
    if not (path.suffix == ".toml" or path.is_file()):
        return None
    key, table = own_preset_table(path, section)
    table.setdefault("name", path.stem if key == section else key)
    return key, table, path


def own_preset_table(path: str | Path, section: str) -> tuple[str, dict[str, Any]]:
    """The table of a user's own preset file: ``[section]``, or the file's only table, with its name.

    Raises:
        ConfigError: a missing or unparsable file, or one with neither ``[section]`` nor exactly one table.
    """
    tables = {k: v for k, v in load_toml(path).items() if isinstance(v, dict)}
    if section in tables:
        return section, dict(tables[section])
    if len(tables) == 1:
        key = next(iter(tables))
        return key, dict(tables[key])
    raise ConfigError(f"{path}: needs a [{section}] table or exactly one table, found {sorted(tables) or 'none'}")


def load_section(cls: type[T], path: str | Path, section: str, *, required: bool = False) -> T:
    """Load ``[section]`` of a TOML file as ``cls`` (defaults if the section is absent and not required)."""
    data = load_toml(path)
    if section not in data:
        if required:
            raise ConfigError(f"{path}: missing table [{section}]")
        return cls()
    return from_table(cls, data[section], source=str(path), section=section)


def to_dict(instance: Any) -> dict[str, Any]:
    """The resolved configuration as plain dicts, lists, numbers and strings (JSON and TOML safe)."""

    def plain(value: Any) -> Any:
        if dataclasses.is_dataclass(value):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, tuple | list):
            return [plain(v) for v in value]
        if isinstance(value, Mapping):
            return {k: plain(v) for k, v in value.items()}
        return value

    return plain(instance)


def replace(instance: T, **changes: Any) -> T:
    """``dataclasses.replace`` that re-validates, for command-line overrides."""
    return dataclasses.replace(instance, **changes)


def repo_root() -> Path:
    """The project's root directory (where ``scenes/`` lives) for an editable or source checkout."""
    return Path(__file__).resolve().parents[2]


def resolve_preset(name_or_path: str | Path, default_dir: str = "scenes") -> Path:
    """Find a preset given as a path, or as a bare name looked up in the project's ``scenes/`` folder."""
    if not isinstance(name_or_path, str | Path):
        raise ConfigError(f"preset {name_or_path!r}: allowed: a preset name or a TOML file's path (str or Path)")
    if not str(name_or_path).strip():  # Path("") is the working folder
        raise ConfigError(f"preset {str(name_or_path)!r}: an empty name; allowed: a preset name or a TOML file's path")
    path = Path(name_or_path)
    if path.exists():
        return path
    candidate = repo_root() / default_dir / (path.name if path.suffix else f"{path.name}.toml")
    if candidate.exists():
        return candidate
    raise ConfigError(f"{name_or_path}: preset not found (looked in the current directory and {candidate.parent})")
