"""Optics at a surface: reflection, refraction, Fresnel, absorption, roughness.

Pure vectorised functions on batches of rays. Conventions shared by all:

* directions ``d`` are unit vectors along which light is *traced* (from the
  camera outwards), ``(N, 3) float64``;
* a normal ``n`` passed here faces the incoming ray (``d . n < 0``), unit,
  ``(N, 3) float64``;
* ``eta`` is the ratio of refractive indices ``n_incident / n_transmitted``.
"""

from __future__ import annotations

import numpy as np


def dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot product.

    Parameters
    ----------
    a, b : (N, 3) float64

    Returns
    -------
    (N,) float64
    """
    return np.einsum("ij,ij->i", a, b)


def normalize(v: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length.

    Parameters
    ----------
    v : (N, 3) float64
        Non-zero rows.

    Returns
    -------
    (N, 3) float64
    """
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def reflect(d: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Mirror directions ``d - 2 (d . n) n``.

    Parameters
    ----------
    d : (N, 3) float64
        Incident unit directions.
    n : (N, 3) float64
        Unit normals (either orientation gives the same result).

    Returns
    -------
    (N, 3) float64
        Reflected unit directions.
    """
    return d - 2.0 * dot(d, n)[:, None] * n


def refract(d: np.ndarray, n: np.ndarray, eta: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """Transmitted directions by Snell's law, ``sin t = eta sin i``.

    Parameters
    ----------
    d : (N, 3) float64
        Incident unit directions.
    n : (N, 3) float64
        Unit normals facing the incoming ray (``d . n < 0``).
    eta : float or (N,) float64
        ``n_incident / n_transmitted``.

    Returns
    -------
    t : (N, 3) float64
        Unit transmitted directions; rows under total internal reflection
        hold zeros.
    tir : (N,) bool
        True where ``eta sin i > 1``: no transmitted ray exists.
    """
    eta = np.broadcast_to(np.asarray(eta, dtype=np.float64), d.shape[:1])
    cos_i = -dot(d, n)
    sin2_t = eta**2 * np.maximum(0.0, 1.0 - cos_i**2)
    tir = sin2_t > 1.0
    cos_t = np.sqrt(np.maximum(0.0, 1.0 - sin2_t))
    t = eta[:, None] * d + (eta * cos_i - cos_t)[:, None] * n
    t[tir] = 0.0
    return t, tir


def fresnel_dielectric(cos_i: np.ndarray, eta: np.ndarray | float) -> np.ndarray:
    """Exact Fresnel reflectance of unpolarised light at a dielectric interface.

    The mean of the s- and p-polarised reflectances; 1 under total internal
    reflection. The transmitted fraction is ``1 - R`` (no absorption at the
    interface itself).

    Parameters
    ----------
    cos_i : (N,) float64
        Cosine of the angle of incidence, in [0, 1].
    eta : float or (N,) float64
        ``n_incident / n_transmitted``.

    Returns
    -------
    (N,) float64
        Reflectance in [0, 1]; ``((1 - n) / (1 + n))**2`` at normal incidence.
    """
    cos_i = np.clip(np.asarray(cos_i, dtype=np.float64), 0.0, 1.0)
    eta = np.broadcast_to(np.asarray(eta, dtype=np.float64), cos_i.shape)
    sin2_t = eta**2 * (1.0 - cos_i**2)
    tir = sin2_t >= 1.0
    cos_t = np.sqrt(np.maximum(0.0, 1.0 - sin2_t))
    # Both denominators vanish only at grazing incidence from the dense side,
    # which is TIR and overwritten below.
    with np.errstate(invalid="ignore", divide="ignore"):
        r_s = (eta * cos_i - cos_t) / (eta * cos_i + cos_t)
        r_p = (cos_i - eta * cos_t) / (cos_i + eta * cos_t)
    return np.where(tir, 1.0, 0.5 * (r_s**2 + r_p**2))


def fresnel_schlick(cos_i: np.ndarray, f0: np.ndarray) -> np.ndarray:
    """Schlick's approximation of a conductor's reflectance, per RGB channel.

    Parameters
    ----------
    cos_i : (N,) float64
        Cosine of the angle of incidence, in [0, 1].
    f0 : (3,) float64
        Reflectance at normal incidence, per channel.

    Returns
    -------
    (N, 3) float64
        ``F0 + (1 - F0) (1 - cos_i)**5``.
    """
    f0 = np.asarray(f0, dtype=np.float64)
    grazing = (1.0 - np.clip(cos_i, 0.0, 1.0)) ** 5
    return f0 + (1.0 - f0) * grazing[:, None]


def beer_lambert(absorption: np.ndarray, distance: np.ndarray) -> np.ndarray:
    """Transmittance of a homogeneous absorbing medium, ``exp(-sigma d)``.

    Parameters
    ----------
    absorption : (3,) float64
        Absorption coefficient ``sigma`` per RGB channel, per unit length.
    distance : (N,) float64
        Path lengths travelled inside the medium.

    Returns
    -------
    (N, 3) float64
        Fraction of each channel that survives.
    """
    return np.exp(-np.outer(distance, np.asarray(absorption, dtype=np.float64)))


def perturb_normals(n: np.ndarray, roughness: float, rng: np.random.Generator) -> np.ndarray:
    """Microfacet-like jitter of normals for rough surfaces.

    Each normal is displaced by an isotropic Gaussian vector of standard
    deviation ``roughness`` per component and renormalised; ``roughness`` is
    thus roughly the RMS facet tilt in radians for small values. The result
    stays in the hemisphere of ``n``.

    Parameters
    ----------
    n : (N, 3) float64
        Unit normals.
    roughness : float
        Non-negative; 0 returns ``n`` unchanged (and draws no random numbers).
    rng : numpy.random.Generator

    Returns
    -------
    (N, 3) float64
        Unit perturbed normals with ``n' . n > 0``.
    """
    if roughness <= 0.0:
        return n
    m = n + roughness * rng.standard_normal(n.shape)
    # A displacement past the tangent plane would flip the facet; mirror it back.
    m -= 2.0 * np.minimum(0.0, dot(m, n))[:, None] * n
    return normalize(m)
