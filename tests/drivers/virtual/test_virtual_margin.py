"""The frame code in the backdrop monitor's margin, as the virtual cameras see it (drivers/virtual/margin.py)."""

from __future__ import annotations

import numpy as np

from drivers.virtual.camera import VirtualCamera
from drivers.virtual.geometry import box
from drivers.virtual.margin import code_view
from drivers.virtual.realism import PRESETS
from drivers.virtual.rig import VirtualRig
from drivers.virtual.scenes import Diffuse, Scene, SceneObject
from envmatte.frame_code import CELLS

N = 64


def test_the_posed_camera_sees_every_cell_beside_the_pattern_region_never_on_it():
    rig = VirtualRig("glass-sphere", (96, 128), N, spp=1, realism=PRESETS["realistic"])
    view = code_view(rig.optics, rig.realism.monitor("back").shape, N)
    assert (view.weights.max(axis=0) > 0.99).all()  # each cell covers whole pixels
    lit = view.weights.sum(axis=1).reshape(view.shape) > 0
    on_pattern = np.isfinite(rig.texture_coordinates()).all(axis=-1)
    assert not (lit & on_pattern).any()
    # the cells run left to right along the backdrop's bottom edge, below it
    rows, cols = np.nonzero(view.weights.reshape(*view.shape, CELLS)[..., 0] > 0.5)
    right = np.nonzero(view.weights.reshape(*view.shape, CELLS)[..., -1] > 0.5)[1]
    bottom = rig.backdrop_corners()[2:, 1].min()
    assert cols.mean() < right.mean() and rows.min() > bottom


def test_the_code_adds_its_light_through_the_monitors_photometry_and_an_object_in_front_hides_it():
    rig = VirtualRig("glass-sphere", (96, 128), N, spp=1, realism=PRESETS["realistic"].without("shot_noise", "read_noise"))
    view = code_view(rig.optics, rig.realism.monitor("back").shape, N)
    light = view.light(0b10110011, rig.realism.monitor("back"))
    white = rig.realism.monitor("back").emit(np.ones(3))
    k = int(np.argmax(view.weights[:, 0]))  # a pixel inside the white guard
    np.testing.assert_allclose(light.reshape(-1, 3)[k], white * view.weights[k, 0], rtol=1e-5)
    wall = Scene("wall", "a board in front of the margin", (SceneObject(box((0.0, -0.56, 0.4), (0.45, 0.06, 0.05)), Diffuse()),))
    hidden = code_view(rig.optics, rig.realism.monitor("back").shape, N, wall)
    assert hidden.weights.sum() < 0.05 * view.weights.sum()


def test_the_texture_aligned_camera_sees_no_margin():
    rig = VirtualRig("glass-sphere", N, spp=1, camera=VirtualCamera(noise=0.0))
    shown = {"back": np.full((N, N, 3), 0.5, np.float32)}
    assert np.array_equal(rig.photograph(shown, with_object=False, code=7), rig.photograph(shown, with_object=False))
