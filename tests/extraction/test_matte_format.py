import json
import os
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


# -- hostile files: refused before anything is decompressed or allocated ---------


def _members(path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as z:
        return {name: z.read(name) for name in z.namelist()}


def _rezip(path, members: dict[str, bytes], compression=zipfile.ZIP_DEFLATED):
    with zipfile.ZipFile(path, "w", compression=compression) as z:
        for name, data in members.items():
            z.writestr(name, data)
    return path


def _npy_header(shape) -> bytes:
    """The first bytes of a float32 .npy file of ``shape``, without its data."""
    import io

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<f4", "fortran_order": False, "shape": shape})
    return buf.getvalue()


def _forge_size(path, member: str, size: int) -> None:
    """Rewrite ``member``'s uncompressed size in the zip's local and central headers (a zip bomb's claim)."""
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as z:
        info = z.getinfo(member)
        central = z.start_dir
    data[info.header_offset + 22 : info.header_offset + 26] = size.to_bytes(4, "little")
    pos = central
    while data[pos : pos + 4] == b"PK\x01\x02":
        n, extra, comment = (int.from_bytes(data[pos + k : pos + k + 2], "little") for k in (28, 30, 32))
        if data[pos + 46 : pos + 46 + n].decode() == member:
            data[pos + 24 : pos + 28] = size.to_bytes(4, "little")
        pos += 46 + n + extra + comment
    path.write_bytes(bytes(data))


def _refused(path, match, **kwargs) -> str:
    with pytest.raises(MatteFormatError, match=match) as info:
        load_matte(path, **kwargs)
    assert "\n" not in str(info.value) and str(path) in str(info.value)
    return str(info.value)


def test_a_meta_json_that_is_not_an_object_is_refused(tmp_path):
    path = save_matte(_matte(), tmp_path / "m.npz")
    members = _members(path)
    for meta, match in ((b"[1, 2]", "meta.json is a list, not an object"), (b"[" * 100000, "nested too deeply"),
                        (b"\xff", "not JSON"), (json.dumps({**json.loads(members["meta.json"]), "meta": [1]}).encode(), "'meta' must be an object")):
        _refused(_rezip(path, {**members, "meta.json": meta}), match)


def test_huge_declared_shapes_are_refused_before_allocation(tmp_path):
    path = save_matte(_matte(), tmp_path / "m.npz")
    members = _members(path)
    header = json.loads(members["meta.json"])
    # 60000 x 60000 with two faces: the 112 GiB a trusting loader would allocate.
    _refused(_rezip(path, {**members, "meta.json": json.dumps({**header, "shape": [60000, 60000]}).encode()}), r"GiB of arrays, more than")
    _refused(_rezip(path, {**members, "meta.json": json.dumps({**header, "shape": [6, 10**9]}).encode()}), r"'shape' must be \[H, W\]")
    # An .npy header claiming 4 TiB behind a small meta.json.
    _refused(_rezip(path, {**members, "F.npy": _npy_header((1 << 20, 1 << 20, 1))}), r"but meta.json declares float32 \(6, 5, 3\)")


def test_a_zip_bomb_is_refused_by_its_declared_sizes(tmp_path):
    path = save_matte(_matte(), tmp_path / "m.npz")
    _forge_size(path, "R.npy", 3 << 30)  # 3 GiB claimed by a member of a few hundred bytes
    _refused(path, "compression ratio beyond deflate")
    members = _members(save_matte(_matte(), tmp_path / "n.npz"))
    import io

    big = io.BytesIO()
    np.save(big, np.zeros((600, 500, 3), np.float32))
    _refused(_rezip(tmp_path / "n.npz", {**members, "F.npy": big.getvalue()}), r"larger than the \(6, 5, 3\)")


def test_a_matte_over_the_size_cap_is_refused(tmp_path):
    path = save_matte(_matte(40, 40), tmp_path / "m.npz")
    _refused(path, "more than the", max_bytes=1000)
    assert load_matte(path).shape == (40, 40)


def test_other_members_and_compressions_are_refused(tmp_path):
    path = save_matte(_matte(), tmp_path / "m.npz")
    members = _members(path)
    _refused(_rezip(path, {**members, "extra.bin": b"x"}), "other or repeated members")
    _refused(_rezip(path, members, compression=zipfile.ZIP_BZIP2), "only stored or deflated")


def test_a_link_to_a_device_is_refused_without_reading(tmp_path):
    if not os.path.exists("/dev/zero"):
        pytest.skip("no /dev/zero")
    link = tmp_path / "m.npz"
    link.symlink_to("/dev/zero")
    _refused(link, "not a regular file")
