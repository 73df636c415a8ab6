"""Whether a value is of a config field's annotated type, for configs built in Python (no TOML conversion).

:func:`phantom.common.config.validate` asks :func:`type_problem` about every field; :func:`type_name` words a type
in its messages and in :func:`phantom.common.config.from_table`'s.
"""

from __future__ import annotations

import dataclasses
import functools
import numbers
import types
import typing
from typing import Any

import numpy as np


def type_name(tp: Any) -> str:
    """A type as a message names it: ``int``, ``tuple[float, float]``."""
    if typing.get_origin(tp) is not None:  # tuple[float, float] has the __name__ 'tuple'
        return str(tp).replace("typing.", "")
    return getattr(tp, "__name__", None) or str(tp)


@functools.cache
def field_types(cls: type) -> dict[str, Any]:
    """The resolved annotations of a config dataclass (cached: every construction validates)."""
    return typing.get_type_hints(cls)


def type_problem(tp: Any, value: Any) -> str | None:
    """Why ``value`` is not of the annotated config type ``tp`` (``"must be an integer"``), or None if it is.

    The types a config field has: int, float, bool, str, tuples of them, a nested config dataclass, and these
    or None. NumPy scalars count as their Python kind; a list stands for a tuple, as in TOML. Another annotation
    is not checked here.
    """
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return None if isinstance(value, tp) else f"must be of type {tp.__name__}"
    if origin in (typing.Union, types.UnionType):
        args = [arg for arg in typing.get_args(tp) if arg is not type(None)]
        if value is None and len(args) < len(typing.get_args(tp)):
            return None
        problems = [type_problem(arg, value) for arg in args]
        return None if None in problems else problems[0]
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list | tuple):
            return f"must be a list ({type_name(tp)})"
        if len(args) == 2 and args[1] is Ellipsis:
            args = (args[0],) * len(value)
        elif len(value) != len(args):
            return f"must have {len(args)} elements"
        return next((p for p in map(type_problem, args, value) if p is not None), None)
    bool_like = isinstance(value, bool | np.bool_)
    if tp is float:
        return None if isinstance(value, numbers.Real) and not bool_like else "must be a number"
    if tp is int:
        return None if isinstance(value, numbers.Integral) and not bool_like else "must be an integer"
    if tp is bool:
        return None if bool_like else "must be true or false"
    if tp is str:
        return None if isinstance(value, str) else "must be a string"
    return None


__all__ = ["field_types", "type_name", "type_problem"]
