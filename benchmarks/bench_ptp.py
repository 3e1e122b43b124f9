"""PTP stack benchmark: captures per second and GetObject throughput against the emulated camera.

Run from the repository root::

    python benchmarks/bench_ptp.py            # N = 20 captures a run, 5 runs, a 24-megapixel JPEG
    python benchmarks/bench_ptp.py --quick    # a tiny run (seconds): 3 captures, 2 runs, small objects

Everything below the camera driver is real code: :class:`drivers.ptp.PTPCamera`
(its owner thread, events, capture completion, downloads, deletes), the
session and transport layers, and pyusb itself; only the wire is emulated
(:class:`drivers.ptp.emulator.EmulatedBackend`), with zero latency
(``capture_delay_s = event_gap_s = 0``). The emulator's photograph of the
virtual rig is replaced by one pre-encoded image, so the ray tracer and the
encoder are not timed: each capture stores the same bytes as a new object.

Reported, each the median of ``--runs`` runs:

* **open + configure**: open (GetDeviceInfo, OpenSession, GetStorageIDs)
  and set ISO, shutter and aperture (each set, then read back);
* **captures per second**: ``N`` times trigger (InitiateCapture, wait for
  ObjectAdded and CaptureComplete, GetObjectInfo) and download: for the
  16-bit PNG, ``download`` (GetObject into a temporary file, decoded to an
  array, DeleteObject); for the 24-megapixel JPEG both ``download_to`` (the
  bytes into a file, what a session stores) and ``download`` (decoded too);
* **GetObject throughput**: a ~12 MB object (the size of a 24-megapixel
  JPEG) streamed to a file with ``download_to`` (ObjectInfo, then GetObject),
  10 times a run, in MB/s (10^6 bytes).

The emulator runs in the same process and on the same cores as the driver,
so its share of the work (splitting data into 512-byte packets and copying
them into pyusb's buffers) is in every figure: a real camera's USB 2.0 link
(~35-40 MB/s in practice) is the bound on a rig, not these figures.
"""

from __future__ import annotations

import argparse
import logging
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from drivers.ptp import PTPCamera  # noqa: E402
from drivers.ptp.codes import Format  # noqa: E402
from drivers.ptp.emulator import EmulatedBackend, EmulatedCamera  # noqa: E402

#: The exposure a session applies at open (configs/lab-3monitor.yaml).
EXPOSURE = {"iso": 100, "shutter": "1/30", "aperture": 8.0}
TIMEOUT_S = 30.0


def png16(size: int) -> bytes:
    """A 16-bit RGB PNG of ``size`` x ``size`` with smooth content and sensor-like noise."""
    rng = np.random.default_rng(1)
    ramp = np.linspace(2000, 60000, size, dtype=np.float64)
    image = ramp[None, :, None] * np.ones((size, 1, 3)) + rng.normal(0, 300, (size, size, 3))
    ok, buf = cv2.imencode(".png", np.clip(image, 0, 65535).astype(np.uint16))
    assert ok
    return buf.tobytes()


