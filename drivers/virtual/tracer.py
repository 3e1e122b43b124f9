"""Backward ray tracing of a scene onto the monitors, in vectorised batches.

Every camera pixel shoots ``spp`` stratified, jittered rays (see
:mod:`drivers.virtual.geometry` for the camera contract). Rays advance one
generation at a time: each ray of a generation finds its next surface, and

* at a dielectric splits deterministically into a reflected and a refracted
  child weighted by the exact Fresnel reflectance (all reflected under total
  internal reflection), after Beer-Lambert absorption of the segment it
  travelled inside the medium;
* at a metal continues as one reflected child weighted by Schlick's RGB
  reflectance;
* at a diffuse surface ends, adding the room's Lambertian shading to the
  pixel's ambient light;
* meeting no object, ends on a monitor texel (a transport *deposit*), on a
  monitor's black back, or in the room (ambient light).

Children past ``max_depth`` surfaces, or whose RGB throughput has fallen
below ``min_weight`` in every channel, are dropped: that light is lost, as a
real camera would lose it among many faint paths.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from drivers.virtual import optics
from drivers.virtual.geometry import CAMERA_DISTANCE, MonitorShape, camera_rays, hit_monitors, stratified_jitter
from drivers.virtual.scenes import Dielectric, Diffuse, Metal, Room, Scene

#: Ray parameter below which a surface is the one the ray starts on.
EPSILON = 1e-7


class RayCamera(Protocol):
    """A camera that generates rays (:class:`~drivers.virtual.projection.PinholeCamera`)."""

    def rays(self, pixels: np.ndarray, jitter: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Origins and directions ``(P * S, 3)`` of pixels ``(P,)`` at jitters ``(P, S, 2)``, pixel-major."""
        ...


@dataclass(frozen=True)
class Deposits:
    """Light transport samples of one face, not yet summed.

    ``pixel (M,) int64`` flat camera pixel, ``texel (M,) int64`` flat texel
    ``v * N + u``, ``weight (M, 3) float64`` RGB weight (already divided by
    ``spp``). A pixel-texel pair may repeat.
    """

    pixel: np.ndarray
    texel: np.ndarray
    weight: np.ndarray


@dataclass(frozen=True)
class TraceResult:
    """What the rays of a whole image found.

    Attributes
    ----------
    shape : (H, W)
    texture_resolution : int
    faces : tuple of str
    deposits : dict of str to Deposits
        Per face, every ray that ended on that monitor's front.
    ambient : (H, W, 3) float64
        Radiance from the room (directly or through the object) and the
        shading of diffuse surfaces: the foreground colour ``F``.
    room_weight : (H, W, 3) float64
        Fraction of each pixel's throughput that reached the room.
    coverage : (H, W) float64
        Fraction of each pixel's rays whose first hit is an object.
    """

    shape: tuple[int, int]
    texture_resolution: int
    faces: tuple[str, ...]
    deposits: dict[str, Deposits]
    ambient: np.ndarray
    room_weight: np.ndarray
    coverage: np.ndarray


@dataclass(frozen=True)
class _Rays:
    """A generation of rays: origins, directions ``(n, 3)``, RGB throughput
    ``(n, 3)``, flat pixel ``(n,)`` and the index of the object they are
    inside ``(n,)`` (-1 in air)."""

    o: np.ndarray
    d: np.ndarray
    w: np.ndarray
    pixel: np.ndarray
    medium: np.ndarray

    def __len__(self) -> int:
        return len(self.pixel)

    def select(self, mask: np.ndarray) -> "_Rays":
        return _Rays(self.o[mask], self.d[mask], self.w[mask], self.pixel[mask], self.medium[mask])


def _concat(parts: list[_Rays]) -> _Rays:
    return _Rays(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("o", "d", "w", "pixel", "medium")))


