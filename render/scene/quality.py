"""Render quality presets (``--quality test|draft|final``), read from ``scenes/quality.toml``.

A preset sets the light transport (samples per pixel, path depth, reconstruction filter) and how the noise is
removed afterwards (see :mod:`render.scene.denoise`); the labels never depend on it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from phantom.common.config import ConfigError, from_table, load_toml, param, preset_file_table, repo_root, validate
from render.scene.build import IntegratorSettings
from render.scene.denoise import METHODS

QUALITY_FILE = "quality.toml"


@dataclass(frozen=True)
class QualityConfig:
    """Samples, depth, filter and denoiser of one preset."""

    name: str = param("custom", help="preset name, written into meta.json")
    spp: int = param(128, ge=2, le=1 << 20, help="samples per pixel of each view (split in two independent halves)")
    max_depth: int = param(32, ge=2, le=1024, help="longest light path (Mitsuba max_depth)")
    rr_depth: int = param(8, ge=1, le=1024, help="path depth where Russian roulette starts")
    rfilter: str = param("box", choices=("box", "tent", "gaussian"), help="pixel reconstruction filter")
    denoise: str = param("oidn", choices=METHODS, help="noise removal after rendering")
    oidn_quality: str = param("high", choices=("high", "balanced", "fast"), help="OIDN quality setting")
    keep_lowpass_px: float = param(
        0.0, ge=0.0, le=64.0, help="put back what the denoiser removed above this scale (Gaussian sigma, px; 0 = off)"
    )
    slab_model: str = param("", choices=("", "rough", "volume", "clear"), help="override of [materials] slab_model")

    def __post_init__(self) -> None:
        validate(self)
        if self.spp % 2:
            raise ConfigError(f"key 'spp' = {self.spp} must be even (two independent halves per view)")
        if self.rr_depth > self.max_depth:
            raise ConfigError(
                f"key 'rr_depth' = {self.rr_depth} exceeds max_depth = {self.max_depth}: Russian roulette would never "
                "start; allowed: at most max_depth"
            )

    def integrator(self) -> IntegratorSettings:
        """The integrator settings of the scene builder."""
        return IntegratorSettings(max_depth=self.max_depth, rr_depth=self.rr_depth, rfilter=self.rfilter)


def quality_names(path: str | Path | None = None) -> list[str]:
    """The presets defined in ``scenes/quality.toml``."""
    return sorted(k for k, v in load_toml(path or repo_root() / "scenes" / QUALITY_FILE).items() if isinstance(v, dict))


def load_quality(name: str | Path, **overrides: object) -> QualityConfig:
    """A quality preset by name (a table of ``scenes/quality.toml``) or from a TOML file, with optional overrides.

    Args:
        name: ``"test"``, ``"quick"``, ``"draft"``, ``"final"`` (or any other table of quality.toml); or the path
            of a TOML file holding a ``[quality]`` table, or exactly one table (its name becomes the preset's name).
        overrides: keys to set over the preset's (e.g. ``spp=64``); None leaves a key as it is.

    Raises:
        ConfigError: an unknown preset (naming the allowed ones), an unusable file, an unknown key or a value out
            of range.
    """
    own = preset_file_table(name, "quality")
    if own is not None:
        key, table, source = own
    else:
        source = repo_root() / "scenes" / QUALITY_FILE
        tables = {k: v for k, v in load_toml(source).items() if isinstance(v, dict)}
        if str(name) not in tables:
            raise ConfigError(f"unknown quality '{name}'; allowed: {', '.join(sorted(tables))} (in {source})")
        key, table = str(name), {**tables[str(name)], "name": str(name)}
    table.update({k: v for k, v in overrides.items() if v is not None})
    return from_table(QualityConfig, table, source=str(source), section=key)
