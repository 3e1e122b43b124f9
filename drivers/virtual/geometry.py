"""Geometry of the virtual rig: camera, monitors and analytic convex solids.

The contract (other code relies on it)
--------------------------------------
* World: ``x`` right, ``y`` up, ``z`` away from the camera. A pinhole camera
  sits at ``(0, 0, -Zc)`` (``Zc = 3.0`` by default) looking along ``+z``.
* Backdrop face ``"back"``: a square monitor in the plane ``z = +0.5`` with
  ``x, y`` in ``[-0.5, 0.5]``, emitting toward ``-z``. Texture column
  ``u = (x + 0.5) N``, row ``v = (0.5 - y) N`` (row 0 at the top), ``N`` the
  texture resolution in texels per side.
* Camera image ``H x W``: pixel (row ``i``, column ``j``) with jitter
  ``(a, b)`` in ``[0, 1)^2`` shoots its ray from the pinhole through the
  backdrop point ``x = (j + a)/W - 0.5``, ``y = 0.5 - (i + b)/H``,
  ``z = 0.5``. With no object a pixel sees exactly its own cell of the
  backdrop: photographs are already in the backdrop's texture frame, and an
  empty-scene photograph of a pattern is that pattern box-filtered onto the
  pixel grid.
* Face ``"left"``: plane ``x = -0.5``, ``y, z`` in ``[-0.5, 0.5]``, emitting
  toward ``+x``; ``u = (z + 0.5) N``, ``v = (0.5 - y) N``. Face ``"right"``:
  plane ``x = +0.5``, emitting toward ``-x``; ``u = (0.5 - z) N``,
  ``v = (0.5 - y) N`` (as a person inside the box sees the screens). The
  sides lie outside the camera frustum: the camera sees them only through
  the object.
* The backdrop at a depth: the stage moves the backdrop back along ``+z``
  by ``offset`` (:attr:`MonitorShape.offset`; ``MM_PER_UNIT`` millimetres
  per rig unit), the camera stays. The texture-aligned camera's backdrop
  grows with the distance (:func:`view_scale`) so that it still fills the
  view, and photographs stay in its texture frame: with no object a pixel
  sees its own cell at every depth, and texture fractions at a depth are
  fractions of the camera's view there. A rig like a real one moves its
  monitor as it is.
* Monitors emit radiance equal to the displayed linear RGB value in
  ``[0, 1]``, from their front side only; their backs are black. Objects sit
  near the origin, about 0.3 in radius.

A rig like a real one (opt-in)
------------------------------
The above is the default. A rig given a
:class:`~drivers.virtual.realism.Realism` departs from it where a real rig
does, and only there:

* the camera is a :class:`~drivers.virtual.projection.PinholeCamera`: any
  image size ``H x W`` (independent of ``N``), posed anywhere in front of
  the box, with OpenCV's intrinsics and lens distortion; pixel (row ``i``,
  column ``j``) with jitter ``(a, b)`` shoots its ray through the image point
  ``(j + a - 0.5, i + b - 0.5)``. The backdrop is a quadrilateral in the
  photograph, the room (and the side monitors, obliquely) around it;
* each monitor may be tilted about its centre and bulge a little
  (:class:`MonitorShape`), its texture coordinates staying on its own
  surface (arc length across, height down); its corners are those of the
  flat face, tilted;
* a displayed value ``d`` emits ``black + primaries @ d**gamma`` per monitor
  (:meth:`~drivers.virtual.realism.MonitorModel.emit`).

The backdrop's texture coordinate of every camera pixel is then published
by :meth:`~drivers.virtual.rig.VirtualRig.texture_coordinates`.

Solids
------
A :class:`ConvexSolid` is the intersection of convex primitives (sphere,
slab between two parallel planes, infinite cylinder). A ray meets each
primitive in one interval of its parameter; the solid's interval is the
intersection of those, and the normal at each end is that of the primitive
that bounds it. Sphere, biconvex lens, finite cylinder and rotated box all
come from this one mechanism.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from drivers.virtual.optics import dot, normalize
from envmatte.errors import SimulationError

#: Distance of the pinhole in front of the box centre (the camera is at z = -Zc).
CAMERA_DISTANCE = 3.0
#: Half the side of the monitor box: monitors lie on the planes |x|, z = 0.5.
BOX_HALF = 0.5
#: Millimetres per rig unit (the monitors are 500 mm wide), for stage positions.
MM_PER_UNIT = 500.0

Interval = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""``(t_in, t_out, n_in, n_out)``: entry and exit ray parameters ``(N,)`` and
outward unit normals there ``(N, 3)``. A miss is an empty interval,
``t_in > t_out`` (``+inf`` and ``-inf``)."""