class _Tally:
    """Per-image accumulators of one trace."""

    def __init__(self, pixels: int, faces: tuple[str, ...], shapes: Mapping[str, MonitorShape] | None) -> None:
        self.pixels = pixels
        self.faces = faces
        self.shapes = shapes
        self.ambient = np.zeros((pixels, 3))
        self.room = np.zeros((pixels, 3))
        self.first_hits = np.zeros(pixels)
        self.deposits: dict[str, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {f: [] for f in faces}

    def add(self, target: np.ndarray, pixel: np.ndarray, rgb: np.ndarray) -> None:
        for c in range(3):
            target[:, c] += np.bincount(pixel, weights=rgb[:, c], minlength=self.pixels)


def trace(
    scene: Scene,
    shape: tuple[int, int],
    texture_resolution: int,
    spp: int,
    faces: tuple[str, ...],
    seed: int,
    *,
    camera_distance: float = CAMERA_DISTANCE,
    camera: RayCamera | None = None,
    shapes: Mapping[str, MonitorShape] | None = None,
    max_depth: int = 8,
    min_weight: float = 1e-4,
    batch_rays: int = 1 << 18,
) -> TraceResult:
    """Trace every pixel of the camera through ``scene``.

    Parameters
    ----------
    scene : Scene
    shape : (H, W)
        Camera image size.
    texture_resolution : int
        Texels per monitor side, ``N``.
    spp : int
        Rays per pixel, stratified (see :func:`~drivers.virtual.geometry.stratified_jitter`).
    faces : tuple of str
        Monitors present; rays that would meet an absent one go on to the room.
    seed : int
        Seeds the jitter and the roughness; equal arguments give equal results.
    camera_distance : float
        ``Zc`` of the contract.
    camera : RayCamera, optional
        Generates the primary rays instead of the texture-aligned camera of
        the contract (``camera_distance`` then does not apply).
    shapes : mapping of face name to MonitorShape, optional
        Tilted or curved monitors; flat ones of the contract by default.
    max_depth : int
        Most surfaces a path may meet.
    min_weight : float
        Throughput below which a child ray is dropped.
    batch_rays : int
        Primary rays traced together, to bound memory. Each batch draws from
        its own random stream, so results are reproducible for equal
        ``batch_rays`` (keep the default) but not across different values.

    Returns
    -------
    TraceResult
    """
    h, w = shape
    tally = _Tally(h * w, faces, shapes)
    per_batch = max(1, batch_rays // spp)
    for b, start in enumerate(range(0, h * w, per_batch)):
        rng = np.random.default_rng([seed, b])
        pixels = np.arange(start, min(start + per_batch, h * w))
        jitter = stratified_jitter(spp, rng, len(pixels))
        o, d = camera_rays(shape, pixels, jitter, camera_distance) if camera is None else camera.rays(pixels, jitter)
        n = len(o)
        rays = _Rays(o, d, np.ones((n, 3)), np.repeat(pixels, spp), np.full(n, -1))
        _trace_batch(scene, rays, texture_resolution, max_depth, min_weight, rng, tally)

    def image(flat: np.ndarray) -> np.ndarray:
        return flat.reshape(h, w, *flat.shape[1:]) / spp

    deposits = {}
    for face, parts in tally.deposits.items():
        pixel, texel, weight = (np.concatenate(p) for p in zip(*parts)) if parts else _no_deposits()
        deposits[face] = Deposits(pixel, texel, weight / spp)
    return TraceResult(
        shape=(h, w),
        texture_resolution=texture_resolution,
        faces=faces,
        deposits=deposits,
        ambient=image(tally.ambient),
        room_weight=image(tally.room),
        coverage=image(tally.first_hits),
    )


def _no_deposits() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3))


def _trace_batch(
    scene: Scene,
    rays: _Rays,
    resolution: int,
    max_depth: int,
    min_weight: float,
    rng: np.random.Generator,
    tally: _Tally,
) -> None:
    """Follow one batch of camera rays generation by generation into ``tally``."""
    for depth in range(max_depth + 1):
        hit, t, normal = _next_surface(scene, rays)
        if depth == 0:
            tally.first_hits += np.bincount(rays.pixel[hit >= 0], minlength=tally.pixels)
        # An inside ray that finds no exit is a numerical corner case: drop it.
        _escape(rays.select((hit < 0) & (rays.medium < 0)), resolution, scene.room, tally)
        if depth == max_depth:
            return
        children = [
            _scatter(item.material, k, rays.select(hit == k), t[hit == k], normal[hit == k], scene.room, rng, tally)
            for k, item in enumerate(scene.objects)
            if np.any(hit == k)
        ]
        children = [c for c in children if len(c)]
        if not children:
            return
        rays = _concat(children)
        rays = rays.select(rays.w.max(axis=1) >= min_weight)


