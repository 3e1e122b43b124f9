"""Core benchmarks: extraction speed, compositing frame rate, accuracy against extraction time.

Run from the repository root::

    python benchmarks/bench_core.py                    # sections 1-2 at 512 x 512, sweep at 128
    python benchmarks/bench_core.py --resolution 512   # the sweep at 512 too (slower)
    python benchmarks/bench_core.py --quick            # a 64-pixel smoke check, seconds

1. **Extraction** of one 512 x 512 backdrop face (9 Gray-code levels per
   axis), on the glass sphere of the virtual rig (where about a quarter of
   the pixels are covered) and on synthetic box-model photographs where
   every pixel is covered. Floor: under 20 s per face.
2. **Compositing** frame rate at 512 x 512 with 512 x 512 textures, one face
   and three faces, over the sphere's real matte and over a worst-case matte
   in which every pixel uses every face. Floor: 30 frames/s with three faces.
3. **Accuracy against extraction time** over the quality settings (stripe
   levels, coarse search cells, refinement depth): PSNR against the
   simulator's ground truth, for the smooth backgrounds and the
   high-frequency checker, with the alpha-only composite as a reference.
   Written as a chart, a CSV and a JSON file to the output directory.

Times are wall-clock medians on whatever machine runs this; extraction is
serial (as ``rigctl extract`` runs it) and compositing uses the compositor's
threads (``benchmarks/bench_composite.py`` times it under load).
Exits with status 1 if a floor is missed (floors are judged at 512 only).
"""

from __future__ import annotations

import argparse
import csv
import importlib.util
import json
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import NamedTuple, TypeVar

import numpy as np

from compositing.composite import Compositor
from drivers.virtual.backgrounds import SMOOTH
from drivers.virtual.camera import VirtualCamera
from drivers.virtual.rig import VirtualRig
from extraction.extract import FacePhotos, extract_matte
from extraction.matte import EnvironmentMatte
from extraction.patterns import PatternSequence, full_levels
from extraction.settings import ExtractionSettings
from extraction.synthetic import box_photos
from rigd.evaluate import score
from rigd.extract import alpha_baseline, face_photos
from rigd.simulate import simulate_session

T = TypeVar("T")

FACES = ("back", "left", "right")
#: Floors the system must meet at 512 x 512.
FLOOR_SECONDS_PER_FACE = 20.0
FLOOR_FPS_THREE_FACES = 30.0
FLOOR_RESOLUTION = 512
#: Rays per pixel: few for the timing scene (tracing is not what is timed),
#: the demo's 16 for the sweep so its PSNRs match ``rigctl demo``.
TIMING_SPP = 4
SWEEP_SPP = 16
#: Distinct textures per face cycled through while compositing: every frame
#: gets other arrays than the one before, so nothing could be reused.
TEXTURE_POOL = 8
WARMUP_FRAMES = 5
#: Refraction that shrinks (ball lens), blurs (rough plate) and magnifies the backdrop.
SWEEP_SCENES = ("glass-sphere", "rough-glass", "magnifier")
#: Beside this script, wherever it is run from (git-ignored).
DEFAULT_OUTPUT = Path(__file__).resolve().parent / "out"


@dataclass(frozen=True)
class Repeats:
    """How often to time a call: at least ``least`` runs, and more until ``budget_s`` seconds are spent.

    Short calls (a 128-pixel extraction takes about 0.1 s) vary by tens of
    per cent on a shared machine; spending a fixed budget gives them many
    runs to take the median of, while long ones still run ``least`` times.
    """

    least: int
    budget_s: float


ONCE = Repeats(1, 0.0)


@dataclass(frozen=True)
class Plan:
    """How big each section runs."""

    face_resolution: int  # sections 1 and 2
    sweep_resolution: int  # section 3
    scenes: tuple[str, ...]
    levels: tuple[int, ...]  # stripe levels swept at the default search
    searches: tuple[tuple[int, int | None], ...]  # (coarse_cells, depth) swept at full levels
    repeats: Repeats  # extraction timings are the median of these runs
    frames: int  # compositing frame rate is the median over this many frames

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "Plan":
        if args.quick:
            return cls(64, 64, SWEEP_SCENES, (3, full_levels(64)), ((4, None), (16, 1)), ONCE, 20)
        full = full_levels(args.resolution)
        return cls(
            face_resolution=FLOOR_RESOLUTION,
            sweep_resolution=args.resolution,
            scenes=SWEEP_SCENES,
            levels=tuple(range(min(3, full), full + 1)),
            searches=((4, None), (64, None), (16, 0), (16, 1), (16, 2)),
            repeats=Repeats(least=3, budget_s=1.0),
            frames=100,
        )


