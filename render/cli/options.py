"""The options several ``vein-factory`` commands share, declared once: scene, rig, quality preset, threads.

Each command picks its own default (and, for the benchmarks, several values); the name, the type and the help
text are the same everywhere.
"""

from __future__ import annotations

import argparse
from typing import Any

from phantom.common.cli import int_range

SCENE_HELP = "scene preset (a TOML file or a name in scenes/)"
RIG_HELP = "rig preset in scenes/rigs.toml (paper, cpu, tiny) or a TOML file with a [rig] table"
QUALITY_HELP = "quality preset in scenes/quality.toml (test, quick, draft, final) or a TOML file with a [quality] table"


def _default(default: Any, nargs: str | None) -> dict[str, Any]:
    """``required=True`` where there is no default, else the default (and ``nargs`` where several are taken)."""
    out: dict[str, Any] = {"required": True} if default is None else {"default": default}
    if nargs is not None:
        out["nargs"] = nargs
    return out


def add_scene(
    parser: argparse.ArgumentParser, default: str | list[str] | None = None, nargs: str | None = None
) -> None:
    """``--scene``: one preset (required where ``default`` is None), or several with ``nargs``."""
    several = "; several allowed" if nargs else ""
    parser.add_argument("--scene", help=SCENE_HELP + several, **_default(default, nargs))


def add_rig(parser: argparse.ArgumentParser, default: str) -> None:
    """``--rig``: the rig preset."""
    parser.add_argument("--rig", default=default, help=RIG_HELP)


def add_quality(parser: argparse.ArgumentParser, default: str | list[str], nargs: str | None = None) -> None:
    """``--quality``: one preset, or several to measure with ``nargs``."""
    several = "; several allowed" if nargs else ""
    parser.add_argument("--quality", help=QUALITY_HELP + several, **_default(default, nargs))


def add_threads(parser: argparse.ArgumentParser, help: str = "render threads (default: all cores)") -> None:
    """``--threads``: the renderer's thread count (None: Dr.Jit's default, all cores)."""
    parser.add_argument("--threads", type=int_range(1, 4096), default=None, help=help)
