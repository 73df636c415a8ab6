"""An independent photon-packet Monte Carlo (MCML-style, vectorised numpy) of a buried absorbing cylinder.

Written apart from the renderer (no Mitsuba), to say how much vessel contrast the tissue optics alone give:

- a semi-infinite turbid medium ``z > 0`` (absorption ``mu_a``, scattering ``mu_s``, Henyey-Greenstein ``g``,
  index ``n`` under a smooth boundary to air: Fresnel reflection and refraction of unpolarised light);
- optionally an index-matched cylinder along y (the vessel: its own ``mu_a``, ``mu_s``, ``g``), axis at ``x = 0``,
  top ``depth_mm`` under the surface; the geometry repeats every ``period_mm`` along x (periodic boundary) so a
  finite launch strip stands for an infinite plane;
- illumination by a collimated beam at normal incidence or by uniform diffuse light (cosine-weighted directions);
- free paths by Woodcock (delta) tracking against the larger extinction, absorption by weighting (implicit
  capture) with Russian roulette; packets reaching the surface are reflected with the Fresnel probability or
  escape, refracted, into a tally of exit position ``|x|`` (folded) and exit angle.

Validation (:func:`chandrasekhar_reflectance`): with ``n = 1`` and isotropic scattering the total diffuse
reflectance of a half-space has the exact value ``1 - H(mu0) sqrt(1 - a)`` for a collimated beam at
``mu0 = cos(theta0)`` (Chandrasekhar 1960, *Radiative Transfer*, ch. IV: the plane albedo of a semi-infinite
isotropically scattering atmosphere, with H his H-function of albedo ``a``), and
``1 - 2 sqrt(1 - a) \\int_0^1 H(mu) mu dmu`` for diffuse light.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Medium:
    """Optical properties per mm."""

    mu_a: float
    mu_s: float
    g: float = 0.0

    @property
    def mu_t(self) -> float:
        """Extinction, 1/mm."""
        return self.mu_a + self.mu_s

    @property
    def albedo(self) -> float:
        """Single-scattering albedo."""
        return self.mu_s / self.mu_t


@dataclass(frozen=True)
class Cylinder:
    """An index-matched cylinder along y: axis at x = 0, its top ``depth_mm`` under the surface."""

    medium: Medium
    diameter_mm: float
    depth_mm: float

    @property
    def axis_z_mm(self) -> float:
        """Depth of the axis, mm."""
        return self.depth_mm + 0.5 * self.diameter_mm


@dataclass
class Tally:
    """Escaped weight: total, and per (|x| bin, exit-angle bin); all per launched packet."""

    launched: int
    specular: float
    total: float
    x_edges_mm: np.ndarray
    angle_edges_deg: np.ndarray
    counts: np.ndarray  # (x bins, angle bins) escaped weight, not normalised
    sq_counts: np.ndarray = field(repr=False)  # the same of the squared weights (for standard errors)
    normal: np.ndarray | None = None  # (x bins,) collision estimate of the radiance leaving along the normal
    normal_batches: np.ndarray | None = field(default=None, repr=False)  # (groups, x bins) the same per group

    @property
    def diffuse_reflectance(self) -> float:
        """Total diffuse reflectance (escaped weight per launched packet, specular part excluded)."""
        return self.total / self.launched


def fresnel_unpolarised(cos_i: np.ndarray, n1: float, n2: float) -> tuple[np.ndarray, np.ndarray]:
    """(reflectance, cos of the refracted angle) of unpolarised light from index ``n1`` into ``n2``.

    Total internal reflection gives reflectance 1 (and a refracted cosine of 0).
    """
    cos_i = np.clip(np.asarray(cos_i, np.float64), 0.0, 1.0)
    if n1 == n2:
        return np.zeros_like(cos_i), cos_i
    sin_t = n1 / n2 * np.sqrt(np.maximum(0.0, 1.0 - cos_i**2))
    tir = sin_t >= 1.0
    cos_t = np.sqrt(np.maximum(0.0, 1.0 - sin_t**2))
    rs = ((n1 * cos_i - n2 * cos_t) / np.maximum(n1 * cos_i + n2 * cos_t, 1e-300)) ** 2
    rp = ((n1 * cos_t - n2 * cos_i) / np.maximum(n1 * cos_t + n2 * cos_i, 1e-300)) ** 2
    reflect = np.where(tir, 1.0, 0.5 * (rs + rp))
    return reflect, np.where(tir, 0.0, cos_t)


def _isotropic(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    cos_t = 2.0 * rng.random(n) - 1.0
    phi = 2.0 * np.pi * rng.random(n)
    sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t**2))
    return sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t


def _hg_density(cos_t: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Henyey-Greenstein phase function per steradian at ``cos_t`` (1 / (4 pi) for g = 0)."""
    return (1.0 - g * g) / (4.0 * np.pi * np.power(1.0 + g * g - 2.0 * g * cos_t, 1.5))