def median_time(fn: Callable[[], T], repeats: Repeats) -> tuple[T, float]:
    """``fn()``'s result and its median wall time in seconds over the runs ``repeats`` asks for."""
    times, result = [], None
    while len(times) < repeats.least or sum(times) < repeats.budget_s:
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    return result, statistics.median(times)


def stopwatch(fn: Callable[[], T]) -> tuple[T, float]:
    """``fn()``'s result and its wall time, one run."""
    return median_time(fn, ONCE)


def demo_camera() -> VirtualCamera:
    """The camera of ``rigctl demo`` (noise 0.002, gamma 2.2), so sessions match it."""
    return VirtualCamera(noise=0.002, gamma=2.2, seed=0)


def traced_rig(scene: str, resolution: int, spp: int) -> tuple[VirtualRig, float]:
    """A three-face rig of ``scene`` with both light transports traced, and the seconds it took."""
    rig = VirtualRig(scene, resolution=resolution, spp=spp, faces=FACES, camera=demo_camera())
    # Tracing is lazy; force both transports now so capture times exclude it.
    _, seconds = stopwatch(lambda: (rig.transport, rig.empty))
    return rig, seconds


class Captured(NamedTuple):
    """A session's photographs as extraction and scoring need them."""

    photos: list[FacePhotos]  # every face, linear, the backdrop first
    baseline: tuple[np.ndarray, np.ndarray]  # the traditional alpha matte (F, alpha), for scoring
    seconds: float  # capture, tracing excluded


def capture(rig: VirtualRig, sequence: PatternSequence) -> Captured:
    """Capture a session of ``rig`` through the disk and read it back.

    The frames go through the session store, as on the lab rig, so
    extraction sees exactly what ``rigctl extract`` would.
    """
    with tempfile.TemporaryDirectory(prefix="bench-session-") as root:
        session, seconds = stopwatch(lambda: simulate_session(rig, Path(root) / "session", sequence=sequence))
        return Captured(face_photos(session), alpha_baseline(session), seconds)


# --- synthetic mattes ----------------------------------------------------------------------------


def random_rectangles(rng: np.random.Generator, shape: tuple[int, ...], texels: int) -> np.ndarray:
    """Non-empty rectangles ``(l, r, t, b)`` at random places, of ``shape + (4,)``.

    Sides are log-uniform from one texel to a quarter of the texture, like
    the footprints of refracting glass; random places make compositing's
    table look-ups miss the cache as badly as a real matte can.
    """

    def side() -> tuple[np.ndarray, np.ndarray]:
        width = np.exp(rng.uniform(np.log(1 / texels), np.log(0.25), shape))
        start = rng.uniform(0.0, 1.0 - width)
        return start, start + width

    (l, r), (t, b) = side(), side()
    return np.stack([l, r, t, b], axis=-1).astype(np.float32)


def full_matte(resolution: int, faces: Sequence[str], alpha: float, seed: int = 1) -> EnvironmentMatte:
    """A matte in which every pixel is covered and sees every face through a random rectangle."""
    rng = np.random.default_rng(seed)
    h = w = resolution
    m = len(faces)
    return EnvironmentMatte(
        F=rng.uniform(0.0, 0.1, (h, w, 3)).astype(np.float32),
        alpha=np.full((h, w), alpha, np.float32),
        # Well above r_min, and small enough that photographs stay within [0, 1].
        R=rng.uniform(0.2, 0.8 / m, (m, h, w, 3)).astype(np.float32),
        A=random_rectangles(rng, (m, h, w), resolution),
        residual=np.zeros((m, h, w), np.float32),
        faces=tuple(faces),
    )


def synthetic_backdrop(sequence: PatternSequence) -> list[FacePhotos]:
    """Box-model photographs of one backdrop face in which every pixel is covered.

    ``alpha = 1`` everywhere, as coverage classification will decide for a
    fully covered image (it has no boundary), so the photographs agree with
    the model extraction fits.
    """
    matte = full_matte(sequence.resolution, ("back",), alpha=1.0)
    return box_photos(sequence, matte.F, matte.alpha, matte.R, matte.A, faces=matte.faces)


# --- section 1: extraction speed -----------------------------------------------------------------


