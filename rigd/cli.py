"""``rigctl``: the technicians' command line.

Every command reports failures as one clear line (``rigctl: error: ...``)
with exit status 1; usage mistakes exit with status 2 (argparse). Output
piped into a reader that stops early (``| head``) ends quietly (status 141,
as a shell reports SIGPIPE). ``-o FILE`` needs an existing folder: a typing
mistake in a path never makes stray folders (``-o DIR`` of the commands that
write many files creates DIR).

``rigctl`` alone lists the commands (status 2, a usage error); a mistyped
command or choice gets "did you mean ...?". ``-q`` and ``-v`` set the log
level (:mod:`rigd.cli_progress`); images are written by extension, in linear
light encoded as the format holds it (:mod:`envmatte.images`).
"""

from __future__ import annotations

import argparse
import difflib
import errno
import os
import sys
from importlib import metadata
from pathlib import Path
from typing import Sequence

from envmatte.atomic import atomic_write_text
from envmatte.errors import EnvMatteError, UsageError
from envmatte.images import COLORSPACES, enlarge, image_format, read_linear_image, to_uint8, write_image, write_png
from extraction.patterns import PatternSequence
from rigd import cli_calibrate, cli_daemon, cli_doctor, cli_profile, cli_session, viewer
from rigd.cli_progress import Progress, add_verbosity_options, log, verbosity


#: Texels per side the image commands accept: beyond this an image would not fit in memory.
MAX_RESOLUTION = 8192


def _check_resolution(resolution: int) -> int:
    if not 2 <= resolution <= MAX_RESOLUTION:
        raise UsageError(f"--resolution {resolution}: give 2 to {MAX_RESOLUTION} texels per side")
    return resolution


