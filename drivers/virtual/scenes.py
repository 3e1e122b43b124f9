"""Scenes for the virtual rig: objects, their materials, and the room around.

A :class:`Scene` is plain immutable data: solids from
:mod:`drivers.virtual.geometry` with a material each, plus the :class:`Room`
that lights whatever does not reach a monitor. :func:`build_scene` looks one
up by name in :data:`SCENES`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from drivers.virtual.geometry import ConvexSolid, box, finite_cylinder, lens, rotation, sphere
from envmatte.errors import SimulationError

RGB = tuple[float, float, float]


@dataclass(frozen=True)
class Dielectric:
    """Glass-like material: Fresnel-split into reflection and refraction.

    ``absorption`` is the Beer-Lambert coefficient per unit length, per RGB
    channel; ``roughness`` the RMS facet tilt (radians, see
    :func:`drivers.virtual.optics.perturb_normals`).
    """

    ior: float = 1.5
    absorption: RGB = (0.0, 0.0, 0.0)
    roughness: float = 0.0


@dataclass(frozen=True)
class Metal:
    """Conductor: reflects a Schlick fraction with RGB ``f0``, absorbs the rest."""

    f0: RGB = (0.91, 0.92, 0.92)
    roughness: float = 0.0


@dataclass(frozen=True)
class Diffuse:
    """Opaque Lambertian surface lit by the room only (monitors do not light it)."""

    albedo: RGB = (0.8, 0.8, 0.8)


Material = Dielectric | Metal | Diffuse


@dataclass(frozen=True)
class Room:
    """The dim room beyond the monitors: uniform ambient plus one soft lamp.

    Radiance toward a direction ``d`` is
    ``ambient + lamp * max(0, d . lamp_direction) ** lamp_exponent``:
    a broad overhead lobe that gives glass its highlights.
    """

    ambient: float = 0.03
    lamp: float = 3.0
    lamp_direction: tuple[float, float, float] = (0.0, 0.96, -0.28)
    lamp_exponent: float = 8.0

    def radiance(self, d: np.ndarray) -> np.ndarray:
        """Room radiance seen along directions.

        Parameters
        ----------
        d : (N, 3) float64
            Unit directions.

        Returns
        -------
        (N,) float64
        """
        lobe = np.maximum(0.0, d @ self._lamp_unit()) ** self.lamp_exponent
        return self.ambient + self.lamp * lobe

    def lambert(self, n: np.ndarray) -> np.ndarray:
        """Radiance of a white Lambertian surface lit by the room.

        The lamp lobe is treated as a distant source of the lobe's power,
        ``lamp * 2 pi / (exponent + 1)``, which is close for narrow lobes;
        the ambient part is exact (a uniform sky gives radiance ``ambient``).
        Nothing shadows: the scenes' objects are convex and apart.

        Parameters
        ----------
        n : (N, 3) float64
            Unit surface normals.

        Returns
        -------
        (N,) float64
            Multiply by the albedo for a coloured surface.
        """
        power = self.lamp * 2.0 / (self.lamp_exponent + 1.0)
        return self.ambient + power * np.maximum(0.0, n @ self._lamp_unit())

    def _lamp_unit(self) -> np.ndarray:
        direction = np.asarray(self.lamp_direction, dtype=np.float64)
        return direction / np.linalg.norm(direction)


@dataclass(frozen=True)
class SceneObject:
    """One solid with its material. Objects of a scene must not overlap."""

    solid: ConvexSolid
    material: Material


@dataclass(frozen=True)
class Scene:
    """Objects in the monitor box, and the room light."""

    name: str
    description: str
    objects: tuple[SceneObject, ...]
    room: Room = field(default_factory=Room)

    def without_objects(self) -> "Scene":
        """The same rig with the object taken away (for reference photographs)."""
        return Scene(f"{self.name} (empty)", "the rig with nothing in it", (), self.room)


CLEAR_GLASS = Dielectric(ior=1.5)


def _glass_sphere() -> Scene:
    # At radius 0.3 the pinhole's image would fall right on the backdrop and
    # every pixel would see the same spot; 0.25 keeps a usable inverted view.
    return Scene(
        "glass-sphere",
        "a solid sphere of clear glass (n = 1.5, radius 0.25): a ball lens showing the backdrop inverted, ~6x",
        (SceneObject(sphere((0.0, 0.0, 0.0), 0.25), CLEAR_GLASS),),
    )


def _magnifier() -> Scene:
    # Focal length ~0.8 exceeds the 0.5 to the backdrop, so the camera sees an
    # upright virtual image, magnified about twofold.
    return Scene(
        "magnifier",
        "a thick biconvex glass lens (rim radius ~0.33) showing the backdrop upright, magnified about 2x",
        (SceneObject(lens((0.0, 0.0, 0.0), curvature_radius=0.8, thickness=0.14), CLEAR_GLASS),),
    )


def _thick_lens() -> Scene:
    # f ~0.58: the pinhole's rays through it meet ~0.72 behind it, so moving the
    # backdrop back from 0.5 magnifies more and more until, past ~110 mm of the
    # stage, the image flips (the seed paper's figure 10).
    return Scene(
        "thick-lens",
        "a strong thick biconvex glass lens (f ~0.58, rim radius ~0.29): upright and magnified ~4x, "
        "more with the backdrop moved back, flipped past ~110 mm",
        (SceneObject(lens((0.0, 0.0, 0.0), curvature_radius=0.55, thickness=0.16), CLEAR_GLASS),),
    )


def _glass_cylinder() -> Scene:
    return Scene(
        "glass-cylinder",
        "a vertical capped cylinder of clear glass: flips and stretches the backdrop sideways, not vertically",
        (SceneObject(finite_cylinder((0.0, 0.0, 0.0), radius=0.22, height=0.6), CLEAR_GLASS),),
    )


def _tinted_glasses() -> Scene:
    tints = {
        -0.24: (0.2, 9.0, 9.0),  # red glass: absorbs green and blue
        0.0: (9.0, 0.2, 9.0),
        0.24: (9.0, 9.0, 0.2),
    }
    return Scene(
        "tinted-glasses",
        "three vertical glass rods side by side, of red, green and blue glass (per-channel absorption)",
        tuple(
            SceneObject(finite_cylinder((x, 0.0, 0.0), radius=0.1, height=0.6), Dielectric(1.5, absorption))
            for x, absorption in tints.items()
        ),
    )


def _rough_glass() -> Scene:
    return Scene(
        "rough-glass",
        "a thick glass plate with rough faces, slightly turned: each pixel sees a wide blurred region",
        (
            SceneObject(
                box((0.0, 0.0, 0.0), (0.26, 0.26, 0.06), rotation((0.0, 1.0, 0.0), 15.0)),
                Dielectric(1.5, roughness=0.2),
            ),
        ),
    )


def _mirror() -> Scene:
    # Normal (-1, 0, -1)/sqrt 2 sends the camera's +z view to -x: the left sidedrop.
    return Scene(
        "mirror",
        "an aluminium plate turned 45 degrees about the vertical, reflecting the left sidedrop into the camera",
        (
            SceneObject(
                box((0.0, 0.0, 0.0), (0.24, 0.24, 0.01), rotation((0.0, 1.0, 0.0), 45.0)),
                Metal(),
            ),
        ),
    )


def _tilted_plate() -> Scene:
    # Seen 70 degrees off its normal, the front face reflects about a quarter of the light (Fresnel at grazing
    # incidence) 40 degrees aside, onto the backdrop's other half, while the rest passes through the plate to
    # the backdrop behind it: each covered pixel sees two separated regions of the backdrop (the seed's
    # figure 9, a tilted drinking glass). The tilt of 12 degrees about x parts the regions in rows as well as
    # columns; the tint colours the light that crossed the glass, not the reflection, so the two regions'
    # coefficients differ in colour.
    return Scene(
        "tilted-plate",
        "a plate of tinted glass seen 70 degrees off its normal: the backdrop through it and, a quarter as "
        "bright and white, reflected in its face (two regions a pixel)",
        (
            SceneObject(
                box((0.15, 0.0, 0.0), (0.3, 0.22, 0.03), rotation((0.0, 1.0, 0.0), 70.0) @ rotation((1.0, 0.0, 0.0), 12.0)),
                Dielectric(1.5, absorption=(6.0, 0.5, 3.0)),
            ),
        ),
    )


def _diffuse() -> Scene:
    return Scene(
        "diffuse",
        "an opaque matte clay-coloured cube, turned, lit by the room lamp: no light transport at all",
        (
            SceneObject(
                box((0.0, 0.0, 0.0), (0.18, 0.18, 0.18), rotation((1.0, 2.0, 0.5), 35.0)),
                Diffuse((0.75, 0.55, 0.4)),
            ),
        ),
    )


#: Scene builders by name.
SCENES: dict[str, Callable[[], Scene]] = {
    "glass-sphere": _glass_sphere,
    "magnifier": _magnifier,
    "thick-lens": _thick_lens,
    "glass-cylinder": _glass_cylinder,
    "tinted-glasses": _tinted_glasses,
    "rough-glass": _rough_glass,
    "mirror": _mirror,
    "diffuse": _diffuse,
    "tilted-plate": _tilted_plate,
}


def scene_names() -> tuple[str, ...]:
    """Names :func:`build_scene` knows."""
    return tuple(SCENES)


def build_scene(name: str) -> Scene:
    """The scene called ``name``.

    Raises
    ------
    SimulationError
        For an unknown name; the message lists the known ones.
    """
    try:
        builder = SCENES[name]
    except KeyError:
        raise SimulationError(f"unknown scene {name!r}; known scenes: {', '.join(scene_names())}") from None
    return builder()