def _next_surface(scene: Scene, rays: _Rays) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The nearest surface ahead of each ray.

    Returns
    -------
    hit : (n,) int64
        Object index, -1 for none.
    t : (n,) float64
        Distance to it (``inf`` for none).
    normal : (n, 3) float64
        Its outward normal there.
    """
    n = len(rays)
    best = np.full(n, np.inf)
    hit = np.full(n, -1, dtype=np.int64)
    normal = np.zeros((n, 3))
    for k, item in enumerate(scene.objects):
        t_in, t_out, n_in, n_out = item.solid.interval(rays.o, rays.d)
        inside = rays.medium == k
        # From inside the next surface is the exit; from outside the entry, if
        # the ray meets the solid at all and does not start on it.
        t = np.where(inside, t_out, np.where(t_in <= t_out, t_in, np.inf))
        closer = (t > EPSILON) & (t < best)
        best[closer] = t[closer]
        hit[closer] = k
        normal[closer] = np.where(inside[closer, None], n_out[closer], n_in[closer])
    return hit, best, normal


def _escape(rays: _Rays, resolution: int, room: Room, tally: _Tally) -> None:
    """End rays that meet no object: on a monitor, its back, or the room."""
    face, texel = hit_monitors(rays.o, rays.d, tally.faces, resolution, tally.shapes)
    for k, name in enumerate(tally.faces):
        on = face == k
        if np.any(on):
            tally.deposits[name].append((rays.pixel[on], texel[on], rays.w[on]))
    out = face == -1
    tally.add(tally.ambient, rays.pixel[out], rays.w[out] * room.radiance(rays.d[out])[:, None])
    tally.add(tally.room, rays.pixel[out], rays.w[out])


def _scatter(
    material: Dielectric | Metal | Diffuse,
    index: int,
    rays: _Rays,
    t: np.ndarray,
    normal: np.ndarray,
    room: Room,
    rng: np.random.Generator,
    tally: _Tally,
) -> _Rays:
    """Interact rays with the surface of object ``index`` at distance ``t``.

    ``normal`` is the outward normal. Returns the child rays (possibly none).
    """
    p = rays.o + t[:, None] * rays.d
    if isinstance(material, Diffuse):
        shade = room.lambert(normal)[:, None] * np.asarray(material.albedo)
        tally.add(tally.ambient, rays.pixel, rays.w * shade)
        return rays.select(np.zeros(len(rays), dtype=bool))
    if isinstance(material, Metal):
        m = _facet_normals(rays.d, normal, material.roughness, rng)
        f = optics.fresnel_schlick(-optics.dot(rays.d, m), material.f0)
        return _Rays(p, optics.reflect(rays.d, m), rays.w * f, rays.pixel, rays.medium)

    inside = rays.medium == index
    w = rays.w.copy()
    w[inside] *= optics.beer_lambert(material.absorption, t[inside])
    facing = np.where(inside[:, None], -normal, normal)
    eta = np.where(inside, material.ior, 1.0 / material.ior)
    m = _facet_normals(rays.d, facing, material.roughness, rng, eta)
    f = optics.fresnel_dielectric(-optics.dot(rays.d, m), eta)
    reflected = _Rays(p, optics.reflect(rays.d, m), w * f[:, None], rays.pixel, rays.medium)
    direction, tir = optics.refract(rays.d, m, eta)
    through = ~tir
    refracted = _Rays(
        p[through],
        direction[through],
        w[through] * (1.0 - f[through, None]),
        rays.pixel[through],
        np.where(inside[through], -1, index),
    )
    return _concat([reflected, refracted])


def _facet_normals(
    d: np.ndarray,
    n: np.ndarray,
    roughness: float,
    rng: np.random.Generator,
    eta: np.ndarray | None = None,
) -> np.ndarray:
    """Shading normals of a rough surface, kept physically usable.

    A perturbed facet is kept only where the ray meets its front and the
    reflected (and, given ``eta``, the refracted) child leaves on the correct
    side of the true surface ``n``; elsewhere the smooth normal is used, so no
    child tunnels through the surface.

    Parameters
    ----------
    d : (n, 3) float64
        Incident directions.
    n : (n, 3) float64
        Geometric normals facing the ray.
    roughness : float
    rng : numpy.random.Generator
    eta : (n,) float64, optional
        Index ratio for a dielectric.

    Returns
    -------
    (n, 3) float64
    """
    if roughness <= 0.0:
        return n
    m = optics.perturb_normals(n, roughness, rng)
    ok = (optics.dot(d, m) < 0.0) & (optics.dot(optics.reflect(d, m), n) > 0.0)
    if eta is not None:
        t, tir = optics.refract(d, m, eta)
        ok &= tir | (optics.dot(t, n) < 0.0)
    return np.where(ok[:, None], m, n)
