"""The extraction worker pool, built from a profile's ``extraction`` section.

:func:`extraction.extract.extract_matte` and :func:`~extraction.extract.solve_face`
map tiles over any ``concurrent.futures.Executor``; this module only
chooses one:

========== ====================================================================
executor   what runs the tiles
========== ====================================================================
serial     the calling thread (None: no executor)
thread     a ThreadPoolExecutor of ``workers`` threads (numba releases the GIL)
process    ``workers`` threads of one extraction process (the default)
dask       a ``dask.distributed.Client(address)``'s workers, or a LocalCluster
           of ``workers`` processes when no address is given; an optional
           extra: ``pip install 'envmatte[dask]'``
========== ====================================================================

With a session's frames stored as ``.npy`` a tile's task carries where to
read (paths and pixel indices, :class:`extraction.windows.WindowTask`), and
each worker reads its tile's pixels from the session's storage itself, so
a cluster's workers must see the sessions at the same path
(``docs/install.md``). A worker lost mid-run costs only its tiles: the
scheduler runs them again elsewhere, and the matte is the same. As the
pool starts, each worker imports extraction and loads its compiled kernels
(:func:`_warm`), so the session's first tiles do not wait for that.

``process`` keeps extraction's CPU work off the rig's interpreter, as a
pool of processes would, but its workers are threads of one process, as
``thread``'s are: what every tile of a face shares, the interval tables
(:func:`extraction.intervals.face_table`, about 800 MB at 4096 texels), is
built and held once, not once per worker process, beside one interpreter,
not ``workers``. A camera-sized face extracts at the thread pool's speed,
within its memory plus one interpreter (``docs/performance.md``).

The extraction process dies with the process that started it, even after a
``kill -9`` of it: a thread in it waits on that process (a pidfd on Linux,
else a poll), started before anything heavy is imported (this module
imports only the standard library and the project's error and settings
modules, so the wait begins within a fraction of a second).
``PR_SET_PDEATHSIG`` would not do: its parent is the forkserver, and the
forkserver waits for its children, which hold its "alive" pipe open. Once
it is gone the forkserver and the resource tracker see their pipes close
and exit too.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import importlib
import multiprocessing
import multiprocessing.managers
import os
import resource
import select
import threading
import time
from typing import TYPE_CHECKING, Iterator

from envmatte.errors import UsageError
from extraction.settings import ExtractionSettings

if TYPE_CHECKING:  # not imported at run time: the extraction process imports this module first (module notes)
    from rigd.profile import ExtractionPoolConfig


def _process_context():
    # Not "fork": the capture engine runs threads (storage, extraction) when
    # the pool starts its workers, and a forked child inherits their locks
    # in whatever state they were. forkserver forks from a clean server.
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")


def _die_with_owner(owner: int) -> None:
    """Pool initializer: end this worker when process ``owner`` (the pool's creator) ends, however it ends."""
    threading.Thread(target=_watch_owner, args=(owner,), name="owner-watch", daemon=True).start()


def _watch_owner(owner: int) -> None:
    try:
        pidfd = os.pidfd_open(owner)
    except (AttributeError, OSError):  # not Linux 5.3+: poll
        pidfd = None
    if pidfd is not None:
        select.select([pidfd], [], [])  # readable when the process has ended
    else:
        while _alive(owner):
            time.sleep(0.25)
    os._exit(1)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, under another user
        pass
    return True


def _dask():
    try:
        return importlib.import_module("dask.distributed")
    except ImportError as exc:
        raise UsageError(
            "the profile's extraction.executor is 'dask', but dask.distributed is not installed; "
            "install it with `pip install 'envmatte[dask]'` or choose executor: process"
        ) from exc


#: A local cluster's settings, for a rig PC whose CPU is the tiles'. Its periodic work made rarer: each
#: worker's sampling profiler (every 10 ms) off; each process's event-loop tick (20 ms), resource
#: readings (500 ms), the nannies' memory checks (100 ms) and the cluster's repr (500 ms) rarer
#: (measured on an idle cluster of one worker: 0.09 CPU s a second in all, 0.014 with these). And the
#: workers' malloc left to tune itself: Dask's MALLOC_TRIM_THRESHOLD_ (for its memory limits) also
#: fixes glibc's mmap threshold at 128 kB, so every array a tile makes above that is mapped afresh
#: and faulted in page by page (0.15 system CPU s a 2048² tile, a third of its user time).
_QUIET_CLUSTER = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.deploy.cluster-repr-interval": "10s",
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,  # None: not set
}