@dataclass(frozen=True)
class ExtractionTiming:
    case: str
    seconds: float
    covered: int
    total: int
    trace_seconds: float | None = None  # the virtual rig's ray tracing, before capture
    capture_seconds: float | None = None

    @property
    def covered_fraction(self) -> float:
        return self.covered / self.total

    @property
    def covered_per_second(self) -> float:
        return self.covered / self.seconds

    @property
    def pixels_per_second(self) -> float:
        return self.total / self.seconds

    def to_dict(self) -> dict:
        return asdict(self) | {
            "covered_fraction": self.covered_fraction,
            "covered_per_second": self.covered_per_second,
            "pixels_per_second": self.pixels_per_second,
        }


def time_backdrop(
    case: str, sequence: PatternSequence, photos: Sequence[FacePhotos], repeats: Repeats, **provenance
) -> ExtractionTiming:
    """Median extraction time of the backdrop face alone (the sidedrops are left out)."""
    matte, seconds = median_time(lambda: extract_matte(sequence, photos[:1], ExtractionSettings()), repeats)
    pixels = matte.meta["pixels"]
    return ExtractionTiming(case, seconds, pixels["covered"], pixels["total"], **provenance)


def sphere_case(plan: Plan) -> tuple[ExtractionTiming, EnvironmentMatte, float]:
    """Section 1(a): the glass sphere; also its full three-face matte for section 2, and that matte's seconds."""
    n = plan.face_resolution
    sequence = PatternSequence(n)
    rig, traced = traced_rig("glass-sphere", n, TIMING_SPP)
    shots = capture(rig, sequence)
    timing = time_backdrop(
        f"glass-sphere ({TIMING_SPP} spp)", sequence, shots.photos, plan.repeats,
        trace_seconds=traced, capture_seconds=shots.seconds,
    )
    matte, seconds = stopwatch(lambda: extract_matte(sequence, shots.photos, ExtractionSettings()))
    return timing, matte, seconds


def full_coverage_case(plan: Plan) -> ExtractionTiming:
    """Section 1(b): synthetic photographs with every pixel covered."""
    sequence = PatternSequence(plan.face_resolution)
    return time_backdrop("every pixel covered", sequence, synthetic_backdrop(sequence), plan.repeats)


# --- section 2: compositing frame rate -----------------------------------------------------------


def texture_pool(rng: np.random.Generator, faces: Sequence[str], resolution: int) -> list[dict[str, np.ndarray]]:
    """:data:`TEXTURE_POOL` frames of distinct random textures, one per face."""
    return [
        {face: rng.random((resolution, resolution, 3), dtype=np.float32) for face in faces}
        for _ in range(TEXTURE_POOL)
    ]


def frame_rate(matte: EnvironmentMatte, faces: Sequence[str], resolution: int, frames: int) -> float:
    """Frames per second (median frame time) compositing ``matte`` over new textures of ``faces``.

    The compositor builds every face's summed-area table on each call, so
    each timed frame pays for the tables as well as the look-ups.
    """
    compositor = Compositor(matte, {face: (resolution, resolution) for face in faces})
    pool = texture_pool(np.random.default_rng(2), faces, resolution)
    for k in range(WARMUP_FRAMES):  # numba's compiled kernels load on first call
        compositor(pool[k % len(pool)])
    times = []
    for k in range(frames):
        _, seconds = stopwatch(lambda: compositor(pool[k % len(pool)]))
        times.append(seconds)
    return 1.0 / statistics.median(times)


def compositing_rates(mattes: dict[str, EnvironmentMatte], plan: Plan) -> dict[str, dict[str, float]]:
    """Frame rates per matte, with the backdrop alone and with all three faces."""
    n = plan.face_resolution
    face_sets = {"1 face": FACES[:1], "3 faces": FACES}
    return {
        name: {label: frame_rate(matte, faces, n, plan.frames) for label, faces in face_sets.items()}
        for name, matte in mattes.items()
    }


# --- section 3: accuracy against extraction time -------------------------------------------------


@dataclass(frozen=True)
class SweepRow:
    scene: str
    label: str
    kind: str  # "levels" (the session changes) or "search" (only extraction does)
    levels: int
    coarse_cells: int
    depth: int | None
    seconds: float  # all three faces
    smooth_db: float  # mean over the smooth backgrounds
    checker_db: float
    alpha_smooth_db: float  # the alpha-only composite, same photographs
    alpha_checker_db: float


