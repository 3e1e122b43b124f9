"""The light-transport matrices of a scene, and rendering with them.

Light is linear: whatever the monitors show, the camera sees ::

    C = ambient + sum_faces T_face @ image_face      (per RGB channel)

with ``T_face`` a sparse ``(H*W, N*N)`` matrix of how much of each texel's
radiance reaches each pixel. Tracing fills the matrices once per scene; any
displayed image then renders in milliseconds, and the same matrices give the
ground-truth photograph of the object over any new background.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import scipy.ndimage
import scipy.sparse

from drivers.virtual.geometry import BOX_HALF, CAMERA_DISTANCE, FACES, MonitorShape
from drivers.virtual.scenes import Scene
from drivers.virtual.tracer import RayCamera, TraceResult, trace
from envmatte.errors import SimulationError


@dataclass(frozen=True)
class LightTransport:
    """Per-face sparse transport plus the light that does not come from a monitor.

    Attributes
    ----------
    faces : tuple of str
        Monitors of the rig, e.g. ``("back", "left", "right")``.
    matrices : dict of str to tuple of 3 scipy.sparse.csr_matrix
        Per face, per RGB channel, ``(H*W, N*N) float32``: row ``i * W + j``
        is camera pixel ``(i, j)``, column ``v * N + u`` texel ``(v, u)``.
    ambient : (H, W, 3) float32
        Radiance reaching each pixel from the room and diffuse shading (``F``).
    coverage : (H, W) float32
        Fraction of each pixel's rays that first hit an object (true alpha).
    room_weight : (H, W, 3) float32
        Fraction of each pixel's rays' throughput that reached the room.
    shape : (H, W)
    texture_resolution : int
        ``N``.
    """

    faces: tuple[str, ...]
    matrices: dict[str, tuple[scipy.sparse.csr_matrix, ...]]
    ambient: np.ndarray
    coverage: np.ndarray
    room_weight: np.ndarray
    shape: tuple[int, int]
    texture_resolution: int

    @classmethod
    def from_trace(cls, result: TraceResult) -> "LightTransport":
        """Sum a trace's deposits into CSR matrices (duplicates summed in float64)."""
        h, w = result.shape
        n = result.texture_resolution
        matrices = {}
        for face in result.faces:
            dep = result.deposits[face]
            matrices[face] = tuple(
                scipy.sparse.csr_matrix(
                    (dep.weight[:, c], (dep.pixel, dep.texel)), shape=(h * w, n * n), dtype=np.float64
                ).astype(np.float32)
                for c in range(3)
            )
        return cls(
            faces=result.faces,
            matrices=matrices,
            ambient=result.ambient.astype(np.float32),
            coverage=result.coverage.astype(np.float32),
            room_weight=result.room_weight.astype(np.float32),
            shape=result.shape,
            texture_resolution=n,
        )

    def render(self, images: Mapping[str, np.ndarray]) -> np.ndarray:
        """The noiseless linear radiance the camera sees.

        Parameters
        ----------
        images : mapping of face name to (N, N, 3) array
            Linear RGB radiance each monitor emits, row 0 at the top; a face
            left out emits nothing. (:meth:`VirtualRig.emitted
            <drivers.virtual.rig.VirtualRig.emitted>` turns display values
            into this through each monitor's photometry.)

        Returns
        -------
        (H, W, 3) float32

        Raises
        ------
        SimulationError
            For a face the rig lacks or an image of the wrong shape.
        """
        n = self.texture_resolution
        out = self.ambient.reshape(-1, 3).astype(np.float32)
        for face, image in images.items():
            if face not in self.faces:
                raise SimulationError(f"this rig has no {face!r} monitor; its faces are {', '.join(self.faces)}")
            texels = np.asarray(image, dtype=np.float32)
            if texels.shape != (n, n, 3):
                raise SimulationError(
                    f"the image for face {face!r} has shape {texels.shape}; the monitors show ({n}, {n}, 3)"
                )
            texels = texels.reshape(n * n, 3)
            for c, matrix in enumerate(self.matrices[face]):
                out[:, c] += matrix @ texels[:, c]
        return out.reshape(*self.shape, 3)

    def face_weight(self, face: str) -> np.ndarray:
        """Total transport from one face per pixel: what a white monitor gives.

        Returns
        -------
        (H, W, 3) float32
        """
        sums = [np.asarray(m.sum(axis=1)).ravel() for m in self.matrices[face]]
        return np.stack(sums, axis=-1).reshape(*self.shape, 3).astype(np.float32)

    def regions(self, face: str, *, least: float = 0.05) -> np.ndarray:
        """How many separated regions of a face each pixel sees: texels it draws light from that touch
        (eight-connected) are one region, counted where it carries at least ``least`` of the light (the
        channels' mean), ``(H, W) int64``. A pixel that sees a monitor through an object and in a
        reflection on it sees two (the seed's figure 9)."""
        n = self.texture_resolution
        weight = sum(self.matrices[face]).tocsr() / 3.0
        out = np.zeros(self.shape[0] * self.shape[1], np.int64)
        for p in np.flatnonzero(np.diff(weight.indptr)):
            row = slice(weight.indptr[p], weight.indptr[p + 1])
            v, u = np.divmod(weight.indices[row], n)
            image = np.zeros((np.ptp(v) + 1, np.ptp(u) + 1))  # the texels' bounding box
            np.add.at(image, (v - v.min(), u - u.min()), weight.data[row])
            labels, count = scipy.ndimage.label(image > 0, structure=np.ones((3, 3)))
            out[p] = np.sum(scipy.ndimage.sum_labels(image, labels, np.arange(1, count + 1)) >= least)
        return out.reshape(self.shape)


