"""Extraction on a camera's pixel grid (extraction.frame) against the ray-traced virtual rig."""

from __future__ import annotations

import numpy as np
import pytest

from compositing.composite import composite
from drivers.virtual.camera import VirtualCamera
from drivers.virtual.rig import VirtualRig
from envmatte.errors import ExtractionError
from extraction.extract import FacePhotos, extract_matte
from extraction.frame import CameraFrame, cell_bounds, own_cells, stripe_fractions
from extraction.matte import load_matte, save_matte
from extraction.patterns import PatternSequence
from rigd.evaluate import environments, finer, object_mask, psnr

TEXELS = 64


def _photograph(rig: VirtualRig, seq: PatternSequence, shown=None) -> list[FacePhotos]:
    """Every face's photographs, linear, with ``shown(pattern image)`` what each monitor displays."""
    shown = shown or (lambda image: image)
    rng = np.random.default_rng(1)

    def take(face, pattern, with_object):
        raw = rig.photograph({face: shown(seq.render(pattern))}, with_object=with_object, rng=rng)
        return raw.astype(np.float32) / rig.camera.white

    return [
        FacePhotos(
            face,
            {p.name: take(face, p, True) for p in seq},
            {p.name: take(face, p, False) for p in seq} if i == 0 else None,
        )
        for i, face in enumerate(rig.faces)
    ]


def _scores(rig, matte) -> dict[str, float]:
    mask = object_mask(rig)
    return {
        name: psnr(composite(matte, finer(env)), rig.ground_truth(env), mask)
        for name, env in environments(rig.faces, rig.texture_resolution).items()
    }


@pytest.fixture(scope="module", params=[40, 96], ids=["coarser-than-texels", "finer-than-texels"])
def captured(request):
    pixels = request.param
    rig = VirtualRig("glass-sphere", resolution=pixels, texture_resolution=TEXELS, spp=4, camera=VirtualCamera())
    seq = PatternSequence(TEXELS)
    return rig, seq, _photograph(rig, seq)


def test_the_camera_grid_scores_at_least_as_well_as_the_texture_frame_against_the_ray_tracer(captured):
    """The rig frames the backdrop, so each pixel's footprint is known exactly: its own cell."""
    rig, seq, faces = captured
    texture = _scores(rig, extract_matte(seq, faces))
    matte = extract_matte(seq, faces, frame=CameraFrame(own_cells(rig.shape)))
    camera = _scores(rig, matte)
    assert matte.meta["frame"] == "camera"
    for name in texture:
        assert camera[name] >= texture[name] - 0.5, f"{name}: camera grid {camera[name]:.1f} dB, texture {texture[name]:.1f} dB"
    assert min(v for k, v in camera.items() if k != "checker") > 33.0


def test_a_camera_frame_matte_keeps_its_direct_footprints_through_its_file(captured, tmp_path):
    rig, seq, faces = captured
    frame = CameraFrame(own_cells(rig.shape))
    matte = extract_matte(seq, faces, frame=frame)
    again = load_matte(save_matte(matte, tmp_path / "m.npz"))
    np.testing.assert_array_equal(again.direct, frame.direct)
    env = environments(rig.faces, TEXELS)["sky"]
    np.testing.assert_array_equal(composite(again, env), composite(matte, env))


def test_stripe_colours_are_measured_as_the_camera_sees_them():
    """A monitor whose magenta and green are off (other primaries) is measured, not assumed."""
    rig = VirtualRig("glass-sphere", resolution=48, texture_resolution=TEXELS, spp=1, camera=VirtualCamera(noise=0.0))
    seq = PatternSequence(TEXELS)
    mix = np.array([[0.9, 0.08, 0.02], [0.05, 0.85, 0.1], [0.02, 0.1, 0.88]])
    faces = _photograph(rig, seq, shown=lambda image: image @ mix.T)
    measured = stripe_fractions(seq, faces[0].references, CameraFrame(own_cells(rig.shape)), guard=0.05)
    white = mix @ np.ones(3)
    expected = np.stack([mix @ np.float64(c) for c in seq.stripe_colors]) / white
    np.testing.assert_allclose(measured, expected, atol=0.01)


def test_a_pixel_off_the_backdrop_gets_no_background_in_the_composite():
    rig = VirtualRig("glass-sphere", resolution=24, texture_resolution=32, spp=1, camera=VirtualCamera())
    seq = PatternSequence(32)
    faces = _photograph(rig, seq)
    direct = own_cells(rig.shape)
    direct[0, 0] = 0.0  # the corner pixel sees the room
    matte = extract_matte(seq, faces, frame=CameraFrame(direct))
    env = {"back": np.ones((32, 32, 3), np.float32)}
    out = composite(matte, env)
    assert out[0, 0].max() == 0.0 and out[0, 1].min() > 0.9


def test_a_frame_of_another_size_than_the_photographs_is_refused():
    rig = VirtualRig("glass-sphere", resolution=16, texture_resolution=16, spp=1)
    seq = PatternSequence(16)
    faces = _photograph(rig, seq)
    with pytest.raises(ExtractionError, match="register the session again"):
        extract_matte(seq, faces, frame=CameraFrame(own_cells((16, 20))))


def test_cell_bounds_hold_each_footprint_in_whole_cells():
    direct = np.array([[0.26, 0.30, 0.0, 0.5], [0.25, 0.5, 0.5, 1.0], [0.3, 0.3, 0.1, 0.2]])
    np.testing.assert_array_equal(cell_bounds(direct, (4, 2)), [[1, 2, 0, 1], [1, 2, 1, 2], [0, 0, 0, 0]])