def scored_row(
    rig: VirtualRig, sequence: PatternSequence, shots: Captured, settings: ExtractionSettings,
    kind: str, label: str, repeats: Repeats,
) -> SweepRow:
    """Extract with ``settings`` (median time) and score against the ground truth."""
    matte, seconds = median_time(lambda: extract_matte(sequence, shots.photos, settings), repeats)
    scores, _ = score(rig, matte, shots.baseline)

    def mean_db(names: Sequence[str], attribute: str) -> float:
        return float(np.mean([getattr(s, attribute) for s in scores if s.background in names]))

    return SweepRow(
        scene=rig.scene.name,
        label=label,
        kind=kind,
        levels=sequence.levels,
        coarse_cells=settings.coarse_cells,
        depth=settings.depth,
        seconds=seconds,
        smooth_db=mean_db(SMOOTH, "matte_db"),
        checker_db=mean_db(("checker",), "matte_db"),
        alpha_smooth_db=mean_db(SMOOTH, "alpha_db"),
        alpha_checker_db=mean_db(("checker",), "alpha_db"),
    )


def sweep_scene(scene: str, plan: Plan) -> list[SweepRow]:
    """Every setting of the plan on one scene; a session is captured per stripe level count."""
    n = plan.sweep_resolution
    rig, _ = traced_rig(scene, n, SWEEP_SPP)
    full = full_levels(n)
    default = ExtractionSettings()
    rows = []
    for levels in plan.levels:
        sequence = PatternSequence(n, levels=levels)
        shots = capture(rig, sequence)
        label = f"{levels} lv" + (" (default)" if levels == full else "")
        rows.append(scored_row(rig, sequence, shots, default, "levels", label, plan.repeats))
        if levels != full:
            continue
        for cells, depth in plan.searches:
            settings = ExtractionSettings(coarse_cells=cells, depth=depth)
            label = f"cells {cells}" if depth == default.depth else f"depth {depth}"
            rows.append(scored_row(rig, sequence, shots, settings, "search", label, plan.repeats))
    return rows


#: The chart's panels: the row field (``smooth`` -> ``smooth_db``, ``alpha_smooth_db``) and title.
METRICS = (("smooth", "smooth backgrounds (mean of sky, blobs, waves)"), ("checker", "high-frequency checker"))
#: Where a point's label may go, in points from the point, tried in order.
LABEL_OFFSETS = ((5, 4), (5, -11), (-5, 6), (-5, -12), (5, 12), (5, -19), (-5, 14), (-5, -20))
#: Half the side of a plotted marker, in display pixels, kept clear of labels.
MARKER_PX = 4


def accuracy_chart(rows: Sequence[SweepRow], path: Path, resolution: int) -> None:
    """PSNR against extraction time: a row of panels per scene, smooth backgrounds left, checker right.

    A panel per scene, not one panel for all: the scenes' settings cluster
    at PSNRs of their own, and their labels would collide.
    """
    # matplotlib only here: the benchmark's figures and --help need none (it is the bench extra)
    import matplotlib

    matplotlib.use("Agg")  # files only: no display on a lab server or CI
    import matplotlib.pyplot as plt

    scenes = list(dict.fromkeys(r.scene for r in rows))
    fig, axes = plt.subplots(len(scenes), 2, figsize=(12, 4.2 * len(scenes)), sharex=True, squeeze=False)
    for scene, panels in zip(scenes, axes):
        for ax, (field, title) in zip(panels, METRICS):
            draw_panel(ax, [r for r in rows if r.scene == scene], field)
            ax.set_title(f"{scene}: {title}", fontsize=10)
    for ax in axes[-1]:
        ax.set_xlabel("extraction time, three faces (s, log scale)")
    axes[0][0].legend(fontsize=8, loc="lower right")
    fig.suptitle(f"Environment-matte accuracy against extraction time, {resolution} x {resolution}")
    fig.tight_layout()
    # Labels last: placing them without overlaps needs the final layout.
    renderer = fig.canvas.get_renderer()
    for scene, panels in zip(scenes, axes):
        for ax, (field, _) in zip(panels, METRICS):
            place_labels(ax, [r for r in rows if r.scene == scene], field, renderer)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def draw_panel(ax, rows: Sequence[SweepRow], field: str) -> None:
    """One scene's settings as points, the stripe levels joined in order, and the alpha-only line."""
    from matplotlib.ticker import FormatStrFormatter

    series = (("levels", "o-", "stripe levels 3.., default search"), ("search", "s", "search settings, all levels"))
    for kind, style, name in series:
        pts = sorted((r for r in rows if r.kind == kind), key=lambda r: (r.levels, r.seconds))
        ax.plot([r.seconds for r in pts], [getattr(r, f"{field}_db") for r in pts], style, label=name)
    # The alpha-only composite uses only the two solids, the same in every session.
    alpha_db = float(np.mean([getattr(r, f"alpha_{field}_db") for r in rows]))
    ax.axhline(alpha_db, color="grey", linestyle="--", linewidth=1, label="alpha only (reference)")
    ax.set_xscale("log")
    ax.margins(x=0.08, y=0.08)  # room for the labels of the outermost points
    # Plain seconds (0.05, 0.1) rather than powers of ten; the span is often under a decade.
    ax.xaxis.set_major_formatter(FormatStrFormatter("%g"))
    ax.xaxis.set_minor_formatter(FormatStrFormatter("%g"))
    ax.tick_params(axis="x", which="minor", labelsize=7)
    ax.set_ylabel("PSNR over the object (dB)")
    ax.grid(True, which="both", alpha=0.3)


