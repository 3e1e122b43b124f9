"""Control-socket benchmark: ``status`` round trips with and without a crowd of idle clients.

Run from the repository root::

    python benchmarks/bench_control.py                # 1000 idle clients, 200 status requests
    python benchmarks/bench_control.py --idle 5000

A :class:`rigd.ipc.ControlServer` (the daemon's one-thread selectors loop,
default cap of 64 clients) serves a ``status`` handler in this process.
First ``--requests`` status requests go through :func:`rigd.ipc.request`
(connect, the listener's uid checked, one line each way) with no other
client; then ``--idle`` sockets connect and stay silent (the server keeps
64, the silent ones making room for newcomers) and the same requests are
timed again. Printed: median, 99th percentile and worst round trip of each,
and how many descriptors this process held for the idle clients.
"""

from __future__ import annotations

import argparse
import resource
import socket
import statistics
import tempfile
import time
from pathlib import Path

from rigd.ipc import ControlServer, request


def _round_trips(path: Path, n: int) -> list[float]:
    times = []
    for _ in range(n):
        start = time.perf_counter()
        request(path, "status")
        times.append(time.perf_counter() - start)
    return times


def _line(label: str, times: list[float]) -> str:
    ms = sorted(t * 1e3 for t in times)
    p99 = ms[min(len(ms) - 1, int(0.99 * len(ms)))]
    return f"{label:22s} median {statistics.median(ms):6.2f} ms   p99 {p99:6.2f} ms   worst {ms[-1]:6.2f} ms"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--idle", type=int, default=1000, help="idle clients (default 1000)")
    parser.add_argument("--requests", type=int, default=200, help="status requests timed (default 200)")
    args = parser.parse_args()
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))  # the idle clients are this process's descriptors
    with tempfile.TemporaryDirectory(prefix="rigd-bench-") as folder:
        path = Path(folder) / "rigd.sock"
        server = ControlServer(path, {"status": lambda: {"state": "idle"}})
        server.serve_in_thread()
        idle: list[socket.socket] = []
        try:
            print(_line("no other client", _round_trips(path, args.requests)))
            for _ in range(args.idle):
                sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                idle.append(sock)
                sock.connect(str(path))
            print(_line(f"{args.idle} idle clients", _round_trips(path, args.requests)))
            print(f"server holds {len(server._clients)} connections (cap {server.max_clients}); "
                  f"this process {len(idle)} idle sockets")
        finally:
            for sock in idle:
                sock.close()
            server.shutdown()
            server.server_close()


if __name__ == "__main__":
    main()