def check_rig(
    shape: tuple[int, int],
    texture_resolution: int,
    spp: int,
    faces: tuple[str, ...],
    camera_distance: float,
) -> None:
    """Refuse a rig that cannot be built; see :func:`build_transport` for the arguments.

    Raises
    ------
    SimulationError
        Naming what is wrong.
    """
    if len(shape) != 2 or min(*shape, texture_resolution, spp) < 1:
        raise SimulationError(
            "image size (H, W), texture resolution and spp must be positive integers, "
            f"got {shape}, {texture_resolution}, {spp}"
        )
    if any(f not in FACES for f in faces) or len(set(faces)) != len(faces):
        raise SimulationError(f"faces must be distinct names among {', '.join(FACES)}, got {faces}")
    if camera_distance <= BOX_HALF:
        raise SimulationError(
            f"the camera must stand outside the monitor box (distance > {BOX_HALF}), got {camera_distance}"
        )


def build_transport(
    scene: Scene,
    shape: tuple[int, int],
    texture_resolution: int,
    spp: int,
    faces: tuple[str, ...] = tuple(FACES),
    seed: int = 0,
    camera_distance: float = CAMERA_DISTANCE,
    *,
    camera: RayCamera | None = None,
    shapes: Mapping[str, MonitorShape] | None = None,
) -> LightTransport:
    """Trace ``scene`` and gather its light transport.

    The parameters are :func:`~drivers.virtual.tracer.trace`'s, checked
    first: ``faces`` distinct, from ``"back"``, ``"left"``, ``"right"``; the
    pinhole at ``camera_distance`` outside the monitor box; a ``camera`` of
    its own (e.g. :class:`~drivers.virtual.projection.PinholeCamera`) has
    ``shape`` as its image size.

    Raises
    ------
    SimulationError
        For an impossible rig (:func:`check_rig`).
    """
    faces = tuple(faces)
    check_rig(shape, texture_resolution, spp, faces, camera_distance)
    result = trace(
        scene,
        tuple(shape),
        texture_resolution,
        spp,
        faces,
        seed,
        camera_distance=camera_distance,
        camera=camera,
        shapes=shapes,
    )
    return LightTransport.from_trace(result)
