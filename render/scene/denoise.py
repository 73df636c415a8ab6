"""Remove Monte Carlo noise from a rendered view (never from labels).

Methods (``denoise`` in a quality preset):

- ``oidn``: Intel Open Image Denoise through the optional ``pyoidn`` binding (``pip install veinstereo[denoise]``).
  It needs noise that is independent from pixel to pixel, i.e. a ``box`` reconstruction filter: Mitsuba's
  default Gaussian filter spreads each sample over neighbouring pixels, and OIDN then takes the correlated noise
  for texture and leaves it in place (docs/rendering.md, "Quality presets and denoising").
- ``nlmeans``: scikit-image's non-local means with the noise level estimated from two independent half renders;
  always available, used where pyoidn is not installed.
- ``none``: the raw estimate.

``keep_lowpass_px`` (a preset key, 0 = off) puts back what the denoiser removed at scales above that many
pixels: ``out = D + G_s * (x - D)`` with ``x`` the raw mean, ``D`` the denoised image and ``G_s`` a Gaussian of
standard deviation ``s`` px. The expectation of the output then equals the raw (unbiased) estimate's at every
spatial frequency the Gaussian passes, so broad faint structure (the diffuse shadow of a vessel 2-3 mm under the
skin, which OIDN takes for noise and flattens) survives, while the noise that comes back is the raw noise
averaged over about ``4 pi s^2`` pixels (its standard deviation falls by ``1 / (2 sqrt(pi) s)``).

The binding is wrapped behind :func:`oidn_denoise` only; :func:`denoise_view` picks the method.
"""

from __future__ import annotations

import logging
from functools import cache

import numpy as np

from phantom.common.config import UserError

log = logging.getLogger("veinstereo.render")

METHODS = ("none", "oidn", "nlmeans")


class DenoiseError(UserError, RuntimeError):
    """A denoiser that cannot run, worded as one line."""


@cache
def oidn_available() -> bool:
    """True if the optional ``pyoidn`` binding imports and runs on a tiny image."""
    try:
        import pyoidn

        pyoidn.denoise(np.zeros((8, 8, 3), np.float32), hdr=True)
    except Exception:
        return False
    return True


def oidn_denoise(image: np.ndarray, *, quality: str = "high") -> np.ndarray:
    """Denoise an (H, W) HDR float image with OIDN's ``RT`` filter (grey copied into three channels).

    Args:
        image: (H, W) float32, linear radiance (any non-negative scale).
        quality: OIDN quality, ``high``, ``balanced`` or ``fast``.

    Returns:
        (H, W) float32, the denoised image on the same scale.
    """
    import pyoidn

    data = np.ascontiguousarray(np.repeat(np.maximum(image, 0.0)[..., None], 3, axis=2).astype(np.float32))
    out = pyoidn.denoise(data, hdr=True, quality=quality)
    return np.asarray(out, dtype=np.float32).mean(axis=2)


def noise_sigma(half_a: np.ndarray, half_b: np.ndarray) -> float:
    """Standard deviation of the noise of the mean of two independent half renders (robust, median-based)."""
    diff = (np.asarray(half_a, np.float64) - np.asarray(half_b, np.float64)).ravel()
    mad = np.median(np.abs(diff - np.median(diff)))
    return float(1.4826 * mad / 2.0)


def nlmeans_denoise(
    image: np.ndarray, sigma: float, *, patch: int = 5, distance: int = 6, h_factor: float = 0.8
) -> np.ndarray:
    """Non-local means (scikit-image, fast mode) for a noise standard deviation ``sigma`` (image units)."""
    from skimage.restoration import denoise_nl_means

    if sigma <= 0.0:
        return np.asarray(image, np.float32)
    return denoise_nl_means(
        np.asarray(image, np.float64),
        patch_size=patch,
        patch_distance=distance,
        h=h_factor * sigma,
        sigma=sigma,
        fast_mode=True,
    ).astype(np.float32)


def running_method(method: str) -> str:
    """The method that runs for ``method`` here, silently: ``oidn`` falls back to ``nlmeans`` where pyoidn is missing.

    The one place of the fallback; what runs is recorded (``meta.json``'s ``renderer``, the benchmarks' lines), not
    what was asked.
    """
    if method not in METHODS:
        raise DenoiseError(f"denoise method {method!r} is unknown; allowed: {', '.join(METHODS)}")
    return "nlmeans" if method == "oidn" and not oidn_available() else method


def resolve_method(method: str) -> str:
    """The method that will run (:func:`running_method`), with one log line where ``oidn`` falls back."""
    ran = running_method(method)
    if ran != method:
        log.warning("render: pyoidn is not installed (pip install pyoidn), denoising with nlmeans instead of oidn")
    return ran


def restore_lowpass(raw: np.ndarray, denoised: np.ndarray, sigma_px: float) -> np.ndarray:
    """``denoised + G * (raw - denoised)``: what the denoiser removed at scales above ``sigma_px``, put back.

    Args:
        raw: (H, W) the undenoised estimate; denoised: (H, W) the denoiser's output.
        sigma_px: standard deviation of the Gaussian low-pass, px (0 returns ``denoised``).

    Returns:
        (H, W) float32.
    """
    from scipy.ndimage import gaussian_filter

    if sigma_px <= 0.0:
        return np.asarray(denoised, np.float32)
    residual = np.asarray(raw, np.float64) - np.asarray(denoised, np.float64)
    return (denoised + gaussian_filter(residual, sigma_px, mode="reflect")).astype(np.float32)


def denoise_view(
    half_a: np.ndarray,
    half_b: np.ndarray,
    method: str,
    *,
    oidn_quality: str = "high",
    keep_lowpass_px: float = 0.0,
) -> np.ndarray:
    """Combine two independent half renders of a view and denoise the mean.

    Args:
        half_a, half_b: (H, W) float32 renders of the same view with independent seeds, spp/2 each.
        method: ``none``, ``oidn`` or ``nlmeans`` (see :func:`resolve_method`).
        oidn_quality: OIDN's quality setting.
        keep_lowpass_px: scale above which the denoiser's removal is put back (:func:`restore_lowpass`), px.

    Returns:
        (H, W) float32 image, same radiance scale.
    """
    mean = 0.5 * (np.asarray(half_a, np.float32) + np.asarray(half_b, np.float32))
    method = resolve_method(method)
    if method == "oidn":
        return restore_lowpass(mean, oidn_denoise(mean, quality=oidn_quality), keep_lowpass_px)
    if method == "nlmeans":
        return restore_lowpass(mean, nlmeans_denoise(mean, noise_sigma(half_a, half_b)), keep_lowpass_px)
    return mean