def _panel_directions(rng, n: int, panels, distance: float) -> tuple[np.ndarray, np.ndarray]:
    """(cos theta, azimuth) of light from Lambertian panels: points by area, accepted with prob. cos^4 theta."""
    rects = np.asarray(panels, np.float64)
    areas = (rects[:, 1] - rects[:, 0]) * (rects[:, 3] - rects[:, 2])
    cos_out, phi_out = np.empty(0), np.empty(0)
    while len(cos_out) < n:
        k = rng.choice(len(rects), size=2 * n, p=areas / areas.sum())
        px = rng.uniform(rects[k, 0], rects[k, 1])
        py = rng.uniform(rects[k, 2], rects[k, 3])
        cos_t = distance / np.sqrt(distance**2 + px**2 + py**2)
        keep = rng.random(2 * n) < cos_t**4
        cos_out = np.r_[cos_out, cos_t[keep]]
        phi_out = np.r_[phi_out, np.arctan2(py[keep], px[keep])]
    return cos_out[:n], phi_out[:n]


def _scatter(rng, ux, uy, uz, g):
    """New directions after Henyey-Greenstein scattering with anisotropy ``g`` (per-packet array)."""
    n = len(ux)
    if not np.any(np.abs(g) >= 1e-6):
        return _isotropic(rng, n)
    u = rng.random(n)
    iso = np.abs(g) < 1e-6
    gs = np.where(iso, 0.5, g)
    frac = (1.0 - gs * gs) / (1.0 - gs + 2.0 * gs * u)
    cos_t = np.where(iso, 2.0 * u - 1.0, (1.0 + gs * gs - frac * frac) / (2.0 * gs))
    cos_t = np.clip(cos_t, -1.0, 1.0)
    sin_t = np.sqrt(1.0 - cos_t**2)
    phi = 2.0 * np.pi * rng.random(n)
    cos_p, sin_p = np.cos(phi), np.sin(phi)
    vertical = np.abs(uz) > 0.99999
    den = np.sqrt(np.maximum(1.0 - uz * uz, 1e-300))
    nx = sin_t * (ux * uz * cos_p - uy * sin_p) / den + ux * cos_t
    ny = sin_t * (uy * uz * cos_p + ux * sin_p) / den + uy * cos_t
    nz = -sin_t * cos_p * den + uz * cos_t
    nx = np.where(vertical, sin_t * cos_p, nx)
    ny = np.where(vertical, sin_t * sin_p, ny)
    nz = np.where(vertical, np.sign(uz) * cos_t, nz)
    norm = np.sqrt(nx * nx + ny * ny + nz * nz)
    return nx / norm, ny / norm, nz / norm


