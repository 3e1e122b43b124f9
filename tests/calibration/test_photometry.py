import numpy as np
import pytest
from pydantic import TypeAdapter, ValidationError
from scipy import ndimage

from calibration.photometry import GammaResponse, LinearResponse, Response, linearize


@pytest.mark.parametrize("gamma", [1.0, 2.2])
def test_linearize_inverts_a_gamma_camera(gamma):
    linear = np.linspace(0, 1, 101, dtype=np.float64).reshape(1, -1, 1).repeat(3, axis=2)
    stored = np.rint(linear ** (1 / gamma) * 65535).astype(np.uint16)
    back = linearize(stored, GammaResponse(gamma=gamma))
    assert back.dtype == np.float32
    # 16-bit quantisation: the error is below one code value's worth of light
    np.testing.assert_allclose(back, linear, atol=gamma * 1.0 / 65535 + 1e-7)


def test_linear_response_and_discriminated_union():
    r = TypeAdapter(Response).validate_python({"kind": "linear", "white": 255})
    assert isinstance(r, LinearResponse)
    np.testing.assert_allclose(linearize(np.array([[[255, 0, 51]]], np.uint8), r), [[[1.0, 0.0, 0.2]]], rtol=1e-6)
    with pytest.raises(ValidationError, match="gamma"):
        TypeAdapter(Response).validate_python({"kind": "gamma"})
    with pytest.raises(ValidationError, match="extra"):
        TypeAdapter(Response).validate_python({"kind": "linear", "whte": 3})


def _vignetted_backdrop(rng, noise):
    """A camera's photograph of a white backdrop: vignetting, the monitor a rectangle in a dark room, noise."""
    rows, cols = np.mgrid[:96, :128].astype(np.float64)
    falloff = 1.0 - 0.3 * (((rows - 48) / 60) ** 2 + ((cols - 64) / 80) ** 2)
    inside = (rows >= 10) & (rows < 86) & (cols >= 20) & (cols < 108)
    truth = np.where(inside, 0.8 * falloff, 0.01)[..., None] * np.ones(3)
    return truth, truth + rng.normal(0.0, noise, truth.shape), inside


def test_smoothed_solid_removes_the_noise_without_bias_up_to_the_monitors_edge():
    from calibration.photometry import even_pixels, smooth_solid

    rng = np.random.default_rng(3)
    truth, photo, inside = _vignetted_backdrop(rng, 0.004)
    even = even_pixels(photo, inside)
    assert np.mean(even[ndimage.binary_erosion(inside, iterations=3)]) > 0.99  # noise alone is seldom an edge
    smooth = smooth_solid(photo, even)
    err = smooth - truth
    # a quadratic over ~200 pixels: the noise falls sevenfold, the vignetting leaves no bias
    assert np.std(err[even]) < 0.2 * 0.004 and abs(np.mean(err[even])) < 0.02 * 0.004
    edge = even & ~ndimage.binary_erosion(even)  # the outermost pixels smoothed: a one-sided window
    assert abs(np.mean(err[edge])) < 0.1 * 0.004 and np.std(err[edge]) < 0.5 * 0.004
    assert np.array_equal(smooth[~inside], photo[~inside].astype(np.float32))


def test_a_pixel_that_sees_an_edge_keeps_its_value_and_does_not_bias_its_neighbours():
    from calibration.photometry import even_pixels, smooth_solid

    rng = np.random.default_rng(4)
    truth, photo, inside = _vignetted_backdrop(rng, 0.002)
    photo[40, 50] *= 0.8  # a pixel a fifth covered by a bezel, a speck of dust
    even = even_pixels(photo, inside)
    assert not even[39:42, 49:52].any()
    smooth = smooth_solid(photo, even)
    assert np.array_equal(smooth[40, 50], photo[40, 50].astype(np.float32))
    ring = np.zeros(inside.shape, bool)
    ring[34:47, 44:57] = True
    ring[39:42, 49:52] = False
    assert abs(np.mean((smooth - truth)[ring])) < 0.1 * 0.002
    # the monitor's edge: the room's pixels and the monitor's outermost keep their values
    assert not even[~ndimage.binary_erosion(inside)].any()