def jpeg(width: int, height: int) -> bytes:
    """A real baseline JPEG of ``width`` x ``height`` pixels, about 0.5 byte a pixel (a 24 MP camera's ~12 MB)."""
    rng = np.random.default_rng(2)
    # A noise tile repeated: JPEG codes 8x8 blocks independently, so the size is that of a noisy photograph.
    tile = rng.integers(-28, 29, (400, 600, 3), dtype=np.int16)
    noise = np.tile(tile, (-(-height // 400), -(-width // 600), 1))[:height, :width]
    ramp = np.linspace(30, 220, width, dtype=np.float32)[None, :, None]
    image = np.clip(ramp + noise, 0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 92])
    assert ok
    return buf.tobytes()


def emulated_camera(blob: bytes, image_format: str, shape: tuple[int, int]) -> tuple[PTPCamera, EmulatedCamera]:
    """A driver on an emulated camera whose every capture stores ``blob`` at once."""
    emulator = EmulatedCamera(image_format=image_format, capture_delay_s=0.0, event_gap_s=0.0)
    placeholder = np.empty((*shape, 0), np.uint16)  # only its shape is used (ObjectInfo's width and height)
    emulator.render = lambda: (blob, placeholder)  # no ray tracing, no encoding in the timed loop
    camera = PTPCamera("bench", {"timeout_s": 10.0, "capture_timeout_s": TIMEOUT_S}, backend=EmulatedBackend(emulator))
    return camera, emulator


def capture_run(blob: bytes, image_format: str, shape: tuple[int, int], n: int, decode: bool) -> tuple[float, float]:
    """One run: open + configure, then ``n`` captures; ``(open_configure_s, captures_per_s)``."""
    camera, _ = emulated_camera(blob, image_format, shape)
    with tempfile.TemporaryDirectory(prefix="bench-ptp-") as tmp:
        start = time.perf_counter()
        camera.open()
        try:
            camera.configure(EXPOSURE)
            opened = time.perf_counter()
            for i in range(n):
                exposure = camera.trigger(timeout=TIMEOUT_S)
                if decode:
                    image = camera.download(exposure, timeout=TIMEOUT_S)
                    assert image.shape[:2] == shape, image.shape
                else:
                    with open(Path(tmp) / f"frame-{i}", "wb") as f:
                        got = camera.download_to(exposure, f, timeout=TIMEOUT_S)
                    assert got == len(blob)
                    camera.delete(exposure)  # as download() does: the card must not fill
            done = time.perf_counter()
        finally:
            camera.close()
    return opened - start, n / (done - opened)


def getobject_run(blob: bytes, repeats: int) -> float:
    """``repeats`` GetObjects of ``blob`` (already on the card), each streamed to a new file; bytes per second.

    Several transfers a run, since one 12 MB transfer takes milliseconds and a
    single one would mostly time the scheduler on a shared machine.
    """
    emulator = EmulatedCamera(capture_delay_s=0.0, event_gap_s=0.0)
    handle = emulator.add_object(blob, filename="IMG_0001.JPG", fmt=Format.EXIF_JPEG)
    camera = PTPCamera("bench", {"timeout_s": 10.0}, backend=EmulatedBackend(emulator))
    with tempfile.TemporaryDirectory(prefix="bench-ptp-") as tmp, camera:
        start = time.perf_counter()
        for i in range(repeats):
            with open(Path(tmp) / f"IMG_{i:04d}.JPG", "wb") as f:
                got = camera.download_to(handle, f, timeout=TIMEOUT_S)
            assert got == len(blob)
        elapsed = time.perf_counter() - start
    return repeats * len(blob) / elapsed


def median_of(runs: int, fn: Callable[[], float | tuple[float, ...]]):
    results = [fn() for _ in range(runs)]
    if isinstance(results[0], tuple):
        return tuple(statistics.median(column) for column in zip(*results))
    return statistics.median(results)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="a tiny run: 3 captures, 2 runs, small objects")
    parser.add_argument("-n", "--captures", type=int, help="captures per run (default 20; quick 3)")
    parser.add_argument("--runs", type=int, help="runs per figure, the median is reported (default 5; quick 2)")
    args = parser.parse_args(argv)
    n = args.captures or (3 if args.quick else 20)
    runs = args.runs or (2 if args.quick else 5)
    png_side = 64 if args.quick else 512
    jpeg_wh = (600, 400) if args.quick else (6000, 4000)
    logging.getLogger("drivers.ptp").setLevel(logging.WARNING)

    png = png16(png_side)
    big = jpeg(*jpeg_wh)
    jpeg_label = f"{jpeg_wh[0] * jpeg_wh[1] / 1e6:g} MP JPEG ({len(big) / 1e6:.1f} MB)"
    png_label = f"{png_side}x{png_side} PNG16 ({len(png) / 1e6:.2f} MB)"
    shape = (jpeg_wh[1], jpeg_wh[0])
    print(f"PTP stack on the emulated camera, zero latency; {n} captures a run, median of {runs} runs\n")
    rows = [
        (png_label, "download (decoded)", lambda: capture_run(png, "png16", (png_side, png_side), n, decode=True)),
        (jpeg_label, "download_to (bytes to file)", lambda: capture_run(big, "jpeg", shape, n, decode=False)),
        (jpeg_label, "download (decoded)", lambda: capture_run(big, "jpeg", shape, n, decode=True)),
    ]
    print(f"{'object':28s} {'per capture: trigger +':30s} {'open+configure':>15s} {'captures/s':>11s}")
    for label, how, run in rows:
        open_s, fps = median_of(runs, run)
        print(f"{label:28s} {how:30s} {open_s * 1000:12.1f} ms {fps:11.1f}")
    repeats = 2 if args.quick else 10
    rate = median_of(runs, lambda: getobject_run(big, repeats))
    print(f"\nGetObject of a {jpeg_label} streamed to a file ({repeats} a run, to {tempfile.gettempdir()}): "
          f"{rate / 1e6:.1f} MB/s ({len(big) / rate * 1000:.1f} ms per object)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
