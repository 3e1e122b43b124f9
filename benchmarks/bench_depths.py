"""Session benchmark over several backdrop depths: wall time against the device-bound minimum, moves included.

Run from the repository root::

    python benchmarks/bench_depths.py            # 32 texels, depths 0, 60, 120 mm
    python benchmarks/bench_depths.py --quick    # shorter latencies, seconds

A whole session (``rigd.engine``) runs on the virtual devices with the
latencies of ``benchmarks/bench_session.py`` and a virtual stage under the
backdrop: the backdrop's passes at every depth (out with the rig empty, back
with the object), the sidedrops once. The device-bound minimum is that of
``bench_session.py`` for this plan (every show, settle, trigger, exposure
and download) plus every stage move at the stage's speed; the capture's
overhead against it should stay under 10 % (exits 1 if not). The pipelined
bound (each download hidden behind the next frame, moves included) is the
least any engine can spend: every frame of a depth is stored before the
stage moves, so each move costs one download more than that.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_session import bounds, make_profile, run_once  # noqa: E402
from rigd.engine import full_plan  # noqa: E402
from rigd.plan import Move  # noqa: E402
from rigd.profile import RigProfile  # noqa: E402


def with_stage(profile: RigProfile, depths: list[float], speed_mm_s: float) -> RigProfile:
    """``profile`` with the texture-aligned virtual camera (whose backdrop the stage moves) and a virtual stage."""
    data = profile.model_dump()
    keep = ("scene", "resolution", "spp", "trigger_s", "exposure_s", "download_s")
    data["camera"]["settings"] = {k: data["camera"]["settings"][k] for k in keep if k in data["camera"]["settings"]}
    data["camera"]["settings"].update(gamma=2.2, noise=0.002)
    data["stage"] = {"driver": "virtual", "settings": {"speed_mm_s": speed_mm_s, "max_mm": max(depths)}, "depths_mm": depths}
    return RigProfile.model_validate(data)


def move_seconds(profile: RigProfile, speed_mm_s: float) -> float:
    """Time the stage spends travelling over the plan, from home (0 mm)."""
    at, total = 0.0, 0.0
    for command in full_plan(profile):
        if isinstance(command, Move):
            total += abs(command.position_mm - at) / speed_mm_s
            at = command.position_mm
    return total


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolution", type=int, default=32)
    parser.add_argument("--spp", type=int, default=4)
    parser.add_argument("--depths", type=float, nargs="+", default=[0.0, 60.0, 120.0])
    parser.add_argument("--speed", type=float, default=100.0, help="stage speed, mm/s")
    parser.add_argument("--quick", action="store_true", help="shorter latencies")
    args = parser.parse_args(argv)
    scale = 0.4 if args.quick else 1.0
    latency = {k: v * scale for k, v in
               {"show_s": 0.010, "settle_s": 0.050, "trigger_s": 0.005, "exposure_s": 0.033, "download_s": 0.060}.items()}
    with tempfile.TemporaryDirectory() as tmp:
        profile = with_stage(make_profile(args.resolution, args.spp, latency, Path(tmp) / "sessions"), args.depths, args.speed)
        serial, piped, frames = bounds(profile, latency)
        moves = move_seconds(profile, args.speed)
        minimum, least = serial + moves, piped + moves
        print(f"virtual rig: {profile.camera.settings['scene']}, {args.resolution} texels, {len(profile.monitors)} faces, "
              f"depths {', '.join(f'{d:g}' for d in args.depths)} mm, {frames} frames")
        print(f"device-bound minimum: {minimum:.2f} s ({serial:.2f} s of frames, {moves:.2f} s of stage moves); "
              f"pipelined bound (downloads hidden): {least:.2f} s")
        r = run_once(profile, True)
    overhead = 100.0 * (r["capture"] / minimum - 1.0)
    print(f"capture {r['capture']:.2f} s: {overhead:+.1f}% against the minimum (the floor: under 10%), "
          f"{100.0 * (r['capture'] / least - 1.0):+.1f}% against the pipelined bound; "
          f"preparing {r['preparing']:.2f} s, after the last frame (extraction of every depth) {r['after_last_frame']:.2f} s")
    return int(overhead >= 10.0)


if __name__ == "__main__":
    sys.exit(main())
