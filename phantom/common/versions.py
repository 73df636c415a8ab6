"""Software versions recorded next to generated files (read from the installed metadata, never by importing)."""

from __future__ import annotations

import platform
from collections.abc import Iterable, Mapping
from importlib import metadata


def software_versions(packages: Iterable[str], extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """Versions of Python, of ``extra`` (e.g. the renderer's variant) and of each package in ``packages``.

    Args:
        packages: distribution names; one that is not installed is recorded as ``"not installed"``.
        extra: further name -> version entries, placed after Python and before the packages.

    Returns:
        name -> version string, in that order.
    """
    versions = {"python": platform.python_version(), **(extra or {})}
    for package in packages:
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = "not installed"
    return versions