def test_smoothed_solids_flat_field_a_noisy_camera_to_its_white():
    """Dividing by the smoothed solids: the flat-fielded white is 1 within a tenth of one photograph's noise."""
    from calibration.photometry import flat_field, smoothed_solids

    rng = np.random.default_rng(5)
    truth, white, inside = _vignetted_backdrop(rng, 0.004)
    black = np.where(inside, 0.02, 0.01)[..., None] * np.ones(3) + rng.normal(0.0, 0.004, truth.shape)
    sw, sb = smoothed_solids(white, black, guard=0.05)
    gain = (truth - np.where(inside, 0.02, 0.01)[..., None])[inside]
    object_photo = 0.5 * truth  # a grey card's light, noiseless: what remains is the flat field's error
    even = np.all(sw != white.astype(np.float32), axis=-1)  # the pixels smoothed: not the room, nor the monitor's rim
    assert np.mean(even[inside]) > 0.85
    for w, b, bound in ((white, black, 0.004), (sw, sb, 0.0006)):
        err = flat_field(object_photo, w, b, guard=0.05)[inside] - 0.5 * truth[inside] / gain
        # one photograph's noise of white and black, over a gain of about 0.6
        assert np.std(err[even[inside]]) < bound * 0.5 / 0.6 * 1.5


def test_the_realistic_rigs_solids_smoothed_against_its_noiseless_photographs():
    """The realistic camera (vignetting, lens, tilted and bulging monitor, the room, cross-talk, noise): the
    smoothed solids' difference against the same rig's noiseless photographs, where the backdrop is even."""
    from calibration.photometry import smoothed_solids
    from drivers.virtual.realism import PRESETS
    from drivers.virtual.rig import VirtualRig
    from extraction.patterns import PatternSequence

    sequence = PatternSequence(32)
    solids = {}
    for label, realism in (("noisy", PRESETS["realistic"]),
                           ("noiseless", PRESETS["realistic"].updated({"camera": {"read_noise": 0, "shot_noise": 0}}))):
        rig = VirtualRig("diffuse", resolution=(96, 128), texture_resolution=32, spp=1, realism=realism)
        curve, white = rig.camera.curve, rig.camera.white
        solids[label] = [
            curve.inverse(rig.photograph({"back": sequence.render(p)}, with_object=False) / white)
            for p in sequence if p.name in ("solid-0", "solid-1")
        ]  # fmt: skip
    (w, b), (w0, b0) = solids["noisy"], solids["noiseless"]
    sw, sb = smoothed_solids(w.astype(np.float32), b.astype(np.float32), guard=0.05)
    smoothed = np.all(sw != w.astype(np.float32), axis=-1)
    seen = np.all(w0 - b0 >= 0.05, axis=-1)
    assert smoothed[seen].mean() > 0.75 and not smoothed[~seen].any()
    raw_err = ((w - b) - (w0 - b0))[smoothed]
    err = ((sw - sb) - (w0 - b0))[smoothed]
    assert np.sqrt(np.mean(err**2)) < 0.25 * np.sqrt(np.mean(raw_err**2))


def test_smoothed_solids_flat_field_unbiased_where_the_black_solids_noise_is_clipped_at_the_sensors_zero():
    """A black monitor at the sensor's zero: half its noise clipped to 0, its smoothed mean 0.4 sigma too high
    (0.0008 at 0.002), and every flat-fielded value that much too bright over the gap; the black's censored
    level takes the bias out."""
    from calibration.photometry import flat_field, smoothed_solids

    rng = np.random.default_rng(8)
    noise = 0.002
    truth, white, inside = _vignetted_backdrop(rng, noise)
    black = np.maximum(rng.normal(0.0, noise, truth.shape), 0.0)  # the monitor's black sends no light
    sw, sb = smoothed_solids(white, black, guard=0.05)
    even = np.all(sw != white.astype(np.float32), axis=-1) & inside
    assert np.mean(even[inside]) > 0.85
    ratio = flat_field(0.5 * truth, sw, sb, guard=0.05)[even] / 0.5  # a grey card: 1 wherever the gap is right
    assert abs(float(np.mean(ratio)) - 1.0) < 2e-4  # 1.1e-3 with the clipped mean
    assert abs(float(np.mean(sb[even]))) < 1e-4  # the black's level, 0 (0.0008)
