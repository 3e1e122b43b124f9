"""What a posed camera sees of the backdrop monitor's margin: the frame code.

A real monitor is larger than its pattern region; the display draws the
frame code (:mod:`extraction.frame_code`) in the margin just below it. The
light transport of :mod:`drivers.virtual.transport` covers the pattern
region only, so the code's light is added here: each camera pixel's share
of each code cell, from a grid of rays per pixel meeting the backdrop's
(tilted) plane, times the cell's emitted radiance. Rays that meet an object
first are left out (the object hides the code there); light from the margin
*through* the object is not modelled, nor the margin's black outside the
code (the room lights those pixels as before). A texture-aligned camera
sees only the pattern region, so no code.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.virtual.geometry import BOX_HALF, FACES, MonitorShape
from drivers.virtual.projection import PinholeCamera
from drivers.virtual.realism import MonitorModel
from drivers.virtual.scenes import Scene
from envmatte.frame_code import CELLS, cell_size, code_box, levels

#: Rays per pixel side for the code's coverage (the cells are large: antialiasing, not noise).
SAMPLES = 4
#: Pixels traced at once (bounds the memory of a large camera's rays).
BLOCK = 1 << 15


@dataclass(frozen=True)
class CodeView:
    """Each camera pixel's share of each code cell of the backdrop's margin.

    Attributes
    ----------
    shape : (H, W)
    weights : (H * W, CELLS) float32
        Fraction of the pixel's rays that land in each cell (rows of pixels
        that see no cell are zero).
    """

    shape: tuple[int, int]
    weights: np.ndarray

    def light(self, value: int, monitor: MonitorModel) -> np.ndarray:
        """``(H, W, 3) float32``: the radiance the code of ``value`` sends each pixel, through ``monitor``'s photometry."""
        emitted = monitor.emit(np.repeat(levels(value)[:, None], 3, axis=1))
        return (self.weights @ emitted).reshape(*self.shape, 3).astype(np.float32)


def code_view(optics: PinholeCamera, shape: MonitorShape, resolution: int, scene: Scene | None = None) -> CodeView:
    """Where ``optics`` sees the backdrop's code cells (see the module notes).

    Parameters
    ----------
    optics : PinholeCamera
    shape : MonitorShape
        The backdrop's tilt (its curvature is left out: the code lies on
        the flat margin around the bulging screen).
    resolution : int
        Texels per side of the pattern region.
    scene : Scene, optional
        Objects that hide the code where they stand in front of it.

    Returns
    -------
    CodeView
    """
    h, w = optics.shape
    weights = np.zeros((h * w, CELLS), np.float32)
    for start in range(0, h * w, BLOCK):
        pixels = np.arange(start, min(start + BLOCK, h * w))
        cells, hit = _cells(optics, pixels, shape, resolution, scene)
        np.add.at(weights, (pixels[:, None].repeat(cells.shape[1], 1)[hit], cells[hit]), 1.0 / cells.shape[1])
    return CodeView((h, w), weights)


def _cells(
    optics: PinholeCamera, pixels: np.ndarray, shape: MonitorShape, resolution: int, scene: Scene | None
) -> tuple[np.ndarray, np.ndarray]:
    """``(P, S) int64`` the code cell each ray of ``pixels`` lands in, and ``(P, S) bool`` whether it does."""
    steps = (np.arange(SAMPLES) + 0.5) / SAMPLES
    a, b = np.meshgrid(steps, steps)
    jitter = np.broadcast_to(np.stack([a.ravel(), b.ravel()], axis=-1), (len(pixels), SAMPLES * SAMPLES, 2))
    o, d = optics.rays(pixels, np.ascontiguousarray(jitter))
    face = FACES["back"]
    across, up, emit = shape.frame(face)
    centre = face.center
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((centre - o) @ emit) / (d @ emit)
    p = o + t[:, None] * d
    u = ((p - centre) @ across + BOX_HALF) * resolution
    v = (BOX_HALF - (p - centre) @ up) * resolution
    c = cell_size(resolution)
    r0, r1, _, _ = code_box(resolution)
    cell = np.floor(u / c)
    on = np.isfinite(t) & (t > 0) & (v >= r0) & (v < r1) & (cell >= 0) & (cell < CELLS)
    for item in () if scene is None else scene.objects:
        t_in, t_out = item.solid.interval(o, d)[:2]
        on &= ~((t_in <= t_out) & (t_out > 0) & (t_in < t))
    rays = (len(pixels), SAMPLES * SAMPLES)
    return np.where(on, cell, 0).astype(np.int64).reshape(rays), on.reshape(rays)