def simulate(
    photons: int,
    tissue: Medium,
    *,
    n_tissue: float = 1.0,
    vessel: Cylinder | None = None,
    illumination: str = "collimated",
    period_mm: float = 40.0,
    x_bin_mm: float = 0.25,
    angle_edges_deg: tuple[float, ...] = (0.0, 15.0, 90.0),
    seed: int = 0,
    groups: int = 16,
    chunk: int = 1_000_000,
    roulette_weight: float = 1e-3,
    panels: tuple[tuple[float, float, float, float], ...] = (),
    panel_distance_mm: float = 400.0,
) -> Tally:
    """Launch ``photons`` packets and tally where and at which angle they leave the surface.

    Args:
        photons: packets to launch (deterministic for a given seed).
        tissue: the half-space's medium; n_tissue: its refractive index (air outside).
        vessel: the buried cylinder or None (a homogeneous half-space).
        illumination: ``collimated`` (normal incidence), ``diffuse`` (cosine-weighted over the hemisphere) or
            ``panels``: Lambertian rectangles of equal radiance parallel to the surface, ``panel_distance_mm``
            away, each ``(x0, x1, y0, y1)`` mm relative to the point above the vessel (the ring light).
        period_mm: repeat length along x (launch strip and vessel spacing).
        x_bin_mm: width of the |x| bins of the exit tally; angle_edges_deg: exit-angle bins (in air).
        seed: random seed; groups: packets are dealt round-robin into this many groups whose spread gives the
        standard errors; chunk: packets simulated at once (memory); roulette_weight: weight below which Russian
        roulette (survival 1 in 10) starts.

    Returns:
        :class:`Tally` (the specular reflection at entry is in ``specular``, not in the diffuse tally).
    """
    if illumination not in ("collimated", "diffuse", "panels"):
        raise ValueError(f"illumination {illumination!r}: allowed collimated, diffuse, panels")
    if illumination == "panels" and not panels:
        raise ValueError("illumination 'panels' needs the panels (rectangles) to sample")
    rng = np.random.default_rng(seed)
    half = 0.5 * period_mm
    x_edges = np.arange(0.0, half + 1e-9, x_bin_mm)
    a_edges = np.asarray(angle_edges_deg, np.float64)
    counts = np.zeros((len(x_edges) - 1, len(a_edges) - 1))
    sq_counts = np.zeros_like(counts)
    media = [tissue] if vessel is None else [tissue, vessel.medium]
    mu_major = max(m.mu_t for m in media)
    accept = np.array([m.mu_t / mu_major for m in media])
    albedo = np.array([m.albedo for m in media])
    g_of = np.array([m.g for m in media])
    specular = total = 0.0
    done = 0
    nbins = len(x_edges) - 1
    normal_groups = np.zeros((groups, nbins))
    while done < photons:
        n = min(chunk, photons - done)
        group = (done + np.arange(n)) % groups
        done += n
        x = rng.uniform(-half, half, n)
        z = np.zeros(n)
        if illumination == "panels":
            cos_in, phi = _panel_directions(rng, n, panels, panel_distance_mm)
        else:
            cos_in = np.ones(n) if illumination == "collimated" else np.sqrt(rng.random(n))
            phi = 2.0 * np.pi * rng.random(n)
        reflect, cos_t = fresnel_unpolarised(cos_in, 1.0, n_tissue)
        specular += float(reflect.sum())
        w = 1.0 - reflect
        sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t**2))
        ux, uy, uz = sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t
        while len(w):
            s = -np.log1p(-rng.random(len(w))) / mu_major
            z_new = z + s * uz
            out = z_new < 0.0
            # packets reaching the surface: move onto it, then reflect (Fresnel) or escape
            if out.any():
                t = -z[out] / uz[out]
                xo = x[out] + t * ux[out]
                cos_i = -uz[out]
                r, cos_air = fresnel_unpolarised(cos_i, n_tissue, 1.0)
                escape = rng.random(len(r)) >= r
                if escape.any():
                    xe = np.abs((xo[escape] + half) % period_mm - half)
                    angle = np.degrees(np.arccos(np.clip(cos_air[escape], 0.0, 1.0)))
                    we = w[out][escape]
                    total += float(we.sum())
                    ix = np.minimum((xe / x_bin_mm).astype(np.int64), len(x_edges) - 2)
                    ia = np.clip(np.searchsorted(a_edges, angle, side="right") - 1, 0, len(a_edges) - 2)
                    flat = ix * counts.shape[1] + ia
                    counts += np.bincount(flat, we, counts.size).reshape(counts.shape)
                    sq_counts += np.bincount(flat, we * we, counts.size).reshape(counts.shape)
            x = x + s * ux
            z = z_new
            # reflected packets: on the surface, heading down again (a fresh free path next step)
            idx_out = np.flatnonzero(out)
            stay = np.ones(len(w), bool)
            if len(idx_out):
                refl_idx = idx_out[~escape]
                gone_idx = idx_out[escape]
                stay[gone_idx] = False
                x[refl_idx] = xo[~escape]
                z[refl_idx] = 0.0
                uz[refl_idx] = -uz[refl_idx]
            # collisions of the packets still inside (not those just reflected)
            inside = stay.copy()
            inside[idx_out] = False
            idx = np.flatnonzero(inside)
            if vessel is not None:
                xw = (x[idx] + half) % period_mm - half
                in_vessel = xw**2 + (z[idx] - vessel.axis_z_mm) ** 2 < (0.5 * vessel.diameter_mm) ** 2
                kind = in_vessel.astype(np.int64)
            else:
                kind = np.zeros(len(idx), np.int64)
            real = rng.random(len(idx)) < accept[kind]
            ridx, rkind = idx[real], kind[real]
            w[ridx] *= albedo[rkind]
            # collision estimate of the radiance leaving straight up: scatter towards -z, reach z = 0 unscattered
            tau = tissue.mu_t * z[ridx]
            xr = (x[ridx] + half) % period_mm - half
            if vessel is not None:
                radius = 0.5 * vessel.diameter_mm
                chord_half = np.sqrt(np.maximum(radius**2 - xr**2, 0.0))
                top = np.clip(vessel.axis_z_mm - chord_half, 0.0, z[ridx])
                bottom = np.clip(vessel.axis_z_mm + chord_half, 0.0, z[ridx])
                tau += (vessel.medium.mu_t - tissue.mu_t) * (bottom - top)
            phase = _hg_density(-uz[ridx], g_of[rkind])
            ix_n = np.minimum((np.abs(xr) / x_bin_mm).astype(np.int64), len(x_edges) - 2)
            flat_n = group[ridx] * nbins + ix_n
            normal_groups += np.bincount(flat_n, w[ridx] * phase * np.exp(-tau), groups * nbins).reshape(groups, nbins)
            ux[ridx], uy[ridx], uz[ridx] = _scatter(rng, ux[ridx], uy[ridx], uz[ridx], g_of[rkind])
            # Russian roulette on light packets
            low = stay & (w < roulette_weight)
            if low.any():
                survive = rng.random(int(low.sum())) < 0.1
                wl = w[low]
                wl = np.where(survive, wl * 10.0, 0.0)
                w[low] = wl
                stay &= w > 0.0
            x, z, ux, uy, uz, w = x[stay], z[stay], ux[stay], uy[stay], uz[stay], w[stay]
            group = group[stay]
    per_group = np.bincount(np.arange(photons) % groups, minlength=groups).astype(np.float64)
    normal = normal_groups.sum(axis=0) / photons
    per_batch = normal_groups / per_group[:, None]
    return Tally(photons, specular / photons, total, x_edges, a_edges, counts, sq_counts, normal, per_batch)