def _empty(n: int) -> Interval:
    zeros = np.zeros((n, 3))
    return np.full(n, np.inf), np.full(n, -np.inf), zeros, zeros.copy()


def _quadratic_roots(
    oc: np.ndarray, d: np.ndarray, b: np.ndarray, disc: np.ndarray, a: np.ndarray | float
) -> Interval:
    """Interval of a round primitive from its quadratic ``a t^2 + 2 b t + c``.

    ``oc`` and ``d`` are the origin (relative to the centre) and direction as
    seen across the primitive (for a cylinder, with the axial part removed),
    so that the outward normal at ``t`` is along ``oc + t d``; rows with
    ``disc < 0`` miss.
    """
    hit = disc >= 0.0
    root = np.sqrt(np.where(hit, disc, 0.0))
    near, far = (-b - root) / a, (-b + root) / a
    n_near, n_far = _unit(oc + near[:, None] * d), _unit(oc + far[:, None] * d)
    return np.where(hit, near, np.inf), np.where(hit, far, -np.inf), n_near, n_far


def _unit(v: np.ndarray) -> np.ndarray:
    # Normalising (rather than dividing by the radius) keeps normals unit when
    # a point drifts off the surface, which otherwise compounds over bounces.
    length = np.sqrt(dot(v, v))[:, None]
    return v / np.where(length > 0.0, length, 1.0)


