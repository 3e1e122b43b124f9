"""Environment compositing (equation 1) against brute-force box averages."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from compositing.composite import Compositor, alpha_composite, composite
from envmatte.errors import UsageError
from extraction.matte import EnvironmentMatte

FACES = ("back", "left", "right")
H, W = 9, 11


def random_matte(rng: np.random.Generator, faces=FACES, shape=(H, W)) -> EnvironmentMatte:
    """A matte with every kind of rectangle: random, under one texel, full
    width or height, the whole face, empty; some R and alpha exactly 0 or 1."""
    m, (h, w) = len(faces), shape
    lo = rng.random((m, h, w, 2))
    hi = lo + rng.random((m, h, w, 2)) * (1 - lo)
    kind = rng.integers(0, 7, (m, h, w))
    hi[kind == 1] = lo[kind == 1] + 1e-3  # under one texel
    lo[kind == 2, 0], hi[kind == 2, 0] = 0, 1  # full width
    lo[kind == 3, 1], hi[kind == 3, 1] = 0, 1  # full height
    lo[kind == 4], hi[kind == 4] = 0, 1  # the whole face
    hi[kind == 5, 0] = lo[kind == 5, 0]  # empty: no width
    hi[kind == 6, 1] = lo[kind == 6, 1]  # empty: no height
    hi = np.minimum(hi, 1)
    A = np.stack([lo[..., 0], hi[..., 0], lo[..., 1], hi[..., 1]], axis=-1).astype(np.float32)
    A[..., 1] = np.maximum(A[..., 1], A[..., 0])
    A[..., 3] = np.maximum(A[..., 3], A[..., 2])
    R = rng.random((m, h, w, 3)).astype(np.float32)
    R[rng.random((m, h, w)) < 0.2] = 0
    alpha = rng.random((h, w)).astype(np.float32)
    alpha[rng.random((h, w)) < 0.2] = 1
    alpha[rng.random((h, w)) < 0.1] = 0
    return EnvironmentMatte(
        F=rng.random((h, w, 3)).astype(np.float32),
        alpha=alpha,
        R=R,
        A=A,
        residual=np.zeros((m, h, w), np.float32),
        faces=faces,
    )


def random_texture(rng: np.random.Generator, shape, dtype) -> np.ndarray:
    scale = 255 if np.dtype(dtype).kind == "u" else 1
    return (rng.random((*shape, 3)) * scale).astype(dtype)


def _texels(lo: float, hi: float, n: int) -> np.ndarray:
    """Weights of the ``n`` texels in the snapped mean over ``[lo, hi)``: whole texels by the centre rule."""
    k0 = min(max(math.ceil(lo * n - 0.5), 0), n - 1)
    k1 = min(max(math.ceil(hi * n - 0.5), k0 + 1), n)
    weight = np.zeros(n)
    weight[k0:k1] = 1 / (k1 - k0)
    return weight


def _overlaps(lo: float, hi: float, n: int) -> np.ndarray:
    """Weights of the ``n`` texels in the exact mean over ``[lo, hi)``: each texel's overlap over the length;
    the texel at ``lo`` for an empty (clipped) range."""
    x0, x1 = min(max(lo * n, 0), n), min(max(hi * n, 0), n)
    weight = np.zeros(n)
    if x1 <= x0:
        weight[min(math.floor(x0), n - 1)] = 1
        return weight
    k = np.arange(n)
    weight = np.clip(np.minimum(x1, k + 1) - np.maximum(x0, k), 0, None)
    return weight / weight.sum()


def _mean(T: np.ndarray, l: float, r: float, t: float, b: float, fractional: bool) -> np.ndarray:
    rule = _overlaps if fractional else _texels
    return np.einsum("y,x,yxc->c", rule(t, b, T.shape[0]), rule(l, r, T.shape[1]), T.astype(np.float64))


def brute_force(matte: EnvironmentMatte, textures, *, fractional: bool = True) -> np.ndarray:
    """Equation (1), one pixel at a time: exact means over the rectangles, or over whole texels."""
    h, w = matte.shape
    C = matte.F.astype(np.float64)
    for y in range(h):
        for x in range(w):
            if "back" in textures:
                C[y, x] += (1 - float(matte.alpha[y, x])) * _mean(
                    textures["back"], x / w, (x + 1) / w, y / h, (y + 1) / h, fractional
                )
            for i, face in enumerate(matte.faces):
                l, r, t, b = (float(v) for v in matte.A[i, y, x])
                if face in textures and np.any(matte.R[i, y, x] != 0) and r > l and b > t:
                    C[y, x] += matte.R[i, y, x] * _mean(textures[face], l, r, t, b, fractional)
    return C


RATIOS = {"1x": (1.0, 1.0), "2x": (2.0, 2.0), "non-integer": (1.7, 2.3), "smaller": (0.6, 0.45)}


@pytest.mark.parametrize("fractional", [True, False], ids=["fractional", "snapped"])
@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.uint8])
@pytest.mark.parametrize("ratio", RATIOS, ids=list(RATIOS))
def test_composite_equals_brute_force(ratio, dtype, fractional) -> None:
    rng = np.random.default_rng(list(RATIOS).index(ratio))
    matte = random_matte(rng)
    sy, sx = RATIOS[ratio]
    # Faces of different sizes in one matte, around the ratio under test.
    shapes = {f: (max(1, round(H * sy)) + k, max(1, round(W * sx)) + 2 * k) for k, f in enumerate(FACES)}
    compositor = Compositor(matte, shapes, fractional=fractional)
    for _ in range(2):  # one compositor, frame after frame
        textures = {f: random_texture(rng, s, dtype) for f, s in shapes.items()}
        got = compositor(textures)
        assert got.shape == (H, W, 3) and got.dtype == np.float32
        want = brute_force(matte, textures, fractional=fractional)
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    if fractional:  # the one-shot form is the default compositor
        np.testing.assert_allclose(composite(matte, textures), want, rtol=1e-5, atol=1e-5)


def test_faces_without_textures_are_dark() -> None:
    rng = np.random.default_rng(10)
    matte = random_matte(rng)
    textures = {"left": random_texture(rng, (20, 30), np.float32)}
    np.testing.assert_allclose(composite(matte, textures), brute_force(matte, textures), rtol=1e-5, atol=1e-6)
    zeros = {f: np.zeros((5, 5, 3)) for f in ("back", "right")}
    np.testing.assert_array_equal(composite(matte, textures), composite(matte, {**textures, **zeros}))
    np.testing.assert_array_equal(composite(matte, {}), matte.F)


def test_pixels_with_zero_R_or_empty_rectangles_ignore_the_face() -> None:
    rng = np.random.default_rng(11)
    matte = random_matte(rng)
    i = matte.faces.index("left")
    unused = np.all(matte.R[i] == 0, axis=-1) | (matte.A[i, ..., 1] <= matte.A[i, ..., 0]) | (
        matte.A[i, ..., 3] <= matte.A[i, ..., 2]
    )
    assert unused.any() and not unused.all()
    compositor = Compositor(matte, {f: (18, 22) for f in FACES})
    textures = {f: random_texture(rng, (18, 22), np.float32) for f in FACES}
    before = compositor(textures)
    after = compositor({**textures, "left": textures["left"] * 3 + 1})
    np.testing.assert_array_equal(before[unused], after[unused])
    assert np.all(np.any(before[~unused] != after[~unused], axis=-1))


def test_contributions_add_up_to_the_composite() -> None:
    rng = np.random.default_rng(12)
    matte = random_matte(rng)
    compositor = Compositor(matte, {f: (14, 17) for f in FACES})
    textures = {f: random_texture(rng, (14, 17), np.float64) for f in ("back", "right")}
    base, faces = compositor.contributions(textures)
    assert list(faces) == ["back", "right"]
    no_faces = replace(matte, R=np.zeros_like(matte.R))
    faces_only = replace(matte, F=np.zeros_like(matte.F), alpha=np.ones_like(matte.alpha))
    close = {"rtol": 1e-5, "atol": 1e-6}
    np.testing.assert_allclose(base, brute_force(no_faces, {"back": textures["back"]}), **close)
    for face in faces:
        np.testing.assert_allclose(faces[face], brute_force(faces_only, {face: textures[face]}), **close)
    np.testing.assert_allclose(base + sum(faces.values()), compositor(textures), **close)


def test_alpha_composite_is_the_matting_equation() -> None:
    rng = np.random.default_rng(13)
    F = rng.random((H, W, 3)).astype(np.float32)
    alpha = rng.random((H, W)).astype(np.float32)
    background = rng.random((H, W, 3)).astype(np.float32)
    got = alpha_composite(F, alpha, background)
    assert got.dtype == np.float32
    np.testing.assert_allclose(got, F + (1 - alpha[..., None]) * background, rtol=1e-6)
    # At twice the resolution B is the mean of each pixel's 2 x 2 texels.
    big = rng.random((2 * H, 2 * W, 3))
    B = big.reshape(H, 2, W, 2, 3).mean(axis=(1, 3))
    np.testing.assert_allclose(alpha_composite(F, alpha, big), F + (1 - alpha[..., None]) * B, rtol=1e-6)


def test_alpha_composite_matches_the_compositor_background_term() -> None:
    rng = np.random.default_rng(14)
    matte = random_matte(rng, faces=("back",))
    matte = replace(matte, R=np.zeros_like(matte.R))
    back = random_texture(rng, (20, 17), np.uint8)
    np.testing.assert_allclose(
        composite(matte, {"back": back}), alpha_composite(matte.F, matte.alpha, back), rtol=1e-6
    )


@pytest.fixture
def compositor() -> Compositor:
    return Compositor(random_matte(np.random.default_rng(15)), {"back": (9, 11), "left": (18, 22)})


@pytest.mark.parametrize(
    ("textures", "face"),
    [
        ({"top": np.zeros((9, 11, 3))}, "top"),  # a face the matte lacks
        ({"right": np.zeros((9, 11, 3))}, "right"),  # no texture shape given for it
        ({"left": np.zeros((22, 18, 3))}, "left"),  # wrong shape
        ({"left": np.zeros((18, 22, 4))}, "left"),  # not 3 channels
        ({"left": np.zeros((18, 22))}, "left"),  # grey
        ({"back": np.zeros((9, 11, 3), complex)}, "back"),  # not real
    ],
)
def test_bad_textures_raise_naming_the_face(compositor, textures, face) -> None:
    with pytest.raises(UsageError, match=repr(face)):
        compositor(textures)
    with pytest.raises(UsageError, match=repr(face)):
        compositor.contributions(textures)


@pytest.mark.parametrize(
    ("shapes", "face"),
    [({"top": (4, 4)}, "top"), ({"left": (4,)}, "left"), ({"left": (0, 4)}, "left"), ({"back": None}, "back")],
)
def test_bad_texture_shapes_raise_naming_the_face(shapes, face) -> None:
    with pytest.raises(UsageError, match=repr(face)):
        Compositor(random_matte(np.random.default_rng(16)), shapes)


@pytest.mark.parametrize(
    "textures", [{"left": np.zeros((4, 4, 2))}, {"left": np.zeros((0, 4, 3))}, {"up": np.zeros((4, 4, 3))}]
)
def test_composite_bad_textures_raise_naming_the_face(textures) -> None:
    (face,) = textures
    with pytest.raises(UsageError, match=repr(face)):
        composite(random_matte(np.random.default_rng(17)), textures)


@pytest.mark.parametrize(
    ("F", "alpha", "background"),
    [
        (np.zeros((4, 5, 3)), np.zeros((5, 4)), np.zeros((4, 5, 3))),
        (np.zeros((4, 5)), np.zeros((4, 5)), np.zeros((4, 5, 3))),
        (np.zeros((4, 5, 3)), np.zeros((4, 5)), np.zeros((4, 5))),
    ],
)
def test_alpha_composite_rejects_bad_shapes(F, alpha, background) -> None:
    with pytest.raises(UsageError):
        alpha_composite(F, alpha, background)


def test_threads_share_a_frame_without_changing_a_bit() -> None:
    # Larger than one band of compositing.composite.BAND_PIXELS, so that helpers take jobs.
    from compositing.composite import BAND_PIXELS

    rng = np.random.default_rng(17)
    shape = (150, 3 * BAND_PIXELS // 150 + 1)
    matte = random_matte(rng, shape=shape)
    textures = {face: random_texture(rng, (31, 37), np.float32) for face in FACES}
    shapes = {face: (31, 37) for face in FACES}
    one = Compositor(matte, shapes, threads=1)
    serial = one(textures)
    # the terms one by one, each gathered in one piece: the bands add up to them
    base, faces = one.contributions(textures)
    np.testing.assert_allclose(serial, base + sum(faces.values()), rtol=1e-6, atol=1e-6)
    for threads in (2, 3):
        compositor = Compositor(matte, shapes, threads=threads)
        for _ in range(3):  # frame after frame through the reused tables
            np.testing.assert_array_equal(compositor(textures), serial)


@pytest.mark.parametrize("threads", [0, -1, 1.5, True])
def test_bad_thread_counts_are_refused(threads) -> None:
    with pytest.raises(UsageError, match="threads"):
        Compositor(random_matte(np.random.default_rng(18)), {"back": (4, 4)}, threads=threads)


def banded(seed: int, side: int) -> tuple[EnvironmentMatte, dict, dict]:
    """A matte of more than three bands of compositing.composite.BAND_PIXELS, so that helpers take jobs,
    its texture shapes and textures."""
    from compositing.composite import BAND_PIXELS

    rng = np.random.default_rng(seed)
    matte = random_matte(rng, shape=(150, 3 * BAND_PIXELS // 150 + 1))
    return matte, {f: (side, side) for f in FACES}, {f: random_texture(rng, (side, side), np.float32) for f in FACES}


def test_a_job_that_fails_fails_the_frame_without_hanging_a_thread(monkeypatch) -> None:
    import compositing.composite as module

    matte, shapes, textures = banded(19, 8)
    compositor = Compositor(matte, shapes, threads=2)
    real = module._prepare

    def broken(image, *args):
        if image is textures["left"]:
            raise MemoryError("no room for the table")
        return real(image, *args)

    monkeypatch.setattr(module, "_prepare", broken)
    with pytest.raises(MemoryError, match="no room"):
        compositor(textures)
    monkeypatch.setattr(module, "_prepare", real)
    np.testing.assert_array_equal(compositor(textures), Compositor(matte, shapes, threads=1)(textures))


def test_a_thread_held_up_holds_up_only_what_waits_for_its_job(monkeypatch) -> None:
    # The first band of the first face waits until the last band of the last
    # face is done: the other thread must take every other job meanwhile
    # (taking jobs in the list's order, it would wait at the first band of
    # the second face, which waits for the held one).
    import threading

    import compositing.composite as module

    matte, shapes, textures = banded(23, 16)
    compositor = Compositor(matte, shapes, threads=2)
    last_band = len(compositor._bands) - 2
    done = threading.Event()
    real = module._Frame._gather

    def gather(frame, i, face, band):
        if (i, band) == (0, 0):
            assert done.wait(timeout=30), "the other thread stopped at a job that waited"
        real(frame, i, face, band)
        if (i, band) == (len(FACES) - 1, last_band):
            done.set()

    monkeypatch.setattr(module._Frame, "_gather", gather)
    compositor._plans.clear()  # the plan holds the methods
    got = compositor(textures)
    monkeypatch.undo()
    np.testing.assert_array_equal(got, Compositor(matte, shapes, threads=1)(textures))


def test_fixed_point_tables_stay_within_half_a_step_of_float64_means() -> None:
    # 512 x 512 textures, where the fixed-point step is coarse (the largest
    # texel over 16383), and boxes over parts of two texels (where a float32
    # table would lose about three digits) and of the whole face.
    n, (h, w) = 512, (4, 6)
    rng = np.random.default_rng(20)
    kind = rng.integers(0, 3, (len(FACES), h, w))
    k0 = rng.integers(0, n - 1, (len(FACES), h, w, 2))
    two_texels = [(k0 + 0.75) / n, (k0 + 1.25) / n]  # half of each
    lo, hi = (np.where(kind[..., None] == 0, t, np.where(kind[..., None] == 1, e, r)) for t, e, r in zip(
        two_texels, (0.0, 1.0), np.sort(rng.random((2, len(FACES), h, w, 2)), axis=0)))
    A = np.stack([lo[..., 0], hi[..., 0], lo[..., 1], hi[..., 1]], axis=-1).astype(np.float32)
    R = rng.uniform(0.5, 2.0, (len(FACES), h, w, 3)).astype(np.float32)
    alpha = rng.random((h, w)).astype(np.float32)
    matte = EnvironmentMatte(
        F=np.zeros((h, w, 3), np.float32), alpha=alpha, R=R, A=A,
        residual=np.zeros((len(FACES), h, w), np.float32), faces=FACES,
    )
    tops = {"back": 4.0, "left": 1.0, "right": 300.0}
    textures = {f: (rng.random((n, n, 3)) * top).astype(np.float32) for f, top in tops.items()}
    got = Compositor(matte, {f: (n, n) for f in FACES})(textures)
    want = brute_force(matte, textures)
    step = {f: float(textures[f].max()) / ((2**32 - 1) // n**2) for f in FACES}
    bound = sum(np.abs(R[i]) * step[f] / 2 for i, f in enumerate(FACES)) + (1 - alpha[..., None]) * step["back"] / 2
    error = np.abs(got - want)
    assert np.all(error <= bound + 2.0**-23 * np.abs(want))  # plus float32 rounding
    assert 0.3 < error.max() / bound.max() < 1  # the bound is close: fixed point was used


@pytest.mark.parametrize("fractional", [True, False], ids=["fractional", "snapped"])
def test_float64_tables_on_request_lose_no_fixed_point_steps(fractional) -> None:
    # Bright 512 x 512 textures, whose fixed-point step (the largest texel
    # over 16383) is coarse: asked for float64 tables, every box mean is the
    # brute-force one to float32 rounding, far inside half a step.
    n, rng = 512, np.random.default_rng(22)
    matte = random_matte(rng, shape=(4, 6))
    textures = {f: (rng.random((n, n, 3)) * 300).astype(np.float32) for f in FACES}
    shapes = {f: (n, n) for f in FACES}
    want = brute_force(matte, textures, fractional=fractional)
    got = Compositor(matte, shapes, fractional=fractional, fixed_point=False)(textures)
    np.testing.assert_allclose(got, want, rtol=2e-6, atol=0)
    fixed = Compositor(matte, shapes, fractional=fractional)(textures)
    assert np.abs(fixed - want).max() > 5 * np.abs(got - want).max()  # the option changed the tables


@pytest.mark.parametrize("fractional", [True, False], ids=["fractional", "snapped"])
@pytest.mark.parametrize("dtype", [np.float32, np.float16])
def test_boxes_of_one_texel_are_the_texel_however_coarse_the_fixed_point_step(fractional, dtype) -> None:
    # Bright textures (a 512 x 512 one's fixed-point step is 300 / 16383),
    # rectangles inside one texel or exactly on one, and a backdrop at the
    # matte's resolution, whose own cells are single texels: the means are
    # the texels to float32 rounding, not to half a step.
    (h, w), rng = (64, 2), np.random.default_rng(23)
    shapes = {"back": (h, w), "left": (512, 512), "right": (512, 512)}
    A = []
    for ht, wt in shapes.values():
        x, y = rng.integers(0, wt, (h, w)), rng.integers(0, ht, (h, w))
        inset = rng.choice([0.0, 0.3], (h, w))  # on the texel's edges, or inside them
        A.append(np.stack([(x + inset) / wt, (x + 1 - inset) / wt, (y + inset) / ht, (y + 1 - inset) / ht], -1))
    matte = EnvironmentMatte(
        F=np.zeros((h, w, 3), np.float32), alpha=np.full((h, w), 0.5, np.float32),
        R=rng.uniform(0.5, 2.0, (len(FACES), h, w, 3)).astype(np.float32), A=np.float32(A),
        residual=np.zeros((len(FACES), h, w), np.float32), faces=FACES,
    )
    textures = {f: (rng.random((*shape, 3)) * 300).astype(dtype) for f, shape in shapes.items()}
    got = Compositor(matte, shapes, fractional=fractional)(textures)
    np.testing.assert_allclose(got, brute_force(matte, textures, fractional=fractional), rtol=1e-6, atol=0)


def test_integer_textures_composite_exactly_and_negative_ones_in_float64() -> None:
    rng = np.random.default_rng(21)
    matte = random_matte(rng)
    n = 512  # 8-bit on 512 x 512 fits fixed point with step 1
    textures = {f: random_texture(rng, (n, n), np.uint8) for f in FACES}
    compositor = Compositor(matte, {f: (n, n) for f in FACES})
    want = brute_force(matte, textures)
    np.testing.assert_allclose(compositor(textures), want, rtol=1e-6, atol=0)  # float32 rounding only
    # A negative texel: float64 tables, as accurate as ever; signed integers
    # read as such where a box of one texel reads the texture itself.
    for dtype in (np.float32, np.int16):
        signed = {f: image.astype(dtype) - dtype(128) for f, image in textures.items()}
        assert compositor._passes["left"][0][0].texel  # boxes of one texel among them
        np.testing.assert_allclose(compositor(signed), brute_force(matte, signed), rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("fractional", [True, False], ids=["fractional", "snapped"])
def test_a_camera_pixel_straddling_a_texel_edge_sees_both_texels(fractional) -> None:
    # A camera-grid matte: pixels a third of a texel wide see the backdrop
    # directly; the middle one straddles the edge between a black and a white
    # texel, a quarter of it over the white one. Its face rectangle (R = 1)
    # straddles the same edge.
    third = 1 / 6  # of a texture two texels wide
    l = np.float32([[0.5 - 2 * third, 0.5 - 0.75 * third, 0.5 + third]])
    direct = np.stack([l, l + third, np.zeros_like(l), np.ones_like(l)], axis=-1).astype(np.float32)
    alpha = np.float32([[0.0, 0.0, 0.5]])
    matte = EnvironmentMatte(
        F=np.zeros((1, 3, 3), np.float32), alpha=alpha, R=np.ones((1, 1, 3, 3), np.float32),
        A=direct[None], residual=np.zeros((1, 1, 3), np.float32), faces=("back",), direct=direct,
    )
    texture = np.zeros((1, 2, 3), np.float32)
    texture[0, 1] = 1.0  # black | white
    got = Compositor(matte, {"back": (1, 2)}, fractional=fractional)({"back": texture})[0, :, 0]
    base = (1 - alpha[0]) * [0.0, 0.25, 1.0]  # (1 - alpha) B: black, the mix, white
    reflection = np.float32([0.0, 0.25, 1.0])  # R M(T, A), over the same rectangles
    if fractional:
        np.testing.assert_allclose(got, base + reflection, atol=1e-6)
    else:  # snapped, the straddling pixel gets one texel, all black or all white
        assert got[1] in (0.0, 2.0)


def test_rectangles_on_texel_edges_and_just_off_them_get_exact_means() -> None:
    # Rectangles on whole texels of an 8 x 8 texture (read as whole-texel
    # boxes), and the same moved a thousandth of a texel (read fractionally),
    # which must show: a texture of 0 and 1 texels moves a one-texel mean by
    # about 1e-3.
    rng = np.random.default_rng(7)
    n, (h, w) = 8, (8, 4)  # own cells of 1 x 2 texels
    k0 = rng.integers(0, n - 1, (1, h, w, 2))  # the last texel edge left free for the nudge
    k1 = k0 + 1 + rng.integers(0, n - k0 - 2, (1, h, w, 2), endpoint=True)
    nudge = np.where(rng.random((1, h, w, 1)) < 0.5, 1e-3, 0.0)  # half the pixels move
    lo, hi = (k0 + nudge) / n, (k1 + nudge) / n
    A = np.stack([lo[..., 0], hi[..., 0], lo[..., 1], hi[..., 1]], axis=-1).astype(np.float32)
    matte = EnvironmentMatte(
        F=np.zeros((h, w, 3), np.float32), alpha=np.full((h, w), 0.5, np.float32),
        R=np.ones((1, h, w, 3), np.float32), A=A, residual=np.zeros((1, h, w), np.float32), faces=("back",),
    )
    compositor = Compositor(matte, {"back": (n, n)})
    texture = rng.integers(0, 2, (n, n, 3)).astype(np.float32)
    np.testing.assert_allclose(compositor({"back": texture}), brute_force(matte, {"back": texture}), atol=1e-6)
    reflections, background = compositor._passes["back"]
    one = (nudge[..., 0] == 0) & np.all(k1 - k0 == 1, axis=-1)  # one texel, read from the texture
    counts = [np.sum(one), np.sum(nudge[..., 0] == 0) - np.sum(one), np.sum(nudge != 0)]
    assert [(len(p.records), p.texel, p.stride > 0) for p in reflections] == [
        (counts[0], True, False), (counts[1], False, False), (counts[2], False, True)]
    assert [(p.texel, p.stride) for p in background] == [(False, 0)]  # each pixel's own cell: whole texels
