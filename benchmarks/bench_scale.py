"""The cost curve of extraction: seconds, covered pixels per second and peak memory against face size.

Run from the repository root::

    python benchmarks/bench_scale.py --sizes 512 1024 --virtual-sizes 512          # small, minutes
    python benchmarks/bench_scale.py                                               # 512² to 4096² (quiet machine)
    python benchmarks/bench_scale.py --sizes 2048 --executors dask:1 dask:2        # the cluster's scaling

Sessions are stored in ``.npy`` frames (``storage.frame_files: npy``) and
extracted from disk tile by tile (:mod:`rigd.frames`), one run per
executor in a process of its own, so its peak memory (the resident memory
of its whole process tree, pool workers included, sampled every 50 ms) is
its own. ``seconds`` start once the pool has started (a rig starts it with
the session, while it photographs): ``start`` is that start, for Dask the
LocalCluster's processes and each worker's imports and compiled kernels
(:func:`rigd.pool.make_executor`). ``prepare`` is the part of the seconds
spent preparing the backdrop (coverage, profiles, residuals; band by band,
over the pool).
``cpu s`` is the CPU time of that process tree (user and system, pool
workers included, the session's loading and the pool's start too; sampled
with the memory, so a process's last 50 ms are lost): on a shared machine
the seconds depend on the others' load, the CPU time much less.

- **box**: one backdrop face of synthetic box-model photographs
  (:func:`extraction.synthetic.box_rows`) at the glass sphere's coverage,
  a disk over 27% of the pixels, 16-bit; written a band of rows at a time.
- **virtual**: the virtual rig's glass sphere (texture-aligned camera,
  1 ray per pixel, three faces); its rendering is slow at large sizes.

Executors are ``serial``, ``thread``, ``process`` and ``dask`` (a
LocalCluster), ``NAME:WORKERS`` for another worker count than
``--workers``. ``--check-up-to`` also extracts each session in memory (every
photograph loaded, as PNG sessions are) and reports whether each run's
matte is identical to it. Prints a table and writes ``scale.png`` (needs
matplotlib: ``pip install -e '.[bench]'``) and ``scale.json`` to ``--out``;
the memory sampler needs psutil (``pip install -e '.[dask]'`` brings it).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
#: The glass sphere's share of covered pixels on the virtual rig.
COVERAGE = 0.27
#: Rows rendered at a time when writing a synthetic session.
BAND = 128
FIELDS = ("F", "alpha", "R", "A", "residual")


def box_session(root: Path, n: int, *, seed: int = 0):
    """A session of one backdrop face, ``n x n`` pixels and texels: a disk of box-model pixels over 27%.

    Rendered a band of rows at a time, every frame's band appended to its
    own file, so nothing larger than a band of all frames is held; then each
    frame is stored (one in memory at a time) and its file removed.
    """
    from calibration.photometry import LinearResponse
    from extraction.patterns import PatternSequence
    from extraction.synthetic import box_rows
    from rigd.session import Session, rig_faces

    if (root / "manifest.json").exists():
        session = Session.open(root)
        if not session.missing_frames():
            return session
        raise SystemExit(f"{root} holds an unfinished session; remove it and run again")
    seq = PatternSequence(n)
    session = Session.create(
        root, sequence=seq, faces=rig_faces(["back"]), response=LinearResponse(), frame_files="npy",
        rig={"kind": "synthetic-box", "coverage": COVERAGE, "seed": seed},
    )
    keys = [(pass_, p.name) for pass_ in ("reference", "object") for p in seq]
    parts = root / "parts"
    parts.mkdir()
    files = {key: open(parts / f"{key[0]}-{key[1]}.npy", "wb") for key in keys}
    try:
        for f in files.values():  # the header of an (n, n, 3) uint16 array; the rows follow band by band
            np.lib.format.write_array_header_1_0(f, {"descr": "<u2", "fortran_order": False, "shape": (n, n, 3)})
        for top in range(0, n, BAND):
            F, alpha, R, A = _matte(n, top, min(BAND, n - top), seed)
            for k, p in enumerate(seq):
                obj, ref = box_rows(seq, p.name, F, alpha, R, A, top=top, height=n)
                for pass_, image in (("reference", ref), ("object", obj)):
                    rng = np.random.default_rng([seed, top, k, pass_ == "object"])
                    shot = image + 0.002 * rng.standard_normal(image.shape, dtype=np.float32)
                    files[pass_, p.name].write(np.rint(np.clip(shot, 0.0, 1.0) * 65535).astype("<u2").tobytes())
    finally:
        for f in files.values():
            f.close()
    for pass_, name in keys:
        path = parts / f"{pass_}-{name}.npy"
        session.add_frame("back", pass_, name, np.load(path))
        path.unlink()
    parts.rmdir()
    return session


def _matte(n: int, top: int, rows: int, seed: int):
    """Rows ``top..top+rows`` of the synthetic matte: a refracting disk covering ``COVERAGE`` of the face."""
    y, x = np.mgrid[top : top + rows, :n].astype(np.float64) + 0.5
    c, radius = n / 2, n * np.sqrt(COVERAGE / np.pi)
    inside = (x - c) ** 2 + (y - c) ** 2 <= radius**2
    rng = np.random.default_rng([seed, top])
    F = rng.uniform(0.0, 0.1, (rows, n, 3)) * inside[..., None]
    R = rng.uniform(0.3, 0.7, (rows, n, 3)) * inside[..., None]
    # Inverted and shrunk, as a glass ball shows what is behind it; rectangles of 1 to 8 texels.
    u, v = (c - 0.6 * (x - c)) / n, (c - 0.6 * (y - c)) / n
    size = rng.integers(1, 9, (2, rows, n)) / n
    A = np.stack([u, u + size[0], v, v + size[1]], axis=-1).clip(0.0, 1.0) * inside[..., None]
    return F, inside.astype(np.float64), R, A


def virtual_session(root: Path, n: int):
    """The virtual rig's glass sphere at ``n x n``, 1 ray per pixel, in ``.npy`` frames."""
    from drivers.virtual.rig import VirtualRig
    from extraction.patterns import PatternSequence
    from rigd.session import Session
    from rigd.simulate import simulate_session

    if (root / "manifest.json").exists():
        return Session.open(root)
    return simulate_session(VirtualRig("glass-sphere", resolution=n, spp=1), root, sequence=PatternSequence(n), frame_files="npy")


