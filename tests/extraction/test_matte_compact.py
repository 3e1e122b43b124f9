"""The compact matte form (extraction.matte, version 4): per pixel only what its model uses, read back exactly."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest

from envmatte.errors import MatteFormatError
from extraction.extract import extract_matte
from extraction.matte import BACKGROUND, BOX, OPAQUE, EnvironmentMatte, load_matte, save_matte
from extraction.patterns import PatternSequence
from extraction.synthetic import box_photos

DEPTH = {"faces": ["back"], "depths_mm": [0.0, 200.0], "positions_mm": [0.0, 200.0], "middle_mm": None,
         "perspective_mm": None, "connection": "straight"}  # fmt: skip


def _sparse(h=7, w=9, faces=("back", "left"), *, depth=False):
    """A matte of background, opaque and box pixels, some faces unused, every optional member."""
    rng = np.random.default_rng(3)
    m = len(faces)
    kind = rng.integers(0, 3, (h, w))  # 0 background, 1 opaque, 2 box
    used = (kind == 2) & (rng.uniform(size=(m, h, w)) < 0.6)
    lo = rng.uniform(0, 0.5, (m, h, w, 2))
    A = np.stack([lo[..., 0], lo[..., 0] + 0.25, lo[..., 1], lo[..., 1] + 0.5], axis=-1).astype(np.float32)
    A[~used] = 0
    R = np.where(used[..., None], rng.uniform(-0.2, 1, (m, h, w, 3)), 0).astype(np.float32)
    F = np.where(kind[..., None] > 0, rng.uniform(0, 1, (h, w, 3)), 0).astype(np.float32)
    F[np.unravel_index(np.argmax(kind > 0), kind.shape)][0] = -0.0  # a signed zero, read back as such
    arrays = dict(
        F=F, alpha=np.where(kind > 0, rng.uniform(0.1, 1, (h, w)), 0).astype(np.float32), R=R, A=A,
        residual=rng.uniform(0, 1e-3, (m, h, w)).astype(np.float32),
        direct=np.broadcast_to(np.float32([0.1, 0.2, 0.3, 0.4]), (h, w, 4)).copy(),
        model=np.where(used.any(axis=0), BOX, np.where(kind > 0, OPAQUE, BACKGROUND)).astype(np.uint8),
        footprint=(used & (rng.uniform(size=used.shape) < 0.5)).astype(np.uint8),
    )  # fmt: skip
    if depth:
        arrays.update(
            A_far=A + np.float32(0.01) * used[..., None], R_far=R.copy(), F_far=F * np.float32(0.5),
            alpha_far=arrays["alpha"] * np.float32(0.5),
            flip=np.zeros((m, h, w, 2), np.float32), beam=used.astype(np.float32) * (np.arange(m) == 0)[:, None, None],
        )  # fmt: skip
    return EnvironmentMatte(**arrays, faces=faces, meta={"note": "sparse"}, depth=DEPTH if depth else None)


def _same(a: EnvironmentMatte, b: EnvironmentMatte) -> None:
    assert a.arrays().keys() == b.arrays().keys()
    for name, array in a.arrays().items():
        got = getattr(b, name)
        assert got.dtype == array.dtype and got.shape == array.shape and got.tobytes() == array.tobytes(), name
    assert (a.faces, a.meta, a.depth) == (b.faces, b.meta, b.depth)


@pytest.mark.parametrize("depth", [False, True])
def test_compact_round_trip_is_bit_exact_and_stores_only_what_is_used(tmp_path, depth):
    matte = _sparse(depth=depth)
    path = save_matte(matte, tmp_path / "c.npz", compact=True)
    _same(matte, load_matte(path))
    with np.load(path, allow_pickle=False) as z:  # still plain .npy members
        stored = {name: z[name].shape for name in z.files if name != "meta.json"}
    kind = matte.model
    entries = int(np.sum(np.any(matte.R != 0, axis=-1) | np.any(matte.A != 0, axis=-1)))
    assert stored["F"] == (int(np.sum(kind != BACKGROUND)), 3) and stored["alpha"] == (int(np.sum(kind != BACKGROUND)),)
    assert stored["R"] == (entries, 3) and stored["A"] == (entries, 4) and stored["footprint"] == (entries,)
    assert stored["residual"] == matte.residual.shape and stored["direct"] == matte.direct.shape
    assert json.loads(zipfile.ZipFile(path).read("meta.json"))["version"] == 4
    dense = save_matte(matte, tmp_path / "d.npz")
    assert json.loads(zipfile.ZipFile(dense).read("meta.json"))["version"] == 3


def test_an_extracted_matte_stores_per_pixel_what_its_model_needs(tmp_path):
    n = 16
    y, x = np.mgrid[:n, :n]
    r = np.hypot(x - n / 2 + 0.5, y - n / 2 + 0.5)
    alpha = (r < 6).astype(np.float64)
    glass = r < 3.5
    R = np.where(glass, 0.8, 0.0)[None, ..., None] * np.ones(3)
    A = np.where(glass[None, ..., None], np.float64([0.25, 0.5, 0.5, 0.625]), 0.0)
    seq = PatternSequence(n)
    rng = np.random.default_rng(0)
    matte = extract_matte(seq, box_photos(seq, 0.2 * alpha[..., None] * np.ones(3), alpha, R, A, noise=0.002, rng=rng))
    path = save_matte(matte, tmp_path / "c.npz", compact=True)
    _same(matte, load_matte(path))
    counts = json.loads(zipfile.ZipFile(path).read("meta.json"))["compact"]
    code = matte.model & 127
    assert counts["pixels"] == np.sum(code != BACKGROUND) < n * n
    assert counts["entries"] == [int(np.sum(code == BOX))] and 0 < counts["entries"][0] < counts["pixels"]


# -- hostile compact files: refused with one line naming the file ----------------


def _members(path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as z:
        return {name: z.read(name) for name in z.namelist()}


def _rezip(path, members: dict[str, bytes]):
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z:
        for name, data in members.items():
            z.writestr(name, data)
    return path


def _npy(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array)
    return buf.getvalue()


def _refused(path, match, **kwargs) -> None:
    with pytest.raises(MatteFormatError, match=match) as info:
        load_matte(path, **kwargs)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


@pytest.fixture
def compact(tmp_path):
    path = save_matte(_sparse(), tmp_path / "c.npz", compact=True)
    members = _members(path)
    return path, members, json.loads(members["meta.json"])


def test_counts_beyond_the_image_or_of_the_wrong_kind_are_refused(compact):
    path, members, header = compact
    wrong = (
        {"pixels": 64, "entries": [1, 1]}, {"pixels": 3, "entries": [1, 10**12]}, {"pixels": 3, "entries": [1]},
        {"pixels": True, "entries": [1, 1]}, {"pixels": 3.0, "entries": [1, 1]}, {"pixels": -1, "entries": [0, 0]},
        [3, [1, 1]], None,
    )  # fmt: skip
    for counts in wrong:
        meta = json.dumps({**header, "compact": counts}).encode()
        _refused(_rezip(path, {**members, "meta.json": meta}), "'compact' must be")


def test_counts_that_disagree_with_the_members_are_refused(compact):
    path, members, header = compact
    n = header["compact"]["pixels"]
    # one more pixel declared than F.npy holds: refused before F's data is read
    more = json.dumps({**header, "compact": {**header["compact"], "pixels": n + 1}}).encode()
    _refused(_rezip(path, {**members, "meta.json": more}), r"but meta.json declares float32 \(%d, 3\)" % (n + 1))
    marks = np.load(io.BytesIO(members["pixels.npy"]))
    flipped = marks.copy()
    flipped[0] ^= 0x80
    now = n - 1 if marks[0] & 0x80 else n + 1
    _refused(_rezip(path, {**members, "pixels.npy": _npy(flipped)}), rf"pixels.npy marks \[{now}\] values")
    padded = marks.copy()
    padded[-1] |= 1  # 63 pixels in 8 bytes: the last bit is past the image
    _refused(_rezip(path, {**members, "pixels.npy": _npy(padded)}), "past the image's 63")
    entries = np.load(io.BytesIO(members["entries.npy"]))
    swapped = entries[::-1].copy()  # the faces' marks exchanged: other counts per face
    if not np.array_equal(swapped, entries):
        _refused(_rezip(path, {**members, "entries.npy": _npy(swapped)}), "entries.npy marks")


def test_missing_or_misplaced_marks_are_refused(compact, tmp_path):
    path, members, header = compact
    _refused(_rezip(path, {k: v for k, v in members.items() if k != "entries.npy"}), "lacks the member entries.npy")
    dense = save_matte(_sparse(), tmp_path / "d.npz")
    stray = {**_members(dense), "pixels.npy": members["pixels.npy"]}
    _refused(_rezip(dense, stray), "holds pixels but is of dense version 3")
    meta = json.dumps({**header, "version": 3}).encode()
    _refused(_rezip(path, {**members, "meta.json": meta}), "'compact' belongs to version 4")


def test_a_compact_file_that_would_expand_past_the_cap_is_refused(tmp_path):
    h = w = 300
    matte = EnvironmentMatte(
        F=np.zeros((h, w, 3), np.float32), alpha=np.zeros((h, w), np.float32),
        R=np.zeros((3, h, w, 3), np.float32), A=np.zeros((3, h, w, 4), np.float32),
        residual=np.zeros((3, h, w), np.float32), faces=("back", "left", "right"),
    )  # fmt: skip
    path = save_matte(matte, tmp_path / "empty.npz", compact=True)
    # a few kB of marks and a dense residual, but 9 MB once expanded
    _refused(path, "expands to", max_bytes=2 << 20)
    _same(matte, load_matte(path))


def test_mutated_compact_files_raise_only_matte_errors(compact):
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    path, members, header = compact
    good = path.read_bytes()
    counts = st.integers(-2, 1 << 40) | st.booleans() | st.none() | st.floats() | st.text(max_size=3)

    @settings(max_examples=60, deadline=None, derandomize=True, database=None, suppress_health_check=list(HealthCheck))
    @given(st.data())
    def mutated(data):
        draw = data.draw
        how = draw(st.sampled_from(["bytes", "counts", "member"]))
        if how == "bytes":
            content = bytearray(good)
            for _ in range(draw(st.integers(1, 8))):
                content[draw(st.integers(0, len(content) - 1))] = draw(st.integers(0, 255))
            path.write_bytes(bytes(content))
        else:
            changed = dict(members)
            if how == "counts":
                compact = {"pixels": draw(counts), "entries": draw(st.lists(counts, max_size=3) | counts)}
                changed["meta.json"] = json.dumps({**header, "compact": compact}).encode()
            else:
                name = draw(st.sampled_from(["pixels.npy", "entries.npy", "F.npy", "R.npy", "alpha.npy"]))
                shape = tuple(draw(st.lists(st.integers(0, 300), max_size=3)))
                dtype = np.uint8 if name in ("pixels.npy", "entries.npy") else np.float32
                changed[name] = _npy(np.full(shape, draw(st.integers(0, 255)), dtype))
            _rezip(path, changed)
        try:
            load_matte(path)
        except MatteFormatError as exc:
            assert "\n" not in str(exc) and str(path) in str(exc)

    mutated()
