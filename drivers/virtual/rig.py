"""The virtual rig: mock capture hardware that renders physics, not the matte model.

A pinhole camera looks at a backdrop monitor (and sidedrop monitors out of its
view) through an object; the geometry contract is in the docstring of
:mod:`drivers.virtual.geometry`. Rays traced through the object give each
pixel its true footprint on the monitors, gathered once per scene into sparse
light-transport matrices (:mod:`drivers.virtual.transport`); photographs of
any displayed images are then cheap matrix products, passed through a
:class:`~drivers.virtual.camera.VirtualCamera`.

Example::

    rig = VirtualRig("magnifier", resolution=32, texture_resolution=64, spp=4)
    shot = rig.photograph({"back": pattern}, with_object=True)   # (32, 32, 3) uint16
    ref = rig.photograph({"back": pattern}, with_object=False)   # the reference image
    truth = rig.ground_truth({"back": new_background})           # (32, 32, 3) float32

The backdrop at a depth
-----------------------
``backdrop_depth_mm`` moves the backdrop back by that many millimetres of the
stage (the geometry moves, the camera does not; see
:mod:`drivers.virtual.geometry`); :meth:`VirtualRig.at_depth` is the same rig
with the backdrop elsewhere, traced afresh, so its :meth:`ground_truth` is
the physics of a background at that depth.

A rig like a real one
---------------------
Given ``realism`` (a :class:`~drivers.virtual.realism.Realism`, e.g.
``PRESETS["realistic"]``), the camera is instead a posed
:class:`~drivers.virtual.projection.PinholeCamera` of any ``(H, W)`` with
lens distortion, the monitors are tilted and curved with photometry of their
own, and the sensor is a :class:`~drivers.virtual.sensor.RealisticSensor`.
A photograph is then ::

    sensor.capture(transport.render(emitted(images)))

where :meth:`VirtualRig.emitted` turns display values into each monitor's
emitted radiance (every face of the rig emits, a face left out showing 0,
that is its black level). The truths that calibration must recover are
published: :meth:`VirtualRig.texture_coordinates` (registration),
``rig.sensor.curve`` and ``rig.sensor.crosstalk`` (camera response and
cross-talk), ``rig.realism.monitor(face)`` (monitor photometry) and
``rig.optics`` (intrinsics, distortion, pose).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from functools import cached_property

import numpy as np

from drivers.virtual.camera import VirtualCamera
from drivers.virtual.geometry import (
    BOX_HALF, CAMERA_DISTANCE, FACES, FLAT, MM_PER_UNIT, MonitorShape, camera_rays, monitor_coordinates, view_scale,
)
from drivers.virtual.margin import CodeView, code_view
from drivers.virtual.projection import PinholeCamera
from drivers.virtual.realism import Realism
from drivers.virtual.scenes import Scene, build_scene
from drivers.virtual.sensor import RealisticSensor
from drivers.virtual.tracer import trace
from drivers.virtual.transport import LightTransport, build_transport, check_rig
from envmatte.errors import SimulationError


class VirtualRig:
    """A scene in the monitor box, photographed by a virtual camera.

    Parameters
    ----------
    scene : str or Scene
        A scene name (see :func:`~drivers.virtual.scenes.scene_names`) or a scene.
    resolution : int or (H, W)
        Camera image size; an int gives a square image.
    texture_resolution : int, optional
        Texels per monitor side, ``N``; defaults to the image width. A finer
        texture than the camera (e.g. 2x or 4x) resolves footprints smaller
        than a pixel, as magnifying objects need.
    spp : int
        Rays per pixel.
    faces : tuple of str
        Monitors present.
    camera : VirtualCamera or RealisticSensor, optional
        The sensor; if omitted a fresh default ``VirtualCamera``, or with
        ``realism`` the sensor of ``realism.camera``.
    seed : int
        Seeds the ray jitter and roughness.
    camera_distance : float
        ``Zc``: the pinhole is at ``(0, 0, -Zc)`` (texture-aligned camera only).
    realism : Realism, optional
        A camera and monitors like a real rig's (see the module notes); None
        for the texture-aligned camera and ideal monitors of the contract.
    backdrop_depth_mm : float
        How far the stage has moved the backdrop back from the contract's
        plane, in millimetres, 0 or more.

    Raises
    ------
    SimulationError
        For an unknown scene or an impossible rig.
    """

    def __init__(
        self,
        scene: str | Scene,
        resolution: int | tuple[int, int] = 64,
        texture_resolution: int | None = None,
        spp: int = 16,
        faces: tuple[str, ...] = tuple(FACES),
        camera: VirtualCamera | RealisticSensor | None = None,
        seed: int = 0,
        camera_distance: float = CAMERA_DISTANCE,
        *,
        realism: Realism | None = None,
        backdrop_depth_mm: float = 0.0,
    ) -> None:
        if not backdrop_depth_mm >= 0.0:
            raise SimulationError(
                f"the stage moves the backdrop back: backdrop_depth_mm must be 0 or more, got {backdrop_depth_mm}"
            )
        self.backdrop_depth_mm = float(backdrop_depth_mm)
        self.scene = build_scene(scene) if isinstance(scene, str) else scene
        self.shape = (resolution, resolution) if isinstance(resolution, int) else tuple(resolution)
        self.texture_resolution = self.shape[1] if texture_resolution is None else texture_resolution
        self.spp = spp
        self.faces = tuple(faces)
        self.seed = seed
        self.camera_distance = camera_distance
        check_rig(self.shape, self.texture_resolution, spp, self.faces, camera_distance)
        self.realism = realism
        #: The ray geometry: None for the texture-aligned camera, else a PinholeCamera.
        self.optics: PinholeCamera | None = None if realism is None else realism.camera.pinhole(self.shape)
        if camera is None:
            camera = VirtualCamera() if realism is None else realism.camera.sensor(self.shape)
        self.camera = camera
        self._code_views: dict[bool, CodeView] = {}  # with the object, without

    @property
    def sensor(self) -> VirtualCamera | RealisticSensor:
        """The sensor (the same object as :attr:`camera`)."""
        return self.camera

    def _build(self, scene: Scene) -> LightTransport:
        return build_transport(
            scene,
            self.shape,
            self.texture_resolution,
            self.spp,
            self.faces,
            self.seed,
            self.camera_distance,
            camera=self.optics,
            shapes=self.shapes,
        )

    @cached_property
    def shapes(self) -> dict[str, MonitorShape] | None:
        """Each monitor's departure from the contract (tilt, curvature, the backdrop's depth), or None for none."""
        shapes = {} if self.realism is None else dict(self.realism.shapes)
        if self.backdrop_depth_mm and "back" in self.faces:
            offset = self.backdrop_depth_mm / MM_PER_UNIT
            # A real monitor keeps its size; the texture-aligned one keeps filling the view.
            scale = 1.0 if self.realism is not None else view_scale(offset, self.camera_distance)
            shapes["back"] = replace(shapes.get("back", FLAT), offset=offset, scale=scale)
        return shapes or None

    @property
    def perspective_mm(self) -> float | None:
        """How texture fractions scale with the backdrop's depth, for :func:`extraction.depth.join_mattes`.

        The texture-aligned camera's fractions are of its view, which widens
        with distance: the pinhole's distance to the backdrop at stage 0, in
        mm. A rig like a real one moves a monitor that keeps its size: None.
        """
        return (self.camera_distance + BOX_HALF) * MM_PER_UNIT if self.realism is None else None

    def at_depth(self, backdrop_depth_mm: float) -> "VirtualRig":
        """This rig (scene, camera, sensor, seed) with the backdrop moved to ``backdrop_depth_mm``."""
        return VirtualRig(
            self.scene, self.shape, self.texture_resolution, self.spp, self.faces, self.camera, self.seed,
            self.camera_distance, realism=self.realism, backdrop_depth_mm=backdrop_depth_mm,
        )  # fmt: skip

    @cached_property
    def transport(self) -> LightTransport:
        """Light transport with the object in place (traced on first use)."""
        return self._build(self.scene)

    @cached_property
    def empty(self) -> LightTransport:
        """Light transport of the empty rig: each pixel sees its own backdrop cell."""
        return self._build(self.scene.without_objects())

    def photograph(
        self,
        images: Mapping[str, np.ndarray],
        *,
        with_object: bool,
        rng: np.random.Generator | None = None,
        code: int | None = None,
    ) -> np.ndarray:
        """Show ``images`` on the monitors and take a picture.

        Parameters
        ----------
        images : mapping of face name to (N, N, 3) float array
            Display values in [0, 1] per monitor (linear RGB for ideal
            monitors); faces left out show 0.
        with_object : bool
            False for a reference photograph of the empty rig.
        rng : numpy.random.Generator, optional
            Draws the sensor noise (see :meth:`VirtualCamera.capture`).
        code : int, optional
            The frame code the backdrop's margin shows (:mod:`drivers.virtual.margin`;
            only a posed camera sees the margin).

        Returns
        -------
        (H, W, 3) uint16
            Stored values; see :attr:`VirtualCamera.response`.
        """
        transport = self.transport if with_object else self.empty
        radiance = transport.render(self.emitted(images))
        if code is not None and self.optics is not None:
            if with_object not in self._code_views:
                scene = self.scene if with_object else None
                self._code_views[with_object] = code_view(self.optics, self.shapes["back"], self.texture_resolution, scene)
            radiance = radiance + self._code_views[with_object].light(code, self.realism.monitor("back"))
        return self.camera.capture(radiance, rng=rng)

    def emitted(self, images: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The radiance the monitors emit when they show display values ``images``.

        Ideal monitors (no ``realism``) emit what they show, and faces left
        out stay dark. With ``realism`` every face of the rig emits through
        its :meth:`~drivers.virtual.realism.MonitorModel.emit`, a face left
        out showing 0 (its black level).

        Returns
        -------
        dict of face name to (N, N, 3) float32
        """
        if self.realism is None:
            return dict(images)
        n = self.texture_resolution
        dark = np.zeros((n, n, 3), np.float32)
        return {face: self.realism.monitor(face).emit(images.get(face, dark)) for face in self.faces}

    def ground_truth(self, images: Mapping[str, np.ndarray]) -> np.ndarray:
        """The object over a background that *emits* ``images``: linear, noiseless radiance at the lens.

        ``images`` are radiance, not display values: no monitor photometry,
        vignetting, cross-talk, noise or response is applied, so this is what
        compositing should produce from a matte and that background.
        ``ground_truth(rig.emitted(shown))`` is the noiseless radiance behind
        ``photograph(shown, with_object=True)``.

        Returns
        -------
        (H, W, 3) float32
        """
        return self.transport.render(images)

    def landings(self, offsets: np.ndarray, *, texels: int = 1 << 12) -> np.ndarray:
        """Where the brightest path of each pixel's ray through a given sub-pixel point lands on the backdrop.

        One ray per pixel and offset, traced through the scene like the
        photographs' rays: the truth of which way a pixel's footprint faces
        (e.g. whether it flips between two depths of the backdrop).

        Parameters
        ----------
        offsets : (K, 2) float
            Points ``(a, b)`` in ``[0, 1)^2`` of every pixel (``a`` along columns).
        texels : int
            Precision: landings are texel centres of a ``texels``-square grid.

        Returns
        -------
        (K, H, W, 2) float64
            ``(u, v)`` in texture fractions; NaN where no path of the ray
            reaches the backdrop's front.
        """
        h, w = self.shape
        out = np.full((len(offsets), h * w, 2), np.nan)
        for k, offset in enumerate(np.asarray(offsets, np.float64)):
            result = trace(
                self.scene, self.shape, texels, 1, self.faces, self.seed, camera=_FixedPoint(self, offset),
                shapes=self.shapes,
            )  # fmt: skip
            hits = result.deposits.get("back")
            if hits is None or not len(hits.pixel):
                continue
            order = np.lexsort((hits.weight.sum(axis=1), hits.pixel))  # by pixel, brightest last
            best = order[np.r_[hits.pixel[order][1:] != hits.pixel[order][:-1], True]]
            row, col = np.divmod(hits.texel[best], texels)
            out[k, hits.pixel[best]] = np.stack([col + 0.5, row + 0.5], axis=-1) / texels
        return out.reshape(len(offsets), h, w, 2)

    def backdrop_corners(self) -> np.ndarray:
        """Where the backdrop's corners are in the image, with the object absent.

        Returns
        -------
        (4, 2) float64
            Image coordinates ``(x, y)`` (pixel ``(i, j)``'s centre at
            ``(j, i)``, as in :mod:`~drivers.virtual.projection`) of texture
            corners ``(u, v) = (0, 0), (N, 0), (N, N), (0, N)``. They may lie
            outside the image.
        """
        if self.optics is None:
            h, w = self.shape
            return np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]]) - 0.5
        return self.optics.project(self.shapes.get("back", FLAT).corners(FACES["back"]))

    def texture_coordinates(self, *, corners: bool = False) -> np.ndarray:
        """Where each pixel centre sees the backdrop, with the object absent: the truth of registration.

        Traced through the same camera model (pose, distortion) and monitor
        shape as the photographs, one ray per point.

        Parameters
        ----------
        corners : bool
            False for pixel centres; True for pixel corners, so that pixel
            ``(i, j)``'s footprint on the backdrop is the quadrilateral of
            corners ``[i, j], [i, j + 1], [i + 1, j + 1], [i + 1, j]``.

        Returns
        -------
        (H, W, 2) or (H + 1, W + 1, 2) float64
            ``(u, v)`` in texels (``u`` along columns, texel ``(v, u)`` covers
            ``[u, u + 1) x [v, v + 1)``); NaN where the ray does not land on
            the backdrop's front (it meets the room or another monitor).
        """
        h, w = self.shape
        rows, cols = h + corners, w + corners
        if self.optics is not None:
            o, d = self.optics.rays_through(self.optics.pixel_grid(corners=corners).reshape(-1, 2))
        else:
            # The texture camera's jitter (a, b) is the point (j + a, i + b) of its backdrop cell grid.
            shift = 0.0 if corners else 0.5
            ii, jj = np.divmod(np.arange(rows * cols), cols)
            grid = np.stack([jj + shift, ii + shift], axis=-1)[:, None, :] / np.array([w, h])
            o, d = camera_rays((1, 1), np.zeros(rows * cols, np.int64), grid, self.camera_distance)
        face, u, v = monitor_coordinates(o, d, self.faces, self.shapes)
        uv = np.stack([u, v], axis=-1) * self.texture_resolution
        back = self.faces.index("back") if "back" in self.faces else -3
        uv[face != back] = np.nan
        return uv.reshape(rows, cols, 2)


class _FixedPoint:
    """The rig's camera shooting every pixel's ray through one sub-pixel point, whatever jitter it is given."""

    def __init__(self, rig: VirtualRig, offset: np.ndarray) -> None:
        self.rig = rig
        self.offset = offset

    def rays(self, pixels: np.ndarray, jitter: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        fixed = np.broadcast_to(self.offset, jitter.shape)
        if self.rig.optics is not None:
            return self.rig.optics.rays(pixels, fixed)
        return camera_rays(self.rig.shape, pixels, fixed, self.rig.camera_distance)