def band_contrast(
    tally: Tally,
    diameter_mm: float,
    *,
    band_mm: tuple[float, float] = (6.0, 12.0),
    angle_bins: slice = slice(0, 1),
) -> tuple[float, float]:
    """Vessel contrast ``1 - R(|x| < D / 4) / R(band)`` per unit length and its standard error.

    Args:
        tally: a :func:`simulate` result with a vessel at x = 0.
        diameter_mm: the vessel's diameter; band_mm: background band (distance from the axis).
        angle_bins: which exit-angle bins count (default the first: the camera's cone).

    Returns:
        (contrast, standard error from the per-bin sums of squared weights).
    """
    centres = 0.5 * (tally.x_edges_mm[1:] + tally.x_edges_mm[:-1])
    widths = np.diff(tally.x_edges_mm)
    w = tally.counts[:, angle_bins].sum(axis=1)
    w2 = tally.sq_counts[:, angle_bins].sum(axis=1)

    def density(mask: np.ndarray) -> tuple[float, float]:
        length = float(widths[mask].sum())
        return float(w[mask].sum()) / length, float(np.sqrt(w2[mask].sum())) / length

    v, sv = density(centres < 0.25 * diameter_mm)
    b, sb = density((centres >= band_mm[0]) & (centres <= band_mm[1]))
    ratio = v / b
    return 1.0 - ratio, ratio * float(np.hypot(sv / v, sb / b))