@dataclass(frozen=True)
class Sphere:
    """The ball ``|p - center| <= radius``."""

    center: tuple[float, float, float]
    radius: float

    def interval(self, o: np.ndarray, d: np.ndarray) -> Interval:
        """Where rays ``o + t d`` are inside the ball.

        Parameters
        ----------
        o, d : (N, 3) float64
            Origins and unit directions.

        Returns
        -------
        Interval
        """
        oc = o - np.asarray(self.center)
        b = dot(oc, d)
        disc = b**2 - (dot(oc, oc) - self.radius**2)
        return _quadratic_roots(oc, d, b, disc, 1.0)

    def meets(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Whether rays ``o + t d`` (``(N, 3)``) reach the ball at some ``t > 0``; ``(N,) bool``."""
        oc = o - np.asarray(self.center)
        b = dot(oc, d)
        c = dot(oc, oc) - self.radius**2
        return (b**2 >= c) & ((c < 0.0) | (b < 0.0))


@dataclass(frozen=True)
class Slab:
    """The region ``low <= normal . p <= high`` between two parallel planes."""

    normal: tuple[float, float, float]
    low: float
    high: float

    def interval(self, o: np.ndarray, d: np.ndarray) -> Interval:
        """Where rays ``o + t d`` are between the planes; see :meth:`Sphere.interval`."""
        axis = np.asarray(self.normal, dtype=np.float64)
        height = o @ axis
        rate = d @ axis
        moving = rate != 0.0
        speed = np.where(moving, rate, 1.0)
        t_low = (self.low - height) / speed
        t_high = (self.high - height) / speed
        # A ray parallel to the planes is inside for all t or for none.
        still_inside = (height >= self.low) & (height <= self.high)
        t_in = np.where(moving, np.minimum(t_low, t_high), np.where(still_inside, -np.inf, np.inf))
        t_out = np.where(moving, np.maximum(t_low, t_high), np.where(still_inside, np.inf, -np.inf))
        # Entering through the low plane (moving up the axis) its outward normal is -axis.
        up = np.where(rate > 0.0, 1.0, -1.0)[:, None]
        return t_in, t_out, -up * axis, up * axis


@dataclass(frozen=True)
class Cylinder:
    """The infinite solid cylinder of points within ``radius`` of an axis line."""

    point: tuple[float, float, float]
    axis: tuple[float, float, float]
    radius: float

    def interval(self, o: np.ndarray, d: np.ndarray) -> Interval:
        """Where rays ``o + t d`` are inside the cylinder; see :meth:`Sphere.interval`."""
        axis = np.asarray(self.axis, dtype=np.float64)
        # Work in the plane across the axis, where the cylinder is a disc.
        oc = o - np.asarray(self.point)
        oc_r = oc - np.outer(oc @ axis, axis)
        d_r = d - np.outer(d @ axis, axis)
        a = dot(d_r, d_r)
        b = dot(oc_r, d_r)
        c = dot(oc_r, oc_r) - self.radius**2
        moving = a > 1e-15
        still_inside = ~moving & (c <= 0.0)
        disc = np.where(moving, b**2 - a * c, -1.0)
        t_in, t_out, n_in, n_out = _quadratic_roots(oc_r, d_r, b, disc, np.where(moving, a, 1.0))
        t_in[still_inside], t_out[still_inside] = -np.inf, np.inf
        return t_in, t_out, n_in, n_out


Primitive = Sphere | Slab | Cylinder


@dataclass(frozen=True)
class ConvexSolid:
    """The intersection of convex primitives.

    ``bound``, a ball containing the solid, saves work: rays that miss it, or
    have it wholly behind them, skip the primitives and get an empty interval.
    """

    primitives: tuple[Primitive, ...]
    bound: Sphere | None = None

    def interval(self, o: np.ndarray, d: np.ndarray) -> Interval:
        """Where rays ``o + t d`` are inside the solid; see :meth:`Sphere.interval`.

        The entry is the latest primitive entry and the exit the earliest
        primitive exit, each with that primitive's normal.
        """
        if self.bound is None:
            return self._clip(o, d)
        t_in, t_out, n_in, n_out = _empty(len(o))
        near = self.bound.meets(o, d)
        t_in[near], t_out[near], n_in[near], n_out[near] = self._clip(o[near], d[near])
        return t_in, t_out, n_in, n_out

    def _clip(self, o: np.ndarray, d: np.ndarray) -> Interval:
        parts = [p.interval(o, d) for p in self.primitives]
        t_ins = np.stack([p[0] for p in parts])
        t_outs = np.stack([p[1] for p in parts])
        first = np.argmax(t_ins, axis=0)
        last = np.argmin(t_outs, axis=0)
        rows = np.arange(len(o))
        n_ins = np.stack([p[2] for p in parts])
        n_outs = np.stack([p[3] for p in parts])
        return t_ins[first, rows], t_outs[last, rows], n_ins[first, rows], n_outs[last, rows]


def rotation(axis: tuple[float, float, float], degrees: float) -> np.ndarray:
    """Right-handed rotation matrix about an axis (Rodrigues' formula).

    Parameters
    ----------
    axis : 3 floats
        Rotation axis, any non-zero length.
    degrees : float
        Angle, counter-clockwise looking down the axis toward the origin.

    Returns
    -------
    (3, 3) float64
        ``R`` such that ``R @ v`` rotates ``v``.
    """
    k = np.asarray(axis, dtype=np.float64)
    k = k / np.linalg.norm(k)
    theta = np.radians(degrees)
    cross = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(theta) * cross + (1.0 - np.cos(theta)) * cross @ cross


def _point(v: np.ndarray) -> tuple[float, float, float]:
    return tuple(float(x) for x in v)


def _slab(center: np.ndarray, axis: np.ndarray, half: float) -> Slab:
    axis = axis / np.linalg.norm(axis)
    mid = float(center @ axis)
    return Slab(_point(axis), mid - half, mid + half)


def sphere(center: tuple[float, float, float], radius: float) -> ConvexSolid:
    """A ball."""
    return ConvexSolid((Sphere(_point(center), radius),))


def lens(
    center: tuple[float, float, float],
    curvature_radius: float,
    thickness: float,
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0),
) -> ConvexSolid:
    """A symmetric biconvex lens: the intersection of two equal balls.

    Parameters
    ----------
    center : 3 floats
        Centre of the lens.
    curvature_radius : float
        Radius of both spherical faces.
    thickness : float
        Thickness on the optical axis, less than ``2 * curvature_radius``; the
        rim radius follows, ``sqrt(R**2 - (R - thickness/2)**2)``.
    axis : 3 floats
        Optical axis.
    """
    c = np.asarray(center, dtype=np.float64)
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    offset = curvature_radius - thickness / 2.0
    rim = np.sqrt(curvature_radius**2 - offset**2)
    return ConvexSolid(
        (Sphere(_point(c - offset * a), curvature_radius), Sphere(_point(c + offset * a), curvature_radius)),
        Sphere(_point(c), float(max(rim, thickness / 2.0))),
    )


def finite_cylinder(
    center: tuple[float, float, float],
    radius: float,
    height: float,
    axis: tuple[float, float, float] = (0.0, 1.0, 0.0),
) -> ConvexSolid:
    """A capped cylinder: an infinite cylinder cut by a slab across its axis."""
    c = np.asarray(center, dtype=np.float64)
    a = np.asarray(axis, dtype=np.float64)
    return ConvexSolid(
        (Cylinder(_point(c), _point(a / np.linalg.norm(a)), radius), _slab(c, a, height / 2.0)),
        Sphere(_point(c), float(np.hypot(radius, height / 2.0))),
    )


def box(
    center: tuple[float, float, float],
    half_extents: tuple[float, float, float],
    orientation: np.ndarray | None = None,
) -> ConvexSolid:
    """A rectangular box (plate, cube): three slabs along orthogonal axes.

    Parameters
    ----------
    center : 3 floats
    half_extents : 3 floats
        Half sizes along the box's own axes.
    orientation : (3, 3) float64, optional
        Rotation whose columns are the box's axes in the world (see
        :func:`rotation`); the world axes by default.
    """
    c = np.asarray(center, dtype=np.float64)
    frame = np.eye(3) if orientation is None else np.asarray(orientation, dtype=np.float64)
    return ConvexSolid(
        tuple(_slab(c, frame[:, k], half_extents[k]) for k in range(3)),
        Sphere(_point(c), float(np.linalg.norm(half_extents))),
    )


# --- camera and monitors ---------------------------------------------------


def stratified_jitter(spp: int, rng: np.random.Generator, pixels: int) -> np.ndarray:
    """Stratified sub-pixel offsets: one jittered sample per cell of a grid.

    The grid is ``ky x kx`` with ``ky`` the largest divisor of ``spp`` not
    above its square root (4 x 4 for 16, 2 x 4 for 8, 1 x 2 for 2).

    Parameters
    ----------
    spp : int
        Samples per pixel.
    rng : numpy.random.Generator
    pixels : int
        Number of pixels.

    Returns
    -------
    (pixels, spp, 2) float64
        Offsets ``(a, b)`` in ``[0, 1)^2``: ``a`` along columns, ``b`` along rows.
    """
    ky = max(k for k in range(1, int(np.sqrt(spp)) + 1) if spp % k == 0)
    kx = spp // ky
    cells = np.stack(np.meshgrid(np.arange(kx), np.arange(ky)), axis=-1).reshape(spp, 2)
    return (cells + rng.random((pixels, spp, 2))) / np.array([kx, ky])


def camera_rays(
    shape: tuple[int, int],
    pixels: np.ndarray,
    jitter: np.ndarray,
    camera_distance: float = CAMERA_DISTANCE,
) -> tuple[np.ndarray, np.ndarray]:
    """Rays from the pinhole through jittered points of each pixel's backdrop cell.

    Parameters
    ----------
    shape : (H, W)
        Camera image size.
    pixels : (P,) int64
        Flat pixel indices ``i * W + j``.
    jitter : (P, S, 2) float64
        Offsets ``(a, b)`` in ``[0, 1)^2`` (see :func:`stratified_jitter`).
    camera_distance : float
        ``Zc``: the pinhole is at ``(0, 0, -Zc)``.

    Returns
    -------
    origins, directions : (P * S, 3) float64
        Pixel-major: the ``S`` rays of a pixel are consecutive.
    """
    h, w = shape
    i, j = np.divmod(pixels, w)
    x = (j[:, None] + jitter[..., 0]) / w - BOX_HALF
    y = BOX_HALF - (i[:, None] + jitter[..., 1]) / h
    target = np.stack([x, y, np.full_like(x, BOX_HALF)], axis=-1).reshape(-1, 3)
    origin = np.array([0.0, 0.0, -camera_distance])
    return np.broadcast_to(origin, target.shape).copy(), normalize(target - origin)


@dataclass(frozen=True)
class MonitorFace:
    """A monitor on the plane ``emit . p = -BOX_HALF``, emitting along ``emit``.

    Texture coordinates in texel fractions: ``u = across . p + 0.5`` and
    ``v = 0.5 - y``; the monitor covers ``[0, 1)^2`` of them.
    """

    name: str
    emit: tuple[float, float, float]
    across: tuple[float, float, float]

    @property
    def center(self) -> np.ndarray:
        """The centre of the untilted monitor, ``-BOX_HALF * emit``; ``(3,) float64``."""
        return -BOX_HALF * np.asarray(self.emit, dtype=np.float64)


#: The three monitors of the contract, by name.
FACES: dict[str, MonitorFace] = {
    "back": MonitorFace("back", (0.0, 0.0, -1.0), (1.0, 0.0, 0.0)),
    "left": MonitorFace("left", (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
    "right": MonitorFace("right", (-1.0, 0.0, 0.0), (0.0, 0.0, -1.0)),
}


@dataclass(frozen=True)
class MonitorShape:
    """How a real monitor departs from its face of the contract.

    Attributes
    ----------
    tilt_deg : (2,) float
        Rotation about the monitor's centre: first about its vertical axis
        (``y``), then about its horizontal ``across`` axis, in degrees.
        ``(0, 0)`` is off.
    sagitta : float
        Bulge of the screen toward the viewer at its centre, as a fraction of
        its width (negative: hollow). The screen is the parabolic cylinder
        ``h = sagitta * (1 - 4 a**2)`` over ``a`` in ``[-0.5, 0.5]`` across
        it (within ``4 sagitta**3`` of a circular arc), straight along its
        height. 0 is off (flat).

    offset : float
        How far the stage has moved the monitor back from its face of the
        contract, along the face's untilted ``-emit`` (away from the camera
        for the backdrop), in rig units. 0 is the contract's plane.
    scale : float
        Size of a flat screen relative to the contract's (1 is a side of 1):
        the texture-aligned rig's backdrop moved back grows with
        :func:`view_scale` so that it still fills the camera's view and its
        photographs stay in its texture frame.

    Texture coordinates stay on the screen's own surface: ``u`` is the arc
    length from the left edge over the whole arc, ``v`` the distance down
    from the top edge; the corners stay where the flat screen's were (tilted
    with it).
    """

    tilt_deg: tuple[float, float] = (0.0, 0.0)
    sagitta: float = 0.0
    offset: float = 0.0
    scale: float = 1.0

    def center(self, face: MonitorFace) -> np.ndarray:
        """The centre of the screen, its face's centre moved back by ``offset``; ``(3,) float64``."""
        return face.center - self.offset * np.asarray(face.emit, dtype=np.float64)

    def frame(self, face: MonitorFace) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unit ``across``, ``up`` and ``emit`` axes of the tilted screen, each ``(3,) float64``."""
        across = np.asarray(face.across, dtype=np.float64)
        up = np.array([0.0, 1.0, 0.0])
        emit = np.asarray(face.emit, dtype=np.float64)
        if self.tilt_deg == (0.0, 0.0):
            return across, up, emit
        turn = rotation(tuple(across), self.tilt_deg[1]) @ rotation((0.0, 1.0, 0.0), self.tilt_deg[0])
        return turn @ across, turn @ up, turn @ emit

    def corners(self, face: MonitorFace) -> np.ndarray:
        """World positions of the screen's corners, ``(4, 3) float64``.

        In texture order: ``(u, v) = (0, 0), (1, 0), (1, 1), (0, 1)``
        (top left, top right, bottom right, bottom left).
        """
        across, up, _ = self.frame(face)
        signs = np.array([[-1.0, 1.0], [1.0, 1.0], [1.0, -1.0], [-1.0, -1.0]]) * BOX_HALF * self.scale
        return self.center(face) + signs[:, :1] * across + signs[:, 1:] * up


def view_scale(offset: float, camera_distance: float = CAMERA_DISTANCE) -> float:
    """Side of a backdrop moved back by ``offset`` that fills the texture-aligned camera's view.

    The pinhole at ``z = -Zc`` sees the unit square at ``z = BOX_HALF``; at
    ``BOX_HALF + offset`` the same view is ``(Zc + BOX_HALF + offset) / (Zc + BOX_HALF)``
    wide.

    >>> view_scale(0.0), view_scale(3.5)
    (1.0, 2.0)
    """
    return (camera_distance + BOX_HALF + offset) / (camera_distance + BOX_HALF)


#: Every monitor exactly as the contract states.
FLAT = MonitorShape()


def _roots(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both roots of ``a t^2 + b t + c = 0`` without cancellation (``inf`` where none).

    With ``a = 0`` the second root is the linear one, ``-c / b``.
    """
    disc = b * b - 4.0 * a * c
    real = disc >= 0.0
    q = -0.5 * (b + np.where(b >= 0.0, 1.0, -1.0) * np.sqrt(np.where(real, disc, 0.0)))
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = np.where(real & (a != 0.0), q / np.where(a != 0.0, a, 1.0), np.inf)
        t2 = np.where(real & (q != 0.0), c / np.where(q != 0.0, q, 1.0), np.inf)
    return t1, t2


