"""Fuzzing the loaders of profiles, manifests and matte files under a 1 GiB address-space limit.

Each loader gets mutated and generated files in a child process whose
address space is capped (``RLIMIT_AS``): a loader may only refuse with the
project's own errors, never raise anything else, exhaust memory or hang.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
LIMIT = 1 << 30
EXAMPLES = 40


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_AS is enforced on Linux")
def test_loaders_raise_only_project_errors_within_1_gib():
    code = (
        "import resource, runpy, sys\n"
        f"resource.setrlimit(resource.RLIMIT_AS, ({LIMIT}, {LIMIT}))\n"
        f"runpy.run_path({str(Path(__file__))!r})['fuzz_all']()\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr[-4000:]
    assert done.stdout.split() == ["profiles", "manifests", "mattes"]


# -- run in the child ------------------------------------------------------------


def fuzz_all() -> None:
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    import numpy as np

    from envmatte.errors import EnvMatteError
    from extraction.matte import EnvironmentMatte, load_matte, save_matte
    from extraction.patterns import PatternSequence
    from rigd.profile import load_profile
    from rigd.session import MANIFEST, FaceEntry, Session

    once = settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
                    suppress_health_check=list(HealthCheck))
    work = Path(tempfile.mkdtemp(prefix="fuzz-loaders-"))

    json_values = st.recursive(
        st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
        lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
        max_leaves=12,
    )

    def mutate(data: bytes, draw) -> bytes:
        """Cut, splice or overwrite a stretch of ``data`` with drawn bytes or a hostile snippet."""
        hostile = [b"9" * 5000, b"[" * 5000, b"*a", b"&a [*a]", b"\xff\xfe", b"1e999", b".inf", b"..", b"/etc/passwd", b"\x00"]
        start = draw(st.integers(0, len(data)))
        end = draw(st.integers(start, min(len(data), start + 64)))
        piece = draw(st.sampled_from(hostile) | st.binary(max_size=32))
        return data[:start] + piece + data[end:]

    def expect_own_errors(load) -> None:
        try:
            load()
        except EnvMatteError:
            pass

    # Profiles ---------------------------------------------------------------
    virtual = (ROOT / "configs" / "virtual.yaml").read_bytes()

    @once
    @given(st.data())
    def profiles(data):
        draw = data.draw
        text = draw(st.sampled_from(["mutated", "generated"]))
        if text == "mutated":
            content = virtual
            for _ in range(draw(st.integers(1, 3))):
                content = mutate(content, draw)
        else:
            content = json.dumps(draw(json_values)).encode()  # JSON is YAML
        path = work / "p.yaml"
        path.write_bytes(content)
        expect_own_errors(lambda: load_profile(path))

    # Manifests --------------------------------------------------------------
    session_root = work / "session"
    session = Session.create(
        session_root, sequence=PatternSequence(4), faces=[FaceEntry(name="back", role="backdrop")],
        response={"kind": "linear", "white": 65535},
    )
    for face, pass_, pattern in session.expected_frames():
        session.add_frame(face, pass_, pattern, np.zeros((4, 4, 3), np.uint16))
    manifest = (session_root / MANIFEST).read_bytes()

    @once
    @given(st.data())
    def manifests(data):
        draw = data.draw
        if draw(st.booleans()):
            content = mutate(manifest, draw)
        else:
            doc = json.loads(manifest)
            frame = draw(st.integers(0, len(doc["frames"]) - 1))
            key = draw(st.sampled_from(["path", "face", "pattern", "sha256", "pass"]))
            doc["frames"][frame][key] = draw(json_values | st.sampled_from(["../x.png", "/etc/passwd", "back", "back/reference"]))
            content = json.dumps(doc).encode()
        (session_root / MANIFEST).write_bytes(content)

        def load():
            opened = Session.open(session_root)
            for entry in opened.manifest.frames[:3]:
                opened.read_frame(entry.face, entry.pass_, entry.pattern)

        expect_own_errors(load)

    # Mattes -----------------------------------------------------------------
    h, w = 6, 5
    matte_path = save_matte(
        EnvironmentMatte(
            F=np.zeros((h, w, 3), np.float32), alpha=np.ones((h, w), np.float32), R=np.zeros((1, h, w, 3), np.float32),
            A=np.zeros((1, h, w, 4), np.float32), residual=np.zeros((1, h, w), np.float32), faces=("back",),
        ),
        work / "m.npz",
    )
    good = matte_path.read_bytes()
    with zipfile.ZipFile(matte_path) as z:
        members = {name: z.read(name) for name in z.namelist()}

    def npy(shape, descr) -> bytes:
        buf = io.BytesIO()
        np.lib.format.write_array_header_1_0(buf, {"descr": descr, "fortran_order": False, "shape": shape})
        return buf.getvalue() + b"\0" * 64

    @once
    @given(st.data())
    def mattes(data):
        draw = data.draw
        how = draw(st.sampled_from(["bytes", "meta", "member"]))
        if how == "bytes":
            content = mutate(good, draw)
        else:
            changed = dict(members)
            if how == "meta":
                changed["meta.json"] = json.dumps(draw(json_values | st.fixed_dictionaries(
                    {"format": st.just("envmatte"), "version": st.just(1),
                     "faces": st.lists(st.text(max_size=4), max_size=3) | json_values,
                     "shape": st.lists(st.integers(-2, 1 << 40), max_size=3) | json_values}))).encode()
            else:
                name = draw(st.sampled_from(sorted(members)))
                shape = tuple(draw(st.lists(st.integers(0, 1 << 40), max_size=4)))
                changed[name] = npy(shape, draw(st.sampled_from(["<f4", "<f8", "|u1", "<f2"])))
            buf = io.BytesIO()
            with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as z:
                for name, payload in changed.items():
                    z.writestr(name, payload)
            content = buf.getvalue()
        matte_path.write_bytes(content)
        expect_own_errors(lambda: load_matte(matte_path))

    try:
        for run in (profiles, manifests, mattes):
            run()
            print(run.__name__, flush=True)
    finally:
        shutil.rmtree(work)
