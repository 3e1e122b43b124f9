"""The extraction pool: every executor a profile can name gives the serial matte."""

from __future__ import annotations

import concurrent.futures
import functools
import importlib.util
import os
import sys
import time

import numpy as np
import pytest

from envmatte.errors import UsageError
from extraction import extract as extract_module
from extraction.extract import assemble, extract_matte, face_stacks, prepare, solve_face
from extraction.patterns import PatternSequence
from extraction.synthetic import box_photos
from rigd import pool as pool_module
from rigd.pool import describe, extraction_settings, make_executor, peak_rss_mb, pool_peak_rss_mb
from rigd.profile import ExtractionPoolConfig

FIELDS = ("F", "alpha", "R", "A", "residual")


@pytest.fixture(scope="module")
def scene():
    """Photographs of a random box-model matte on three faces: a disk of covered pixels."""
    rng = np.random.default_rng(3)
    n, m = 16, 3
    y, x = np.mgrid[:n, :n]
    inside = ((x - n / 2) ** 2 + (y - n / 2) ** 2 <= 36)[..., None]
    F = rng.uniform(0, 0.3, (n, n, 3)) * inside
    alpha = inside[..., 0].astype(float)
    R = rng.uniform(0.2, 0.8, (m, n, n, 3)) * inside
    lo = rng.integers(0, n // 2, (m, n, n, 2))
    hi = lo + rng.integers(1, n // 2, (m, n, n, 2))
    A = np.stack([lo[..., 0], hi[..., 0], lo[..., 1], hi[..., 1]], axis=-1) / n * inside
    seq = PatternSequence(n)
    photos = box_photos(seq, F, alpha, R, A, faces=("back", "left", "right"), noise=0.001, rng=rng)
    return seq, photos


def _same(a, b):
    for name in FIELDS:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


@pytest.mark.parametrize("kind", ["thread", "process"])
def test_thread_and_process_pools_give_the_serial_matte(scene, kind, monkeypatch):
    monkeypatch.setattr(extract_module, "TILE_PIXELS", 29)  # several tiles a face
    seq, photos = scene
    with make_executor(ExtractionPoolConfig(executor="serial")) as none:
        assert none is None
        serial = extract_matte(seq, photos, executor=none)
    with make_executor(ExtractionPoolConfig(executor=kind, workers=2)) as pool:
        parallel = extract_matte(seq, photos, executor=pool)
    assert parallel.meta["tiles"] == serial.meta["tiles"] > 3
    _same(parallel, serial)


def test_faces_solved_one_by_one_assemble_to_the_same_matte(scene, monkeypatch):
    monkeypatch.setattr(extract_module, "TILE_PIXELS", 29)
    seq, photos = scene
    whole = extract_matte(seq, photos)
    prep = prepare(seq, photos[0])
    with make_executor(ExtractionPoolConfig(executor="thread", workers=2)) as pool:
        # Sidedrops first: a sidedrop needs only the preparation, not the backdrop's solve.
        sides = [solve_face(prep, face, executor=pool) for face in photos[1:]]
        back = solve_face(prep, photos[0], executor=pool)
    _same(assemble(prep, [back, *sides]), whole)
    _same(assemble(prep, [back, *sides]), whole)  # completed in the solutions' arrays, the same again


def test_faces_solved_into_the_rows_of_one_stack_assemble_without_a_copy(scene, monkeypatch):
    monkeypatch.setattr(extract_module, "TILE_PIXELS", 29)
    seq, photos = scene
    prep = prepare(seq, photos[0])
    stacks = face_stacks(prep, len(photos))
    matte = assemble(prep, [solve_face(prep, face, out=tuple(s[i] for s in stacks)) for i, face in enumerate(photos)])
    _same(matte, extract_matte(seq, photos))
    for name, stack in zip(("R", "A", "residual"), stacks):  # the matte's arrays are the stacks themselves
        assert np.shares_memory(getattr(matte, name), stack), name


@pytest.mark.skipif(importlib.util.find_spec("distributed") is None, reason="dask.distributed is not installed")
def test_a_dask_local_cluster_gives_the_serial_matte(scene, monkeypatch):
    monkeypatch.setattr(extract_module, "TILE_PIXELS", 29)
    seq, photos = scene
    serial = extract_matte(seq, photos)
    with make_executor(ExtractionPoolConfig(executor="dask", workers=2)) as pool:
        clustered = extract_matte(seq, photos, executor=pool)
    _same(clustered, serial)


@pytest.mark.skipif(importlib.util.find_spec("distributed") is None, reason="dask.distributed is not installed")
def test_dask_workers_warm_as_the_pool_starts_and_one_that_cannot_import_extraction_says_so(monkeypatch):
    from extraction import intervals

    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)
    with make_executor(ExtractionPoolConfig(executor="dask", workers=1)) as pool:
        # The compiled kernels were loaded at the start: the worker holds the search's machine code already.
        assert all(pool._client.run(lambda: len(intervals._search.signatures) > 0).values())
        # Its malloc tunes itself (Dask's own setting maps every array above 128 kB afresh: rigd/pool.py).
        assert set(pool._client.run(os.environ.get, "MALLOC_TRIM_THRESHOLD_").values()) == {None}
    # A worker environment without the package: the pool says so as it starts, not at the first tile.
    monkeypatch.setattr(pool_module, "_warm", functools.partial(importlib.import_module, "envmatte_not_installed"))
    with pytest.raises(UsageError, match=r"workers at a local cluster cannot import extraction .*install this package"):
        with make_executor(ExtractionPoolConfig(executor="dask", workers=1)):
            pass


def test_dask_without_dask_installed_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "dask.distributed", None)  # None in sys.modules: import fails
    with pytest.raises(UsageError, match=r"pip install 'envmatte\[dask\]'"):
        with make_executor(ExtractionPoolConfig(executor="dask")):
            pass


