import zipfile

import numpy as np
import pytest

from envmatte.errors import MatteFormatError
from extraction.matte import EnvironmentMatte, load_matte, save_matte


def _matte(h=6, w=5, faces=("back", "left")):
    rng = np.random.default_rng(1)
    m = len(faces)
    lo = rng.uniform(0, 0.5, (m, h, w, 2)).astype(np.float32)
    A = np.stack([lo[..., 0], lo[..., 0] + 0.3, lo[..., 1], lo[..., 1] + 0.5], axis=-1).astype(np.float32)
    return EnvironmentMatte(
        F=rng.uniform(0, 1, (h, w, 3)).astype(np.float32),
        alpha=rng.uniform(0, 1, (h, w)).astype(np.float32),
        R=rng.uniform(0, 1, (m, h, w, 3)).astype(np.float32),
        A=A,
        residual=rng.uniform(0, 1, (m, h, w)).astype(np.float32),
        faces=faces,
        meta={"settings": {"eps": 0.03}},
    )


def test_round_trip_is_exact(tmp_path):
    m = _matte()
    path = save_matte(m, tmp_path / "m.npz")
    again = load_matte(path)
    for name in ("F", "alpha", "R", "A", "residual"):
        np.testing.assert_array_equal(getattr(again, name), getattr(m, name))
    assert again.faces == ("back", "left") and again.meta == m.meta


def test_readable_by_numpy_without_pickle(tmp_path):
    path = save_matte(_matte(), tmp_path / "m.npz")
    with np.load(path, allow_pickle=False) as z:
        assert z["R"].shape == (2, 6, 5, 3)


def test_truncated_file_is_refused(tmp_path):
    path = save_matte(_matte(40, 40), tmp_path / "m.npz")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(MatteFormatError, match="m.npz"):
        load_matte(path)


def test_flipped_bytes_fail_the_crc(tmp_path):
    path = save_matte(_matte(40, 40), tmp_path / "m.npz")
    with zipfile.ZipFile(path) as z:
        info = z.getinfo("F.npy")
        start = info.header_offset + 30 + len(info.filename) + len(info.extra)
    data = bytearray(path.read_bytes())
    for k in range(start + 10, start + 60):
        data[k] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(MatteFormatError, match="damaged|not a readable"):
        load_matte(path)


def test_other_files_and_missing_files_are_refused(tmp_path):
    with pytest.raises(MatteFormatError, match="does not exist"):
        load_matte(tmp_path / "nope.npz")
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    with pytest.raises(MatteFormatError, match="meta.json"):
        load_matte(other)
    text = tmp_path / "text.npz"
    text.write_text("hello")
    with pytest.raises(MatteFormatError, match="not a readable"):
        load_matte(text)


def test_inconsistent_arrays_are_refused(tmp_path):
    m = _matte()
    with pytest.raises(MatteFormatError, match="R has shape"):
        EnvironmentMatte(m.F, m.alpha, m.R[:1], m.A, m.residual, m.faces)
    bad = m.A.copy()
    bad[0, 0, 0, 1] = bad[0, 0, 0, 0] - 0.1
    with pytest.raises(MatteFormatError, match="r < l"):
        EnvironmentMatte(m.F, m.alpha, m.R, bad, m.residual, m.faces)
    with pytest.raises(MatteFormatError, match="NaN"):
        EnvironmentMatte(m.F * np.nan, m.alpha, m.R, m.A, m.residual, m.faces)


def test_failed_write_leaves_the_old_file(tmp_path, monkeypatch):
    path = save_matte(_matte(), tmp_path / "m.npz")
    before = path.read_bytes()
    import envmatte.atomic as atomic

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(atomic.os, "replace", boom)
    with pytest.raises(OSError):
        save_matte(_matte(8, 8), path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["m.npz"]
