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
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import cached_property

import numpy as np

from drivers.virtual.camera import VirtualCamera
from drivers.virtual.geometry import CAMERA_DISTANCE, FACES
from drivers.virtual.scenes import Scene, build_scene
from drivers.virtual.transport import LightTransport, build_transport, check_rig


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
    camera : VirtualCamera, optional
        The sensor; a fresh default camera if omitted.
    seed : int
        Seeds the ray jitter and roughness.
    camera_distance : float
        ``Zc``: the pinhole is at ``(0, 0, -Zc)``.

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
        camera: VirtualCamera | None = None,
        seed: int = 0,
        camera_distance: float = CAMERA_DISTANCE,
    ) -> None:
        self.scene = build_scene(scene) if isinstance(scene, str) else scene
        self.shape = (resolution, resolution) if isinstance(resolution, int) else tuple(resolution)
        self.texture_resolution = self.shape[1] if texture_resolution is None else texture_resolution
        self.spp = spp
        self.faces = tuple(faces)
        self.camera = VirtualCamera() if camera is None else camera
        self.seed = seed
        self.camera_distance = camera_distance
        check_rig(self.shape, self.texture_resolution, spp, self.faces, camera_distance)

    def _build(self, scene: Scene) -> LightTransport:
        return build_transport(
            scene, self.shape, self.texture_resolution, self.spp, self.faces, self.seed, self.camera_distance
        )

    @cached_property
    def transport(self) -> LightTransport:
        """Light transport with the object in place (traced on first use)."""
        return self._build(self.scene)

    @cached_property
    def empty(self) -> LightTransport:
        """Light transport of the empty rig: each pixel sees its own backdrop cell."""
        return self._build(self.scene.without_objects())

    def photograph(
        self, images: Mapping[str, np.ndarray], *, with_object: bool, rng: np.random.Generator | None = None
    ) -> np.ndarray:
        """Show ``images`` on the monitors and take a picture.

        Parameters
        ----------
        images : mapping of face name to (N, N, 3) float array
            Linear RGB in [0, 1] per monitor; faces left out are dark.
        with_object : bool
            False for a reference photograph of the empty rig.
        rng : numpy.random.Generator, optional
            Draws the sensor noise (see :meth:`VirtualCamera.capture`).

        Returns
        -------
        (H, W, 3) uint16
            Stored values; see :attr:`VirtualCamera.response`.
        """
        transport = self.transport if with_object else self.empty
        return self.camera.capture(transport.render(images), rng=rng)

    def ground_truth(self, images: Mapping[str, np.ndarray]) -> np.ndarray:
        """The object over ``images``, as linear, noiseless radiance.

        Returns
        -------
        (H, W, 3) float32
        """
        return self.transport.render(images)