def place_labels(ax, rows: Sequence[SweepRow], field: str, renderer) -> None:
    """Label each point with its setting at the first offset that stays in the panel, clear of points and labels."""
    from matplotlib.transforms import Bbox

    frame = ax.get_window_extent(renderer)
    centres = ax.transData.transform([(r.seconds, getattr(r, f"{field}_db")) for r in rows])
    taken = [Bbox.from_extents(x - MARKER_PX, y - MARKER_PX, x + MARKER_PX, y + MARKER_PX) for x, y in centres]
    for r in sorted(rows, key=lambda r: r.seconds):
        for offset in LABEL_OFFSETS:
            text = ax.annotate(
                r.label, (r.seconds, getattr(r, f"{field}_db")),
                xytext=offset, textcoords="offset points", fontsize=7, ha="left" if offset[0] > 0 else "right",
            )
            box = text.get_window_extent(renderer)
            inside = frame.x0 <= box.x0 and box.x1 <= frame.x1 and frame.y0 <= box.y0 and box.y1 <= frame.y1
            if inside and not any(box.overlaps(other) for other in taken):
                break
            if offset != LABEL_OFFSETS[-1]:
                text.remove()  # the last offset stays even if crowded: a label is never dropped
        taken.append(box)


def write_csv(rows: Sequence[SweepRow], path: Path) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(asdict(rows[0])))
        writer.writeheader()
        writer.writerows(asdict(r) for r in rows)


# --- report --------------------------------------------------------------------------------------


def print_extraction(timings: Sequence[ExtractionTiming], sphere_matte_seconds: float, n: int) -> None:
    print(f"\n1. Extraction of one {n} x {n} backdrop face ({full_levels(n)} levels per axis), serial, median")
    print(f"   {'case':24s} {'covered':>8s} {'seconds':>8s} {'covered px/s':>13s} {'all px/s':>11s}")
    for t in timings:
        print(
            f"   {t.case:24s} {t.covered_fraction:7.1%} {t.seconds:8.2f} "
            f"{t.covered_per_second:13,.0f} {t.pixels_per_second:11,.0f}"
        )
    sphere = timings[0]
    print(
        f"   glass sphere: tracing {sphere.trace_seconds:.1f} s, capture {sphere.capture_seconds:.1f} s (3 faces); "
        f"all three faces extract in {sphere_matte_seconds:.2f} s"
    )


def print_compositing(rates: dict[str, dict[str, float]], n: int, frames: int) -> None:
    print(f"\n2. Compositing at {n} x {n}, {n} x {n} textures, new every frame (median of {frames} frames)")
    print(f"   {'matte':32s} {'1 face':>11s} {'3 faces':>11s}")
    for name, fps in rates.items():
        print(f"   {name:32s} {fps['1 face']:9.1f}/s {fps['3 faces']:9.1f}/s")


