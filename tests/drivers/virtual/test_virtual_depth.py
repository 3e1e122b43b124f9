"""The virtual rig with its backdrop moved back by the stage: the geometry moves, the camera stays."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.virtual.geometry import MM_PER_UNIT, MonitorShape, monitor_coordinates, view_scale
from drivers.virtual.realism import PRESETS
from drivers.virtual.rig import VirtualRig
from envmatte.errors import SimulationError


def _centroids(rig: VirtualRig, row: int) -> np.ndarray:
    """Mean backdrop column each pixel of image row ``row`` sees, weighted by light, ``(W,)`` (NaN: nothing)."""
    t = rig.transport.matrices["back"][1].tocsr()
    n = rig.texture_resolution
    w = rig.shape[1]
    out = np.full(w, np.nan)
    for j in range(w):
        r = t.getrow(row * w + j)
        if r.nnz:
            out[j] = np.average(r.indices % n + 0.5, weights=r.data)
    return out


def test_a_backdrop_moved_back_is_met_on_its_new_plane_and_grows_to_fill_the_view():
    offset = 0.4
    scale = view_scale(offset)
    # The pinhole's ray through the contract's backdrop point (0.25, -0.1, 0.5) meets the moved
    # plane at z = 0.9, where that point of the view is (0.25, -0.1) * scale: the same texture fractions.
    o = np.array([[0.0, 0.0, -3.0]])
    d = np.array([[0.25, -0.1, 3.5]])
    d /= np.linalg.norm(d)
    face, u, v = monitor_coordinates(o, d, ("back",), {"back": MonitorShape(offset=offset, scale=scale)})
    assert face[0] == 0
    np.testing.assert_allclose([u[0], v[0]], [0.75, 0.6], atol=1e-12)
    # A monitor that keeps its size (scale 1) is met farther out on its texture.
    _, u1, _ = monitor_coordinates(o, d, ("back",), {"back": MonitorShape(offset=offset)})
    np.testing.assert_allclose(u1[0], 0.5 + 0.25 * scale, atol=1e-12)
    assert view_scale(0.0) == 1.0


def test_the_empty_rig_sees_its_own_cells_at_every_depth():
    rig = VirtualRig("glass-sphere", resolution=12, spp=4, faces=("back",))
    for depth in (0.0, 70.0, 250.0):
        matrix = rig.at_depth(depth).empty.matrices["back"][0].toarray()
        np.testing.assert_allclose(matrix, np.eye(144), atol=1e-6)


def test_the_thick_lens_magnifies_more_with_depth_then_flips_past_its_focus():
    rig = VirtualRig("thick-lens", resolution=32, spp=4, faces=("back",))
    row = 16
    slopes = {}
    for depth in (0.0, 60.0, 300.0):
        c = _centroids(rig.at_depth(depth), row)
        j = np.arange(13, 20)  # through the lens's middle
        slopes[depth] = np.polyfit(j, c[j], 1)[0]
    # Texels per pixel: the reciprocal of the magnification; its sign says upright or flipped.
    assert 0 < slopes[60.0] < slopes[0.0] < 0.5, slopes
    assert slopes[300.0] < -0.1, slopes


def test_a_realistic_rig_moves_its_monitor_as_it_is():
    rig = VirtualRig("glass-sphere", resolution=(40, 48), texture_resolution=32, realism=PRESETS["realistic"])
    near = rig.backdrop_corners()
    far = rig.at_depth(0.3 * MM_PER_UNIT).backdrop_corners()
    # The same monitor farther away looks smaller about the camera's axis.
    assert np.ptp(far[:, 0]) < 0.95 * np.ptp(near[:, 0])
    assert rig.at_depth(100.0).shapes["back"].scale == 1.0
    assert rig.at_depth(100.0).shapes["back"].offset == pytest.approx(100.0 / MM_PER_UNIT)


def test_the_stage_cannot_move_the_backdrop_into_the_box():
    with pytest.raises(SimulationError, match="backdrop_depth_mm"):
        VirtualRig("glass-sphere", resolution=8, backdrop_depth_mm=-1.0)


def test_a_curved_screen_cannot_be_scaled():
    o = np.zeros((1, 3))
    d = np.array([[0.0, 0.0, 1.0]])
    with pytest.raises(SimulationError, match="curved"):
        monitor_coordinates(o, d, ("back",), {"back": MonitorShape(sagitta=0.01, scale=2.0)})