def digest(matte) -> str:
    """One checksum of the matte's arrays: equal digests, identical mattes."""
    h = hashlib.sha256()
    for name in FIELDS:
        h.update(np.ascontiguousarray(getattr(matte, name)).tobytes())
    return h.hexdigest()[:16]


def run_one(session_dir: str, executor: str, workers: int, tile_pixels: int, in_memory: bool) -> dict:
    """Extract one session (in this process); what the parent prints."""
    from extraction.extract import extract_matte
    from extraction.settings import ExtractionSettings
    from rigd.extract import camera_frame, extract_session, face_photos
    from rigd.pool import make_executor
    from rigd.profile import ExtractionPoolConfig
    from rigd.session import Session

    session = Session.open(session_dir)
    settings = ExtractionSettings(tile_pixels=tile_pixels)
    start = time.perf_counter()
    with make_executor(ExtractionPoolConfig(executor=executor, workers=workers)) as pool:
        started = time.perf_counter()
        if in_memory:
            faces = face_photos(session)
            matte = extract_matte(
                session.sequence, faces, settings, frame=camera_frame(session), executor=pool
            )
        else:
            matte = extract_session(session, settings, executor=pool)
        seconds = time.perf_counter() - started
    return {
        "seconds": seconds,
        "pool_start": started - start,
        "covered": matte.meta["pixels"]["covered"],
        "total": matte.meta["pixels"]["total"],
        "faces": len(matte.faces),
        "tiles": matte.meta["tiles"],
        "prepare_s": matte.meta["seconds"]["prepare"],
        "digest": digest(matte),
    }


def measured(session_dir: Path, executor: str, workers: int, tile_pixels: int, *, in_memory: bool = False) -> dict:
    """:func:`run_one` in a child process, with the peak resident memory of its process tree."""
    import psutil

    command = [sys.executable, __file__, "--run-one", str(session_dir), executor, str(workers), str(tile_pixels)]
    command += ["--in-memory"] if in_memory else []
    child = subprocess.Popen(command, stdout=subprocess.PIPE, text=True, cwd=ROOT)
    peak = [0]
    cpu: dict[int, float] = {}  # pid -> its CPU seconds when last seen

    def sample() -> None:
        proc = psutil.Process(child.pid)
        while child.poll() is None:
            try:
                tree = [proc, *proc.children(recursive=True)]
                peak[0] = max(peak[0], sum(_rss(p) for p in tree))
                cpu.update((p.pid, _cpu(p, cpu.get(p.pid, 0.0))) for p in tree)
            except psutil.Error:
                pass
            time.sleep(0.05)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    out, _ = child.communicate()
    sampler.join()
    if child.returncode != 0:
        raise SystemExit(f"extraction of {session_dir} with {executor} failed (exit {child.returncode})")
    return {**json.loads(out.strip().splitlines()[-1]), "peak_mb": peak[0] / 2**20, "cpu_s": sum(cpu.values())}