def print_sweep(rows: Sequence[SweepRow], n: int) -> None:
    print(
        f"\n3. Accuracy against extraction time, {n} x {n}, {SWEEP_SPP} spp; seconds: median extraction of all"
        " three faces; PSNR over the object (dB)"
    )
    print(
        f"   {'scene':13s} {'setting':16s} {'levels':>6s} {'cells':>5s} {'depth':>5s} {'seconds':>8s} "
        f"{'smooth':>7s} {'checker':>7s} {'alpha sm.':>9s} {'alpha ch.':>9s}"
    )
    for r in rows:
        depth = "full" if r.depth is None else str(r.depth)
        print(
            f"   {r.scene:13s} {r.label:16s} {r.levels:6d} {r.coarse_cells:5d} {depth:>5s} {r.seconds:8.3f} "
            f"{r.smooth_db:7.1f} {r.checker_db:7.1f} {r.alpha_smooth_db:9.1f} {r.alpha_checker_db:9.1f}"
        )


def floor_misses(timings: Sequence[ExtractionTiming], rates: dict[str, dict[str, float]]) -> list[str]:
    """One line per floor missed."""
    misses = [
        f"extraction of {t.case}: {t.seconds:.2f} s per face, floor {FLOOR_SECONDS_PER_FACE:.0f} s"
        for t in timings
        if t.seconds >= FLOOR_SECONDS_PER_FACE
    ]
    misses += [
        f"compositing {name}, 3 faces: {fps['3 faces']:.1f} frames/s, floor {FLOOR_FPS_THREE_FACES:.0f}"
        for name, fps in rates.items()
        if fps["3 faces"] < FLOOR_FPS_THREE_FACES
    ]
    return misses


def print_floors(misses: Sequence[str], judged: bool) -> None:
    if not judged:
        print("\nFloors: not judged (they apply at 512 x 512; this was --quick)")
        return
    floors = f"{FLOOR_SECONDS_PER_FACE:.0f} s per 512 x 512 face, {FLOOR_FPS_THREE_FACES:.0f} frames/s with 3 faces"
    print(f"\nFloors ({floors}): {'MISSED' if misses else 'all met'}")
    for line in misses:
        print(f"   MISSED: {line}")


def warm_up() -> None:
    """Load numba's compiled kernels (extraction and compositing) before anything is timed."""
    sequence = PatternSequence(16)
    photos = synthetic_backdrop(sequence)
    extract_matte(sequence, photos)
    frame_rate(full_matte(16, FACES, alpha=0.5), FACES, 16, frames=1)


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--resolution", type=int, default=128, help="resolution of the accuracy sweep (default 128)")
    parser.add_argument("--quick", action="store_true", help="all at 64 x 64 (ignores --resolution): a smoke check")
    parser.add_argument(
        "-o", "--output", type=Path, default=DEFAULT_OUTPUT,
        help=f"directory for the chart, CSV and JSON (default {DEFAULT_OUTPUT})",
    )
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    plan = Plan.from_args(args)
    out = args.output
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    warm_up()

    sphere, sphere_matte, sphere_matte_seconds = sphere_case(plan)
    timings = [sphere, full_coverage_case(plan)]
    print_extraction(timings, sphere_matte_seconds, plan.face_resolution)

    mattes = {
        "glass sphere (real)": sphere_matte,
        "worst case (every px, every face)": full_matte(plan.face_resolution, FACES, alpha=0.5),
    }
    rates = compositing_rates(mattes, plan)
    print_compositing(rates, plan.face_resolution, plan.frames)

    rows = [row for scene in plan.scenes for row in sweep_scene(scene, plan)]
    print_sweep(rows, plan.sweep_resolution)
    chart = out / "accuracy_vs_time.png"
    if importlib.util.find_spec("matplotlib") is None:
        chart = "not drawn (it needs matplotlib: pip install -e '.[bench]')"
    else:
        accuracy_chart(rows, chart, plan.sweep_resolution)
    write_csv(rows, out / "sweep.csv")

    judged = plan.face_resolution == FLOOR_RESOLUTION
    misses = floor_misses(timings, rates)
    print_floors(misses, judged)
    report = {
        "plan": asdict(plan),
        "extraction": [t.to_dict() for t in timings],
        "sphere_three_face_extraction_seconds": sphere_matte_seconds,
        "compositing_fps": rates,
        "sweep": [asdict(r) for r in rows],
        "floors_missed": misses if judged else None,
    }
    (out / "bench_core.json").write_text(json.dumps(report, indent=2) + "\n")
    print(f"\nchart: {chart}\nfigures: {out / 'sweep.csv'}, {out / 'bench_core.json'}")
    print(f"({time.perf_counter() - started:.0f} s in all)")
    return 1 if judged and misses else 0


if __name__ == "__main__":
    sys.exit(main())
