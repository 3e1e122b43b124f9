"""Seconds a simulated session takes: the capture engine's whole session against capture plus a separate extraction.

Run from the repository root::

    python benchmarks/bench_simulate.py                  # 32 and 64 texels, glass-sphere, 3 faces
    python benchmarks/bench_simulate.py --resolutions 64 128

:func:`rigd.simulate.simulate_session` runs the capture engine on virtual
devices: every frame pipelined, checked against its frame and stored, each
face extracted while the next is captured, the matte and its preview
saved. The rig's light transport is traced and the kernels compiled
before the clock starts. The
figures printed: the session (``session_s``), and a separate
:func:`rigd.extract.extract_session` of the same session (``extract_s``),
so a simulator that only captured costs about ``session_s`` minus the
overlapped extraction. To compare with another tree, run a copy of this
file from outside the repository with ``PYTHONPATH`` set to that tree.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drivers.virtual.rig import VirtualRig  # noqa: E402
from extraction.patterns import PatternSequence  # noqa: E402
from rigd.extract import extract_session  # noqa: E402
from rigd.simulate import simulate_session  # noqa: E402


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolutions", type=int, nargs="+", default=[32, 64])
    parser.add_argument("--scene", default="glass-sphere")
    parser.add_argument("--spp", type=int, default=2)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-simulate-") as tmp:  # compiles the numba kernels first
        simulate_session(VirtualRig(args.scene, resolution=8, spp=1), Path(tmp) / "s", sequence=PatternSequence(8))
    print("| texels | frames | session_s | extract_s | matte.npz |")
    print("|---|---|---|---|---|")
    for n in args.resolutions:
        rig = VirtualRig(args.scene, resolution=n, spp=args.spp)
        rig.transport, rig.empty  # noqa: B018 - traced before the clock starts
        with tempfile.TemporaryDirectory(prefix="bench-simulate-") as tmp:
            start = time.perf_counter()
            session = simulate_session(rig, Path(tmp) / "s", sequence=PatternSequence(n))
            session_s = time.perf_counter() - start
            start = time.perf_counter()
            extract_session(session)
            extract_s = time.perf_counter() - start
            matte = "yes" if (session.root / "matte.npz").exists() else "no"
            print(f"| {n} | {len(session.manifest.frames)} | {session_s:.2f} | {extract_s:.2f} | {matte} |")


if __name__ == "__main__":
    main()
