"""Capture-session benchmark: wall time of a virtual session against its device-bound minimum.

Run from the repository root::

    python benchmarks/bench_session.py             # 64 texels, realistic latencies scaled down
    python benchmarks/bench_session.py --quick     # 32 texels, shorter latencies, seconds

A whole session (``rigd.engine``) runs on the virtual devices
(``drivers/virtual/devices.py``) with the latencies below, twice: pipelined
(the engine's default: frame k downloads and is stored while frame k + 1
is shown and settled) and not pipelined (each frame stored before the next
Show). Reported:

* **device-bound minimum**: the sum of every latency the virtual devices are
  configured with, frame by frame (show, settle, trigger, exposure,
  download, and the display blanks between faces): what a rig that does one
  thing at a time must spend;
* **pipelined bound**: the same with each download hidden behind the next
  frame's show, settle and exposure, ``max(show + settle + trigger +
  exposure, download)`` a frame: the least any engine can spend;
* **capture wall time**: from the first prompt to the last frame stored
  (the virtual operator answers at once), and the overhead of each against
  both bounds. The floor: the pipelined engine's capture within 10 % of the
  device-bound minimum. Exits 1 if it is missed.

The rig is traced before the clock starts; extraction runs in a process
pool as the profile says, and "after last frame" is the time from the last
stored frame to ``done`` (per-face extraction keeps it short).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rigd.engine import Engine, full_plan  # noqa: E402
from rigd.plan import Capture, Show  # noqa: E402
from rigd.profile import RigProfile  # noqa: E402
from rigd.states import State  # noqa: E402


def make_profile(resolution: int, spp: int, latency: dict[str, float], root: Path) -> RigProfile:
    data = yaml.safe_load((ROOT / "configs" / "virtual.yaml").read_text())
    data["monitors"] = [
        {**m, "resolution": [resolution, resolution], "settings": {"show_s": latency["show_s"]}} for m in data["monitors"]
    ]
    data["camera"]["settings"].update(
        resolution=resolution,
        spp=spp,
        trigger_s=latency["trigger_s"],
        exposure_s=latency["exposure_s"],
        download_s=latency["download_s"],
    )
    data["patterns"] = {"resolution": resolution}
    data["timing"]["settle_s"] = latency["settle_s"]
    data["storage"] = {"root": str(root), "reuse_reference": False}
    return RigProfile.model_validate(data)


def bounds(profile: RigProfile, latency: dict[str, float]) -> tuple[float, float, int]:
    """(device-bound minimum, pipelined bound, frames) of a whole session on ``profile``."""
    plan = full_plan(profile)
    frames = sum(isinstance(c, Capture) for c in plan)
    shows = sum(isinstance(c, Show) for c in plan)
    faces = len(profile.monitors)
    blanks = 2 * (faces - 1)  # the other faces darkened at the start, then one blank per change of face
    front = latency["show_s"] + latency["settle_s"] + latency["trigger_s"] + latency["exposure_s"]
    serial = shows * front + frames * latency["download_s"] + blanks * latency["show_s"]
    piped = frames * max(front, latency["download_s"]) + blanks * latency["show_s"] + latency["download_s"]
    return serial, piped, frames


def run_once(profile: RigProfile, pipeline: bool) -> dict[str, float]:
    engine = Engine(profile, pipeline=pipeline)
    times: dict[State, float] = {}
    engine.machine.add_hook(lambda t: times.setdefault(t.new, time.monotonic()))
    start = time.monotonic()
    result = engine.run()
    end = time.monotonic()
    if result.state is not State.DONE:
        raise SystemExit(f"the session ended {result.state}: {result.error}")
    capture = times[State.REGISTERING] - times[State.REFERENCE]
    return {
        "capture": capture,
        "preparing": times[State.REFERENCE] - start,
        "after_last_frame": end - times[State.REGISTERING],
        "total": end - start,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolution", type=int, default=64)
    parser.add_argument("--spp", type=int, default=4)
    parser.add_argument("--quick", action="store_true", help="32 texels and shorter latencies")
    parser.add_argument("--repeat", type=int, default=1, help="runs of each mode; the median is reported")
    args = parser.parse_args(argv)
    resolution = 32 if args.quick else args.resolution
    scale = 0.4 if args.quick else 1.0
    # A monitor's frame or two to show, a settle, a short exposure and a USB download, scaled down.
    latency = {k: v * scale for k, v in
               {"show_s": 0.010, "settle_s": 0.050, "trigger_s": 0.005, "exposure_s": 0.033, "download_s": 0.060}.items()}

    with tempfile.TemporaryDirectory() as tmp:
        profile = make_profile(resolution, args.spp, latency, Path(tmp) / "sessions")
        serial, piped, frames = bounds(profile, latency)
        print(f"virtual rig: {profile.camera.settings['scene']}, {resolution} texels, {len(profile.monitors)} faces, "
              f"{frames} frames; extraction: {profile.extraction.executor} x {profile.extraction.workers}")
        print("latencies per frame: " + ", ".join(f"{k[:-2]} {v * 1e3:.0f} ms" for k, v in latency.items()))
        print(f"device-bound minimum (sum of latencies):    {serial:7.2f} s")
        print(f"pipelined bound (downloads hidden):         {piped:7.2f} s\n")
        print(f"{'mode':14s} {'capture':>9s} {'vs minimum':>11s} {'vs pipelined':>13s} "
              f"{'preparing':>10s} {'after last frame':>17s} {'total':>8s}")
        rows = {}
        for pipeline in (True, False):
            runs = sorted((run_once(profile, pipeline) for _ in range(args.repeat)), key=lambda r: r["capture"])
            r = runs[len(runs) // 2]
            rows[pipeline] = r
            over_min = 100.0 * (r["capture"] - serial) / serial
            over_piped = 100.0 * (r["capture"] - piped) / piped
            name = "pipelined" if pipeline else "not pipelined"
            print(f"{name:14s} {r['capture']:8.2f}s {over_min:+10.1f}% {over_piped:+12.1f}% "
                  f"{r['preparing']:9.2f}s {r['after_last_frame']:16.2f}s {r['total']:7.2f}s")
    overhead = 100.0 * (rows[True]["capture"] - serial) / serial
    ok = overhead < 10.0
    print(f"\npipelined capture overhead against the device-bound minimum: {overhead:+.1f}% "
          f"({'within' if ok else 'MISSES'} the 10% floor)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