def h_function(albedo: float, mu: np.ndarray, nodes: int = 400, tol: float = 1e-12) -> np.ndarray:
    """Chandrasekhar's H-function of isotropic scattering with single-scattering albedo ``albedo``.

    Solves ``1 / H(mu) = sqrt(1 - a) + (a / 2) \\int_0^1 mu' H(mu') / (mu + mu') dmu'`` (the form of the H equation
    that converges quickly for ``a`` near 1) by fixed-point iteration on Gauss-Legendre nodes, then evaluates it
    at ``mu``. Check: H(1) = 2.9078 for ``a = 1`` (Chandrasekhar's table).

    Args:
        albedo: in (0, 1]; mu: cosines in [0, 1].

    Returns:
        H at ``mu`` (same shape).
    """
    t, wt = np.polynomial.legendre.leggauss(nodes)
    m, wm = 0.5 * (t + 1.0), 0.5 * wt
    h = np.ones(nodes)
    root = np.sqrt(max(0.0, 1.0 - albedo))
    kernel = m[None, :] / (m[:, None] + m[None, :])
    for _ in range(100000):
        # damped: the plain iteration flips between h and 1/h-like iterates near a = 1
        new = 0.5 * (h + 1.0 / (root + 0.5 * albedo * kernel @ (wm * h)))
        if np.max(np.abs(new - h)) < tol:
            h = new
            break
        h = new
    mu = np.asarray(mu, np.float64)
    integral = (m * wm * h)[None, :] / (mu.reshape(-1, 1) + m[None, :])
    return (1.0 / (root + 0.5 * albedo * integral.sum(axis=1))).reshape(mu.shape)


def chandrasekhar_reflectance(albedo: float, illumination: str = "collimated", mu0: float = 1.0) -> float:
    """Exact total diffuse reflectance of an index-matched isotropically scattering half-space.

    ``collimated``: ``1 - H(mu0) sqrt(1 - a)``; ``diffuse``: ``1 - 2 sqrt(1 - a) \\int_0^1 H(mu) mu dmu``
    (Chandrasekhar 1960, Radiative Transfer, ch. IV).
    """
    root = np.sqrt(1.0 - albedo)
    if illumination == "collimated":
        return float(1.0 - h_function(albedo, np.array([mu0]))[0] * root)
    t, wt = np.polynomial.legendre.leggauss(200)
    m, wm = 0.5 * (t + 1.0), 0.5 * wt
    return float(1.0 - 2.0 * root * np.sum(wm * m * h_function(albedo, m)))


def normal_contrast(
    tally: Tally, diameter_mm: float, *, band_mm: tuple[float, float] = (6.0, 12.0)
) -> tuple[float, float]:
    """Contrast of the radiance leaving along the normal (collision estimate) and its standard error (batches)."""
    centres = 0.5 * (tally.x_edges_mm[1:] + tally.x_edges_mm[:-1])
    vessel = centres < 0.25 * diameter_mm
    band = (centres >= band_mm[0]) & (centres <= band_mm[1])

    def contrast(radiance: np.ndarray) -> float:
        return 1.0 - radiance[vessel].mean() / radiance[band].mean()

    value = contrast(tally.normal)
    per_batch = np.array([contrast(b) for b in tally.normal_batches])
    error = float(per_batch.std(ddof=1) / np.sqrt(len(per_batch))) if len(per_batch) > 1 else float("nan")
    return value, error