def test_settings_and_descriptions_come_from_the_profile_section():
    config = ExtractionPoolConfig(executor="process", workers=3, eps=0.05, coarse_cells=8, depth=2, regions=True)
    settings = extraction_settings(config)
    assert (settings.eps, settings.coarse_cells, settings.depth, settings.regions) == (0.05, 8, 2, True)
    assert extraction_settings(ExtractionPoolConfig(gaussian=True)).gaussian
    assert describe(config) == "extraction process of 3 worker threads"
    assert describe(ExtractionPoolConfig(executor="dask", address="tcp://10.0.0.5:8786")) == "dask at tcp://10.0.0.5:8786"


def test_the_process_executor_runs_its_workers_as_threads_of_one_other_process():
    # One process: what the tiles of a face share (the interval tables) is held once, not per worker.
    with make_executor(ExtractionPoolConfig(executor="process", workers=2)) as pool:
        pids = {f.result() for f in [pool.submit(os.getpid) for _ in range(4)]}
        assert len(pids) == 1 and os.getpid() not in pids
        start = time.monotonic()
        naps = [pool.submit(time.sleep, 1.0) for _ in range(2)]
        concurrent.futures.wait(naps)
        assert time.monotonic() - start < 1.9  # both at once, not one after the other
        with pytest.raises(ValueError, match="invalid literal"):  # a task's own error, as raised there
            pool.submit(int, "x").result()


def test_a_dead_extraction_process_fails_its_tasks_instead_of_hanging():
    with make_executor(ExtractionPoolConfig(executor="process", workers=2)) as pool:
        with pytest.raises((EOFError, ConnectionError)):
            pool.submit(os._exit, 1).result(timeout=30)
        with pytest.raises((EOFError, ConnectionError)):
            pool.submit(os.getpid).result(timeout=30)


def test_the_pool_reports_its_extraction_process_peak_memory():
    with make_executor(ExtractionPoolConfig(executor="thread", workers=2)) as pool:
        assert pool_peak_rss_mb(pool) is None  # the tiles' memory is this process's own: peak_rss_mb()
    with make_executor(ExtractionPoolConfig(executor="process", workers=2)) as pool:
        before = pool_peak_rss_mb(pool)
        assert len(pool.submit(os.urandom, 64 << 20).result()) == 64 << 20  # 64 MiB there (and a copy here)
        assert pool_peak_rss_mb(pool) >= before + 60
    assert pool_peak_rss_mb(None) is None and peak_rss_mb() > 0