@contextlib.contextmanager
def make_executor(config: ExtractionPoolConfig) -> Iterator[concurrent.futures.Executor | None]:
    """The executor ``config`` asks for, shut down when the block ends.

    Parameters
    ----------
    config : ExtractionPoolConfig
        ``executor``, ``workers`` and, for dask, ``address``.

    Yields
    ------
    concurrent.futures.Executor or None
        None for ``serial``.

    Raises
    ------
    UsageError
        For ``dask`` when dask.distributed is not installed, or a scheduler
        that cannot be reached.
    """
    kind = config.executor
    if kind == "serial":
        yield None
    elif kind == "thread":
        with concurrent.futures.ThreadPoolExecutor(config.workers, thread_name_prefix="extract") as pool:
            yield pool
    elif kind == "process":
        with _ProcessThreads(config.workers) as pool:
            yield pool
    elif kind == "dask":
        distributed = _dask()
        with contextlib.ExitStack() as stack:
            try:
                if config.address is None:
                    # ":0": the scheduler's HTTP server takes a free port; with None it still
                    # tries 8787 and fails to start where another cluster holds it.
                    with importlib.import_module("dask").config.set(_QUIET_CLUSTER):
                        cluster = stack.enter_context(
                            distributed.LocalCluster(
                                n_workers=config.workers, threads_per_worker=1, dashboard_address=":0", processes=True
                            )
                        )
                    client = stack.enter_context(distributed.Client(cluster))
                else:
                    client = stack.enter_context(distributed.Client(config.address, timeout="10s"))
            except OSError as exc:  # TimeoutError included: no scheduler there
                where = config.address or "a local cluster"
                raise UsageError(f"cannot reach the dask scheduler at {where}: {exc}") from exc
            try:
                client.run(_warm, extraction_settings(config))
            except ImportError as exc:  # raised on a worker, as it was raised there
                where = config.address or "a local cluster"
                raise UsageError(
                    f"the dask workers at {where} cannot import extraction ({exc}); install this package and its "
                    "dask extra in the workers' environment (docs/install.md, section 6)"
                ) from exc
            yield _ClusterExecutor(client)
    else:  # the profile's Literal makes this unreachable; kept for hand-made configs
        raise UsageError(f"unknown extraction executor {kind!r}; use serial, thread, process or dask")


def _warm(settings: ExtractionSettings) -> None:
    """On each worker as the pool starts: extraction imported and its compiled kernels loaded.

    A tiny synthetic face extracted in memory loads the numba kernels a tile
    calls from numba's cache (about a second a process, with the imports),
    as the session starts (the engine starts its pool before the first
    photograph), not in its first tile while the face waits.
    Its photographs are clipped to the sensor's range, as a camera's are, so
    that the kernels of the clip's read-only profiles are loaded too; the
    profile's ``settings``, so those of its options (Gaussian footprints,
    two regions) too.
    """
    import numpy as np

    from extraction.extract import extract_matte
    from extraction.patterns import PatternSequence
    from extraction.synthetic import box_photos

    n = 16
    y, x = np.mgrid[:n, :n]
    inside = (x - n / 2) ** 2 + (y - n / 2) ** 2 <= 20
    box = np.where(inside[..., None], [0.25, 0.5, 0.25, 0.75], 0.0)
    seq = PatternSequence(n)
    photos = box_photos(seq, 0.1 * box[..., :3], inside * 1.0, 0.5 * box[None, ..., :3], box[None], noise=0.002,
                        rng=np.random.default_rng(0))  # fmt: skip
    for face in photos:
        for images in (face.objects, face.references or {}):
            images.update({name: np.clip(image, 0.0, 1.0) for name, image in images.items()})
    extract_matte(seq, photos, settings)


class _Tiles:
    """What the extraction process serves: a call of a tile's (or a band's) function, and its peak memory."""

    def run(self, fn, args, kwargs):
        return fn(*args, **kwargs)

    def peak_rss_mb(self) -> float:
        return peak_rss_mb()