def _cpu(process, last: float) -> float:
    """A process's CPU seconds so far (user and system); ``last`` if it has gone (its last 50 ms are lost)."""
    import psutil

    try:
        times = process.cpu_times()
        return times.user + times.system
    except psutil.Error:
        return last


def _rss(process) -> int:
    import psutil

    try:
        return process.memory_info().rss
    except psutil.Error:
        return 0


def chart(rows: list[dict], path: Path) -> bool:
    """Seconds against covered pixels, one line per data set and executor; False without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for key in sorted({(r["data"], r["executor"]) for r in rows}):
        line = sorted((r["covered"], r["seconds"]) for r in rows if (r["data"], r["executor"]) == key)
        ax.plot(*zip(*line), marker="o", label=f"{key[0]}, {key[1]}")
    ax.set(xscale="log", yscale="log", xlabel="covered pixels (all faces)", ylabel="seconds",
           title="Extraction cost against size (frames read by windows)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="*", default=[512, 1024, 2048, 4096], help="box session sizes (pixels a side)")
    parser.add_argument("--virtual-sizes", type=int, nargs="*", default=[512, 1024], help="virtual-rig session sizes")
    parser.add_argument("--executors", nargs="+", default=["serial", "thread", "process", "dask", "dask:1"],
                        help="NAME or NAME:WORKERS, NAME one of serial, thread, process, dask")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--tile-pixels", type=int, default=16384, help="covered pixels per tile (profile: extraction.tile_pixels)")
    parser.add_argument("--check-up-to", type=int, default=1024, help="compare with in-memory extraction up to this size")
    parser.add_argument("--data", type=Path, help="keep the sessions here (reused by the next run)")
    parser.add_argument("--out", type=Path, default=Path("bench-scale"), help="where scale.png and scale.json go")
    parser.add_argument("--run-one", nargs=4, help=argparse.SUPPRESS)
    parser.add_argument("--in-memory", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.run_one:
        session, executor, workers, tile_pixels = args.run_one
        print(json.dumps(run_one(session, executor, int(workers), int(tile_pixels), args.in_memory)))
        return 0
    with tempfile.TemporaryDirectory(prefix="bench-scale-") as tmp:
        data = args.data or Path(tmp)
        rows = []
        print(f"{'data':8} {'size':>5} {'covered':>9} {'executor':10} {'start':>6} {'seconds':>8} {'prepare':>8} {'cpu s':>8} "
              f"{'covered px/s':>12} {'peak MB':>8} {'identical':>9}")
        for kind, sizes, make in (("box", args.sizes, box_session), ("virtual", args.virtual_sizes, virtual_session)):
            for n in sizes:
                made = time.perf_counter()
                session_dir = data / f"{kind}-{n}"
                make(session_dir, n)
                print(f"# {kind} {n}x{n}: session ready in {time.perf_counter() - made:.1f} s ({session_dir})", flush=True)
                reference = None
                if n <= args.check_up_to:
                    reference = measured(session_dir, "serial", 1, args.tile_pixels, in_memory=True)
                    rows.append(_row(kind, n, "in-memory serial", reference, None))
                for spec in args.executors:
                    name, _, count = spec.partition(":")
                    workers = int(count or args.workers)
                    label = name if name == "serial" else f"{name}:{workers}"
                    result = measured(session_dir, name, workers, args.tile_pixels)
                    same = None if reference is None else result["digest"] == reference["digest"]
                    rows.append(_row(kind, n, label, result, same))
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "scale.json").write_text(json.dumps(rows, indent=2) + "\n")
        drawn = chart(rows, args.out / "scale.png")
        print(f"# wrote {args.out / 'scale.json'}" + (f" and {args.out / 'scale.png'}" if drawn else
              " (no chart: matplotlib is missing; pip install -e '.[bench]')"))
    return 0 if all(r["identical"] is not False for r in rows) else 1


def _row(kind: str, n: int, executor: str, result: dict, same: bool | None) -> dict:
    row = {"data": kind, "size": n, "executor": executor, **result, "identical": same}
    rate = result["covered"] / result["seconds"] if result["seconds"] else float("nan")
    mark = "-" if same is None else ("yes" if same else "NO")
    print(f"{kind:8} {n:5d} {result['covered']:9d} {executor:10} {result['pool_start']:6.2f} {result['seconds']:8.2f} "
          f"{result['prepare_s']:8.2f} {result['cpu_s']:8.1f} {rate:12,.0f} {result['peak_mb']:8.0f} {mark:>9}", flush=True)
    return row


if __name__ == "__main__":
    sys.exit(main())