def _arc(a: np.ndarray, k: float) -> np.ndarray:
    """Arc length from the middle of the parabola ``h = s (1 - 4 a^2)``, ``k = 8 |s|``, to ``a``."""
    return 0.5 * (a * np.sqrt(1.0 + (k * a) ** 2) + np.arcsinh(k * a) / k)


def monitor_coordinates(
    o: np.ndarray,
    d: np.ndarray,
    faces: tuple[str, ...],
    shapes: Mapping[str, MonitorShape] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First monitor each ray meets, and where on its screen.

    Monitors are opaque: a ray that meets a monitor's back is absorbed.

    Parameters
    ----------
    o, d : (N, 3) float64
        Origins and unit directions.
    faces : tuple of str
        Names of the monitors present (keys of :data:`FACES`).
    shapes : mapping of face name to MonitorShape, optional
        Tilt and curvature per face; a face left out is :data:`FLAT`.

    Returns
    -------
    face : (N,) int64
        Index into ``faces`` of the monitor seen from the front; -1 where the
        ray meets no monitor (it reaches the room), -2 where it meets one's back.
    u, v : (N,) float64
        Texture coordinates in ``[0, 1)`` (fractions of the side) where
        ``face >= 0``; NaN elsewhere.
    """
    n = len(o)
    nearest = np.full(n, np.inf)
    face = np.full(n, -1, dtype=np.int64)
    u_out = np.full(n, np.nan)
    v_out = np.full(n, np.nan)
    for k, name in enumerate(faces):
        spec = FACES[name]
        shape = FLAT if shapes is None else shapes.get(name, FLAT)
        across, up, emit = shape.frame(spec)
        center = shape.center(spec)
        rate = d @ emit
        s = shape.sagitta
        if s != 0.0 and shape.scale != 1.0:
            raise SimulationError(f"monitor {name!r}: a curved screen keeps its size (scale 1), got {shape.scale}")
        if s == 0.0:
            # The plane through the centre; written so an untilted face of the
            # contract gets exactly the same numbers as the plain plane test.
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (center @ emit - o @ emit) / rate
            t = np.where(np.isfinite(t) & (t > 0.0), t, np.inf)
        else:
            a0, h0 = (o - center) @ across, (o - center) @ emit
            da = d @ across
            # h0 + t rate = s (1 - 4 (a0 + t da)^2)
            roots = _roots(4.0 * s * da**2, rate + 8.0 * s * a0 * da, h0 - s + 4.0 * s * a0**2)
            t = np.full(n, np.inf)
            for root in roots:
                ok = np.isfinite(root) & (root > 0.0) & (np.abs(a0 + root * da) <= BOX_HALF) & (root < t)
                t = np.where(ok, root, t)
        # Only rays that reach this screen before any other need its coordinates.
        near = np.flatnonzero(t < nearest)
        p = o[near] + t[near, None] * d[near]
        a = (p - center) @ across
        if s == 0.0:
            u = a / shape.scale + 0.5
            front = rate[near] < 0.0
        else:
            u = 0.5 + _arc(a, 8.0 * abs(s)) / (2.0 * _arc(np.array(BOX_HALF), 8.0 * abs(s)))
            # The screen's normal toward the viewer is along (8 s a) across + emit.
            front = rate[near] + 8.0 * s * a * da[near] < 0.0
        v = 0.5 - (p - center) @ up / shape.scale
        inside = (u >= 0.0) & (u < 1.0) & (v >= 0.0) & (v < 1.0)
        on = near[inside]
        nearest[on] = t[on]
        # Light leaves the screen along its front normal, so the traced ray must oppose it.
        face[on] = np.where(front[inside], k, -2)
        u_out[on], v_out[on] = u[inside], v[inside]
    u_out[face < 0] = np.nan
    v_out[face < 0] = np.nan
    return face, u_out, v_out


def hit_monitors(
    o: np.ndarray,
    d: np.ndarray,
    faces: tuple[str, ...],
    resolution: int,
    shapes: Mapping[str, MonitorShape] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """First monitor each ray meets, and the texel it lands on.

    Parameters
    ----------
    o, d, faces, shapes
        As for :func:`monitor_coordinates`.
    resolution : int
        Texels per side, ``N``.

    Returns
    -------
    face : (N,) int64
        As for :func:`monitor_coordinates`.
    texel : (N,) int64
        Flat texel index ``v * N + u`` on that face (0 where ``face < 0``).
    """
    face, u, v = monitor_coordinates(o, d, faces, shapes)
    on = face >= 0
    texel = np.zeros(len(o), dtype=np.int64)
    col = np.minimum((u[on] * resolution).astype(np.int64), resolution - 1)
    row = np.minimum((v[on] * resolution).astype(np.int64), resolution - 1)
    texel[on] = row * resolution + col
    return face, texel