def output_file(path: str | Path) -> Path:
    """``-o FILE``: its folder must exist (nothing is created on a mistyped path)."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise UsageError(f"-o {path}: folder {folder} does not exist; create it first or choose another")
    if path.is_dir():
        raise UsageError(f"-o {path} is a folder; give a file name")
    return path


def _cmd_patterns_export(args: argparse.Namespace) -> None:
    sequence = PatternSequence(_check_resolution(args.resolution), levels=args.levels or 0)
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    for pattern in sequence:
        write_png(out / f"{pattern.name}.png", to_uint8(sequence.render(pattern)))
    atomic_write_text(out / "sequence.json", sequence.to_json() + "\n")
    print(f"wrote {len(sequence)} patterns ({sequence.levels} levels per axis) and sequence.json to {out}")


def _cmd_simulate(args: argparse.Namespace) -> None:
    from drivers.virtual.scenes import build_scene, scene_names

    if args.list:
        for name in scene_names():
            print(f"{name:16s} {build_scene(name).description}")
        return
    if not args.scene or not args.output:
        raise UsageError("simulate needs --scene NAME and -o SESSION_DIR (or --list)")
    _simulate(args, args.output)


def _simulate(args: argparse.Namespace, output: str | Path):
    """Trace the scene and capture a session; returns the rig and the session."""
    from drivers.virtual.camera import DEFAULT_GAMMA, VirtualCamera
    from drivers.virtual.rig import VirtualRig
    from rigd.simulate import simulate_session

    _check_resolution(args.resolution)
    faces = tuple(f.strip() for f in args.faces.split(",") if f.strip())
    camera = VirtualCamera(noise=args.noise, gamma=DEFAULT_GAMMA if args.gamma is None else args.gamma, seed=args.seed)
    rig = VirtualRig(args.scene, resolution=args.resolution, spp=args.spp, faces=faces, camera=camera, seed=args.seed)
    sequence = PatternSequence(args.resolution, levels=args.levels or 0)
    log.info("tracing %s at %dx%d, %d rays per pixel...", args.scene, args.resolution, args.resolution, args.spp)
    rig.transport  # build the light transport before the progress bar starts
    with Progress("capturing", "frame") as progress:
        session = simulate_session(rig, output, sequence=sequence, progress=progress)
    print(f"session with {len(session.manifest.frames)} frames written to {session.root}")
    return rig, session


def _cmd_extract(args: argparse.Namespace) -> None:
    from rigd.session import Session

    out = output_file(args.output) if args.output else None
    session = Session.open(args.session)
    _extract(args, session, out or session.root / "matte.npz")


def _extract(args: argparse.Namespace, session, out: Path):
    from extraction.matte import save_matte
    from extraction.settings import ExtractionSettings
    from rigd.extract import extract_session

    settings = ExtractionSettings(
        eps=args.eps, coarse_cells=args.coarse_cells, depth=args.depth, gaussian=args.gaussian, regions=args.regions
    )
    with Progress("extracting", "tile") as progress:
        matte = extract_session(session, settings, progress=progress)
    save_matte(matte, out, compact=True)
    print(f"environment matte ({', '.join(matte.faces)}) written to {out}")
    for path, scale in write_matte_maps(matte, out).items():
        print(f"  {path.name}: {scale}")
    return matte


#: Pixels on the long side that the maps beside a matte are enlarged to at least.
MAP_SIDE = 256
#: The maps ``rigctl extract`` writes beside a matte: file suffix, view of
#: :func:`rigd.viewer.matte_views`, and what white means.
MAPS = (
    ("alpha", "alpha", "alpha: black 0 (background), white 1 (covered)"),
    ("R", "|R|", "|R| summed over faces, white 1"),
    ("residual", "residual", "fit residual summed over faces, white {top:.3g} (its maximum)"),
)


def write_matte_maps(matte, matte_path: Path) -> dict[Path, str]:
    """PNG maps of alpha, ``|R|`` and the residual beside ``matte_path`` (``matte-alpha.png``, ...).

    Values are written linearly (code 128 is 0.5, not sRGB), each pixel of
    a small matte repeated to :data:`MAP_SIDE` pixels. Returns each file and
    what its white stands for.
    """
    views = viewer.matte_views(matte)
    top = float(matte.residual.sum(axis=0).max())
    written = {}
    for suffix, view, scale in MAPS:
        path = matte_path.with_name(f"{matte_path.stem}-{suffix}.png")
        write_image(path, enlarge(views[view], MAP_SIDE), colorspace="linear")
        written[path] = scale.format(top=top)
    return written


def _face_images(args: argparse.Namespace) -> dict[str, Path]:
    images = {"back": args.background, "left": args.left, "right": args.right}
    for spec in args.face or ():
        name, sep, path = spec.partition("=")
        if not sep or not name or not path:
            raise UsageError(f"--face expects NAME=IMAGE, got {spec!r}")
        images[name] = path
    return {name: Path(p) for name, p in images.items() if p is not None}


def _cmd_composite(args: argparse.Namespace) -> None:
    """One composite, or one per frame of a video or an image sequence behind the backdrop."""
    from compositing.composite import Compositor
    from envmatte.media import VIDEO_SUFFIXES, VideoBackground, frame_count, frames, open_backgrounds, write_video
    from extraction.matte import load_matte

    out = output_file(args.output)
    video = out.suffix.lower() in VIDEO_SUFFIXES
    sequence = "%" in out.name
    if not video:
        image_format(out, args.bit_depth)  # refuse an unknown format before the work
    matte = load_matte(args.matte)
    if args.depth is not None:
        from compositing.depth import matte_at_depth

        matte = matte_at_depth(matte, {matte.faces[0]: args.depth})
    faces = _face_images(args)
    for name, path in faces.items():
        if name not in matte.faces:
            raise UsageError(
                f"the matte {args.matte} has no face {name!r} for {path}; it has: {', '.join(matte.faces)}"
            )
    back = matte.faces[0]
    sources = open_backgrounds([faces.pop(back)], colorspace=args.colorspace) if back in faces else []
    fixed = {name: read_linear_image(path, colorspace=args.colorspace) for name, path in faces.items()}
    count = frame_count(sources) if sources else 1
    if count > 1 and not (video or sequence):
        raise UsageError(
            f"the background has {count} frames; write them as a video (-o out.mp4 or .avi) "
            "or an image sequence (-o 'out_%04d.png')"
        )
    backgrounds = frames(sources) if sources else iter([None])
    compositor = None

    def composites(progress: Progress | None = None):
        nonlocal compositor
        for k, image in enumerate(backgrounds):
            textures = {**fixed, **({back: image} if image is not None else {})}
            if compositor is None:
                compositor = Compositor(matte, {f: t.shape[:2] for f, t in textures.items()})
            yield k, compositor(textures)
            if progress is not None:  # after the caller wrote the frame
                progress(k + 1, count)

    if video or sequence:
        with Progress("compositing", "frame") as progress:
            progress(0, count)
            if video:
                fps = next((s.fps for s in sources if isinstance(s, VideoBackground)), 25.0)
                written = write_video(out, (image for _, image in composites(progress)), fps=fps)
            else:
                for written, (k, image) in enumerate(composites(progress), 1):
                    write_image(_numbered(out, k), image, bit_depth=args.bit_depth)
        print(f"{written} composite frames written to {out}")
    else:
        (_, image), = composites()
        write_image(out, image, bit_depth=args.bit_depth)
        print(f"composite written to {out}")


def _cmd_export(args: argparse.Namespace) -> None:
    from compositing.export import export_matte
    from extraction.matte import load_matte

    out = output_file(args.output)
    if out.suffix.lower() != ".exr":
        raise UsageError(f"-o {out}: a matte is exported as OpenEXR; name the file .exr")
    matte = load_matte(args.matte)
    export_matte(matte, out, half=args.half)
    print(f"environment matte ({', '.join(matte.faces)}) exported to {out} (layers: docs/outputs.md)")


def _numbered(pattern: Path, k: int) -> Path:
    """``out_%04d.png`` for frame ``k``; a pattern that is not one number is refused."""
    try:
        return pattern.with_name(pattern.name % k)
    except (TypeError, ValueError):
        raise UsageError(f"{pattern}: an image sequence's name holds one number, e.g. out_%04d.png") from None


def _cmd_backgrounds(args: argparse.Namespace) -> None:
    from drivers.virtual.backgrounds import BACKGROUNDS, background

    _check_resolution(args.resolution)
    suffix = f".{args.format}"
    image_format(f"x{suffix}", args.bit_depth)
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    for name, (_, description) in BACKGROUNDS.items():
        write_image(out / f"{name}{suffix}", background(name, args.resolution), bit_depth=args.bit_depth)
        print(f"{name}{suffix}  {description}")


#: Arguments that name files or folders, completed as paths by the shell.
_PATH_ARGUMENTS = {
    "matte", "session", "file", "background", "backgrounds", "left", "right", "face", "output", "profile",
    "screenshots", "socket",
}


def _cmd_completion(args: argparse.Namespace) -> None:
    import shtab

    parser = build_parser()
    for action in _actions(parser):
        if action.dest in _PATH_ARGUMENTS and not action.choices:
            action.complete = shtab.FILE  # shtab reads this attribute
    print(shtab.complete(parser, shell=args.shell), end="")


def _actions(parser: argparse.ArgumentParser):
    """Every argument of ``parser`` and of its commands, all the way down."""
    for action in parser._actions:  # argparse's one list of them
        if isinstance(action, argparse._SubParsersAction):
            for command in action.choices.values():
                yield from _actions(command)
        else:
            yield action


def _cmd_demo(args: argparse.Namespace) -> None:
    from compositing.preview import PREVIEW_SIDE
    from rigd.evaluate import comparison_sheet, score
    from rigd.extract import alpha_baseline

    out = Path(args.output)
    if (out / "session").exists():
        raise UsageError(f"{out / 'session'} exists; give the demo a new directory (nothing was overwritten)")
    rig, session = _simulate(args, out / "session")
    matte = _extract(args, session, out / "matte.npz")
    scores, images = score(rig, matte, alpha_baseline(session))
    print(f"\nPSNR over the object's pixels against the ray-traced ground truth ({args.scene}):")
    print(f"{'background':12s} {'env. matte':>11s} {'alpha only':>11s}")
    for s, (name, parts) in zip(scores, images.items()):
        write_image(out / f"composite-{name}.png", enlarge(parts["matte"], PREVIEW_SIDE))
        print(f"{s.background:12s} {s.matte_db:9.1f} dB {s.alpha_db:8.1f} dB")
    write_image(out / "comparison.png", comparison_sheet(images, scores))
    print(f"\n{out / 'comparison.png'}: per background, alpha composite | environment matte | ground truth")


def _add_image_options(p: argparse.ArgumentParser, *, read: bool) -> None:
    p.add_argument(
        "--bit-depth", type=int, choices=(8, 16, 32),
        help="bits per sample: PNG 8 (default) or 16; TIFF 8, 16 (default) or 32 (float32 linear); JPEG 8; "
        "OpenEXR 16 (half) or 32 (float32, default)",
    )
    if read:
        p.add_argument(
            "--colorspace", choices=COLORSPACES,
            help="transfer curve of the input images (default: srgb for 8/16-bit files, linear for float ones)",
        )


def _add_simulation_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--resolution", type=int, default=128, help="camera pixels = texels per side (default 128)")
    p.add_argument("--levels", type=int, help="Gray-code levels per axis (default: one-texel resolution)")
    p.add_argument("--spp", type=int, default=16, help="rays per camera pixel (default 16)")
    p.add_argument("--faces", default="back,left,right", help="monitors, backdrop first (default back,left,right)")
    p.add_argument("--noise", type=float, default=0.002, help="camera noise, linear units (default 0.002)")
    p.add_argument("--gamma", type=float, help="camera response exponent (default: the virtual camera's, 1: linear)")
    p.add_argument("--seed", type=int, default=0)


def _add_extraction_options(p: argparse.ArgumentParser) -> None:
    from extraction.settings import ExtractionSettings as defaults

    p.add_argument(
        "--eps", type=float, default=defaults.eps,
        help=f"coverage threshold, linear units; keep it above the camera noise (default {defaults.eps:g})",
    )
    p.add_argument("--coarse-cells", type=int, default=defaults.coarse_cells, help="cells of the exhaustive coarse search")
    p.add_argument("--depth", type=int, default=defaults.depth, help="refinement levels (default: down to one texel)")
    p.add_argument("--gaussian", action="store_true", help="also fit Gaussian footprints, kept where they explain a pixel better")
    p.add_argument(
        "--regions", action="store_true", help="two rectangles of a face where one leaves a pixel unexplained (slower)"
    )


class _Parser(argparse.ArgumentParser):
    """argparse with "did you mean ...?" for a mistyped command or choice (subcommands inherit it)."""

    def _check_value(self, action: argparse.Action, value: object) -> None:
        # argparse's one check of a value against its choices; the message is what changes.
        if action.choices is not None and value not in action.choices and isinstance(value, str):
            close = difflib.get_close_matches(value, [str(c) for c in action.choices], n=3)
            hint = f"; did you mean {' or '.join(close)}?" if close else f" (choose from {', '.join(map(str, action.choices))})"
            raise argparse.ArgumentError(action, f"invalid choice: {value!r}{hint}")
        super()._check_value(action, value)


def _version() -> str:
    try:
        return metadata.version("envmatte")
    except metadata.PackageNotFoundError:  # run from a checkout that was never installed
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="rigctl", description="Environment-matting rig control.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    add_verbosity_options(parser)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    patterns = sub.add_parser("patterns", help="the capture pattern sequence")
    psub = patterns.add_subparsers(dest="patterns_command", required=True, metavar="ACTION")
    export = psub.add_parser("export", help="write every pattern as PNG plus sequence.json")
    export.add_argument("--resolution", type=int, default=512, help="texels per side (default 512)")
    export.add_argument("--levels", type=int, help="Gray-code levels per axis (default: one-texel resolution)")
    export.add_argument("-o", "--output", required=True, help="output directory")
    export.set_defaults(func=_cmd_patterns_export)

    sim = sub.add_parser("simulate", help="capture a whole session on the virtual rig")
    sim.add_argument("--list", action="store_true", help="list the scenes and exit")
    sim.add_argument("--scene", help="scene name (see --list)")
    sim.add_argument("-o", "--output", help="new session directory")
    _add_simulation_options(sim)
    sim.set_defaults(func=_cmd_simulate)

    ext = sub.add_parser("extract", help="extract the environment matte of a session")
    ext.add_argument("session", help="session directory")
    ext.add_argument("-o", "--output", help="matte file, in an existing folder (default SESSION/matte.npz)")
    _add_extraction_options(ext)
    ext.set_defaults(func=_cmd_extract)

    comp = sub.add_parser("composite", help="composite a matte over new images")
    comp.add_argument("matte", help="environment matte file (.npz)")
    comp.add_argument(
        "--background", required=True,
        help="the backdrop's image, or a video, a folder or a quoted glob of images: one composite per frame",
    )
    comp.add_argument("--left", help="image for the left sidedrop")
    comp.add_argument("--right", help="image for the right sidedrop")
    comp.add_argument("--face", action="append", metavar="NAME=IMAGE", help="image for any other face")
    comp.add_argument(
        "--depth", type=float, metavar="MM",
        help="the backdrop's stage position, for a matte captured at several depths (default: its first depth)",
    )
    comp.add_argument(
        "-o", "--output", required=True,
        help="output image, in an existing folder: .png, .tif, .jpg (sRGB; .tif --bit-depth 32 float32 linear) or .exr "
        "(float32 linear, --bit-depth 16 half); for several frames a video (.mp4, .avi) or a numbered sequence ('out_%%04d.png')",
    )
    _add_image_options(comp, read=True)
    comp.set_defaults(func=_cmd_composite)

    exp = sub.add_parser("export", help="write a matte as a multi-layer OpenEXR file for compositing packages")
    exp.add_argument("matte", help="environment matte file (.npz)")
    exp.add_argument("-o", "--output", required=True, help="the .exr file, in an existing folder")
    exp.add_argument(
        "--half", action="store_true",
        help="colours, alpha and residuals as half floats (rectangles stay float32)",
    )
    exp.set_defaults(func=_cmd_export)

    demo = sub.add_parser("demo", help="the main job on the virtual rig: simulate, extract, composite, compare")
    demo.add_argument("-o", "--output", required=True, help="new output directory")
    demo.add_argument("--scene", default="glass-sphere", help="scene name (default glass-sphere)")
    _add_simulation_options(demo)
    _add_extraction_options(demo)
    demo.set_defaults(func=_cmd_demo)

    bgs = sub.add_parser("backgrounds", help="write the virtual rig's test backgrounds as images")
    bgs.add_argument("--format", choices=("png", "tif", "jpg", "exr"), default="png", help="file format (default png)")
    _add_image_options(bgs, read=False)
    bgs.add_argument("--resolution", type=int, default=512, help=f"texels per side, 2 to {MAX_RESOLUTION} (default 512)")
    bgs.add_argument("-o", "--output", required=True, help="output directory (created)")
    bgs.set_defaults(func=_cmd_backgrounds)
    completion = sub.add_parser(
        "completion", help="print a shell completion script (bash: eval \"$(rigctl completion bash)\")",
        description="Print a completion script for rigctl: for bash add `eval \"$(rigctl completion bash)\"` to "
        "~/.bashrc; for zsh write it as _rigctl into a folder of $fpath.",
    )
    completion.add_argument("shell", choices=("bash", "zsh", "tcsh"), help="the shell")
    completion.set_defaults(func=_cmd_completion)
    cli_profile.register(sub)
    cli_session.register(sub)
    cli_calibrate.register(sub)
    cli_daemon.register(sub)
    cli_doctor.register(sub)
    viewer.add_view_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv:  # no command: show them all, a usage error (status 2) like any other
        parser.print_help(sys.stderr)
        return 2
    args = parser.parse_args(argv)
    with verbosity(args):
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    try:
        args.func(args)
        sys.stdout.flush()  # a closed pipe shows here, not at exit
    except BrokenPipeError:
        # The reader went away (``| head``): stop quietly; stdout goes nowhere so the exit flush is silent.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except EnvMatteError as exc:
        print(f"rigctl: error: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:  # a write the command's own code did not translate: the disk, a permission
        where = f"{exc.filename}: " if exc.filename else ""
        hint = "; free space and try again (stored frames are kept)" if exc.errno in (errno.ENOSPC, errno.EDQUOT) else ""
        print(f"rigctl: error: {where}{exc.strerror or exc}{hint}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("rigctl: interrupted; what was stored is kept", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
