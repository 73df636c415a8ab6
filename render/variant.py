"""Set the Mitsuba variant once per process: the choice of :mod:`render.libllvm`, with one warning on fallback."""

from __future__ import annotations

import logging
from functools import cache

from render.libllvm import FALLBACK_VARIANT, INSTALL_HINT, MONO_VARIANT, VariantChoice, export_libllvm

log = logging.getLogger("veinstereo.render")


@cache
def set_variant() -> VariantChoice:
    """Set the Mitsuba variant of this process (once) and return the choice; logs one warning on fallback."""
    choice = export_libllvm()
    import mitsuba as mi

    if choice.variant == FALLBACK_VARIANT:
        log.warning(
            "render: %s, so Mitsuba runs the slow CPU variant %s (equal RGB coefficients); %s for %s",
            choice.reason,
            FALLBACK_VARIANT,
            INSTALL_HINT,
            MONO_VARIANT,
        )
    mi.set_variant(choice.variant)
    return choice


def variant_versions() -> dict[str, str]:
    """Versions of the rendering software, for meta.json."""
    import drjit as dr
    import mitsuba as mi

    choice = set_variant()
    return {
        "mitsuba": mi.__version__,
        "drjit": dr.__version__,
        "variant": choice.variant,
        "libllvm": choice.libllvm or "",
    }