class _TileServer(multiprocessing.managers.BaseManager):
    pass


_TileServer.register("Tiles", _Tiles)


class _ProcessThreads(concurrent.futures.Executor):
    """``workers`` threads of one extraction process (module notes).

    The process is a :class:`multiprocessing.managers.BaseManager`'s
    server, which serves each client thread's connection on a thread of
    its own: this side's ``workers`` threads each wait on one call there,
    so ``workers`` tiles are solved at once. A task's arguments and result
    are pickled as a process pool's are. If the process dies, the calls
    under way and every later one raise (a ``ConnectionError`` or
    ``EOFError``), as a broken process pool's do.
    """

    def __init__(self, workers: int) -> None:
        self._server = _TileServer(ctx=_process_context())
        self._server.start(_die_with_owner, (os.getpid(),))
        self._tiles = self._server.Tiles()
        self._threads = concurrent.futures.ThreadPoolExecutor(workers, thread_name_prefix="extract")

    def submit(self, fn, /, *args, **kwargs):
        return self._threads.submit(self._tiles.run, fn, args, kwargs)

    def peak_rss_mb(self) -> float:
        """The extraction process's peak resident memory so far, MiB."""
        return self._tiles.peak_rss_mb()

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        self._threads.shutdown(wait=wait, cancel_futures=cancel_futures)
        self._server.shutdown()


def peak_rss_mb() -> float:
    """This process's peak resident memory so far, MiB."""
    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)


def pool_peak_rss_mb(pool: concurrent.futures.Executor | None) -> float | None:
    """The peak resident memory of ``pool``'s extraction process so far, MiB (``executor: process``).

    None where the tiles run in this process (``thread``, ``serial``: in
    :func:`peak_rss_mb`) or on a cluster's workers (Dask reports those).
    """
    return pool.peak_rss_mb() if isinstance(pool, _ProcessThreads) else None


def _held(value):
    """The task that hands a shared argument to the tasks that need it (see :class:`_ClusterExecutor`)."""
    return value


class _ClusterExecutor(concurrent.futures.Executor):
    """A dask client's executor that sends each face's :class:`~extraction.tiles.FaceSetup` to the cluster once.

    Every tile of a face shares its setup (the texture profiles' prefix
    sums, megabytes at camera sizes); sent with every tile it would cross
    the network once per tile. Instead it becomes a task of its own, whose
    result the workers share (and fetch from each other); if every worker
    holding it is lost, the scheduler runs that task again.
    """

    def __init__(self, client) -> None:
        self._client = client
        self._executor = client.get_executor(pure=False)
        self._shared: dict[int, tuple[object, object]] = {}  # id -> (the FaceSetup, kept alive; its future)
        self._lock = threading.Lock()

    def submit(self, fn, /, *args, **kwargs):
        return self._executor.submit(fn, *(self._share(a) for a in args), **kwargs)

    def _share(self, arg):
        from extraction.tiles import FaceSetup  # numba's compiler: not in the extraction process's first import

        if not isinstance(arg, FaceSetup):
            return arg
        with self._lock:
            if id(arg) not in self._shared:
                self._shared[id(arg)] = (arg, self._client.submit(_held, arg, pure=False))
            return self._shared[id(arg)][1]

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        self._executor.shutdown(wait=wait)


def extraction_settings(config: ExtractionPoolConfig) -> ExtractionSettings:
    """The extraction thresholds of a profile's ``extraction`` section."""
    return ExtractionSettings(
        eps=config.eps, coarse_cells=config.coarse_cells, depth=config.depth, tile_pixels=config.tile_pixels,
        gaussian=config.gaussian, regions=config.regions,
    )


def describe(config: ExtractionPoolConfig) -> str:
    """A few words for logs and dry runs: ``extraction process of 2 worker threads``."""
    if config.executor == "serial":
        return "serial (in the engine's own thread)"
    if config.executor == "process":
        return f"extraction process of {config.workers} worker threads"
    if config.executor == "dask":
        return f"dask at {config.address}" if config.address else f"dask local cluster of {config.workers} workers"
    return f"{config.executor} pool of {config.workers} workers"


__all__ = ["make_executor", "extraction_settings", "describe", "peak_rss_mb", "pool_peak_rss_mb"]
