"""The GPU compositor against the CPU one, on a matte extracted from a virtual rig's session."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from compositing.composite import Compositor
from envmatte.errors import UsageError

gpu = pytest.importorskip("compositing.gpu", reason="moderngl is not installed")

#: On [0, 1] textures; the measured difference is float32 rounding, about 1e-7.
TOLERANCE = 1e-5


@pytest.fixture(scope="module")
def ctx():
    try:
        context = gpu.create_context()
    except UsageError as exc:
        pytest.skip(str(exc))
    yield context
    context.release()


@pytest.fixture(scope="module")
def matte(tmp_path_factory):
    """A glass sphere's matte: three faces, refraction into the backdrop, reflections of the sidedrops."""
    from drivers.virtual.rig import VirtualRig
    from extraction.patterns import PatternSequence
    from rigd.extract import extract_session
    from rigd.simulate import simulate_session

    rig = VirtualRig("glass-sphere", resolution=32, spp=2)
    session = simulate_session(rig, tmp_path_factory.mktemp("gpu") / "s", sequence=PatternSequence(32))
    matte = extract_session(session)
    assert len(matte.faces) == 3 and np.any(matte.alpha < 1) and all(np.any(matte.R[i]) for i in range(3))
    return matte


def with_direct(matte):
    """The matte as if on a camera's grid: each pixel sees a rectangle beside its own cell, some none."""
    h, w = matte.shape
    rng = np.random.default_rng(1)
    l = rng.random((h, w)) * 0.8
    t = rng.random((h, w)) * 0.8
    size = rng.random((h, w)) * 0.2
    direct = np.stack([l, l + size, t, t + size * 0.5], axis=-1).astype(np.float32)
    empty = rng.random((h, w)) < 0.1
    direct[empty, 1] = direct[empty, 0]
    return replace(matte, direct=direct)


def textures(shapes, seed=0):
    rng = np.random.default_rng(seed)
    return {face: rng.random((*shape, 3)) for face, shape in shapes.items()}


@pytest.mark.parametrize("direct", [False, True], ids=["own-cells", "direct"])
@pytest.mark.parametrize(
    "shapes",
    [
        {"back": (32, 32), "left": (32, 32), "right": (32, 32)},  # the matte's resolution
        {"back": (75, 61), "left": (17, 40), "right": (128, 96)},  # others, one per face
    ],
    ids=["matte-res", "other-res"],
)
def test_gpu_agrees_with_the_cpu_compositor(ctx, matte, direct, shapes):
    m = with_direct(matte) if direct else matte
    tex = textures(shapes)
    compositor = gpu.GpuCompositor(m, shapes, ctx=ctx)
    reference = Compositor(m, shapes)
    got = compositor(tex)
    assert got.shape == (*m.shape, 3) and got.dtype == np.float32
    np.testing.assert_allclose(got, reference(tex), atol=TOLERANCE, rtol=0)
    base, faces = reference.contributions(tex)
    np.testing.assert_allclose(compositor(tex, terms="base"), base, atol=TOLERANCE, rtol=0)
    np.testing.assert_allclose(compositor(tex, terms="reflections"), sum(faces.values()), atol=TOLERANCE, rtol=0)
    # A second frame over the same compositor: the tables are rebuilt, not accumulated.
    tex2 = textures(shapes, seed=5)
    np.testing.assert_allclose(compositor(tex2), reference(tex2), atol=TOLERANCE, rtol=0)
    compositor.release()


def test_second_regions_agree_with_the_cpu_compositor(ctx, matte):
    """A2 and R2 (two regions of a face, extraction.regions) add one more box per face, on the GPU as on the CPU."""
    shapes = {"back": (48, 40), "left": (32, 32), "right": (32, 32)}
    second = replace(matte, A2=matte.A[:, ::-1].copy(), R2=matte.R[:, :, ::-1] * 0.5)
    tex = textures(shapes)
    got = gpu.GpuCompositor(second, shapes, ctx=ctx)(tex)
    np.testing.assert_allclose(got, Compositor(second, shapes)(tex), atol=TOLERANCE, rtol=0)
    assert np.abs(got - Compositor(matte, shapes)(tex)).max() > 0.05  # the second regions count


def test_a_face_left_out_is_dark_and_uint8_is_not_rescaled(ctx, matte):
    shapes = {"back": (40, 40), "left": (24, 24)}
    tex = {"back": (textures(shapes)["back"] * 255).astype(np.uint8)}
    compositor = gpu.GpuCompositor(matte, shapes, ctx=ctx)
    np.testing.assert_allclose(compositor(tex), Compositor(matte, shapes)(tex), atol=TOLERANCE * 255, rtol=0)


def test_constant_textures_give_the_closed_form(ctx, matte):
    """Over textures of one colour each, every box mean is that colour: C = F + (1 - alpha) b + sum R_i c_i."""
    colours = {"back": 0.25, "left": 0.5, "right": 1.0}
    shapes = {"back": (512, 512), "left": (64, 64), "right": (64, 64)}
    tex = {face: np.full((*shapes[face], 3), c) for face, c in colours.items()}
    expect = matte.F + (1 - matte.alpha[..., None]) * colours["back"]
    for i, face in enumerate(matte.faces):
        expect = expect + matte.R[i] * colours[face]
    got = gpu.GpuCompositor(matte, shapes, ctx=ctx)(tex)
    np.testing.assert_allclose(got, expect, atol=TOLERANCE, rtol=0)


def test_tables_keep_one_texel_boxes_exact_on_a_large_texture(ctx, matte):
    """A one-texel box at the far corner of a 512 x 512 texture, where float32 tables lose about 1e-2."""
    h, w = matte.shape
    A = np.zeros_like(matte.A)
    A[0] = np.float32([1 - 0.5 / 512, 1, 1 - 0.5 / 512, 1])  # the last texel
    R = np.zeros_like(matte.R)
    R[0] = 1
    m = replace(matte, F=np.zeros_like(matte.F), alpha=np.ones_like(matte.alpha), R=R, A=A)
    tex = textures({"back": (512, 512)}, seed=3)
    got = gpu.GpuCompositor(m, {"back": (512, 512)}, ctx=ctx)(tex)
    np.testing.assert_allclose(got, np.broadcast_to(tex["back"][-1, -1], (h, w, 3)), atol=TOLERANCE, rtol=0)


def test_bad_textures_raise_naming_the_face(ctx, matte):
    compositor = gpu.GpuCompositor(matte, {"back": (8, 8)}, ctx=ctx)
    with pytest.raises(UsageError, match="'back' is 9 x 8"):
        compositor({"back": np.zeros((9, 8, 3))})
    with pytest.raises(UsageError, match="'left'"):
        compositor({"left": np.zeros((8, 8, 3))})
    with pytest.raises(UsageError, match="terms must be one of"):
        compositor({}, terms="glass")
    with pytest.raises(UsageError, match="no face 'top'"):
        gpu.GpuCompositor(matte, {"top": (8, 8)}, ctx=ctx)
