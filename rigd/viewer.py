"""``rigctl view MATTE``: relight an environment matte interactively (the paper's figure 8).

A GLFW window shows the GPU composite (:class:`compositing.gpu.GpuCompositor`)
of the matte over a background the user moves: drag with the left button to
translate it, scroll to scale it about the cursor. Keys:

========================  ===================================================
``N`` / ``→``             next background; ``P`` / ``←`` the previous one
``E`` ``A`` ``D``         environment matte (equation 1) / alpha only
                          (``F + (1 - alpha) B``) / difference of the two
``1`` ``2`` ``3`` ``4``   the matte itself: alpha, ``|R|`` summed over faces,
                          rectangle size, residual (again: back to the composite)
``0``                     reset offset and scale
``S``                     save a screenshot PNG
``Q`` / ``Esc``           quit
========================  ===================================================

Backgrounds are image files, folders or globs of images, or video files
(OpenCV's ``VideoCapture``; a video plays in time and loops), read as linear
light like every texture (``envmatte.images``); the window shows composites
sRGB-encoded, as ``rigctl composite`` writes them, and screenshots are those
sRGB pixels. Every face shows
the current background, except sidedrops given their own image (``--face
left=PATH``). The state (offset, scale, mode) is the plain
:class:`ViewState`; :class:`Controls` turns GLFW events into changes of it, so
both are testable without a window; :class:`Viewer` is the window and its
drawing.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import astuple, dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from envmatte.errors import UsageError
from envmatte.images import COLORSPACES, write_png
from envmatte.media import StillBackground, VideoBackground, open_backgrounds
from extraction.matte import EnvironmentMatte, load_matte

#: Composites the viewer shows, by key; each is a ``terms`` of the GPU compositor.
MODES = {"environment": "all", "alpha": "base", "difference": "reflections"}
#: Views of the matte itself, keys 1 to 4.
VIEWS = ("alpha", "|R|", "rectangle", "residual")
#: Scale factor of one scroll step.
ZOOM_STEP = 1.1


@dataclass
class ViewState:
    """What the user has chosen: where the background is and what is shown.

    ``offset`` is where the background image's top-left corner lies on each
    face's texture, in texels ``(x right, y down)``; ``scale`` multiplies the
    size at which the image just covers the texture.
    """

    offset: tuple[float, float] = (0.0, 0.0)
    scale: float = 1.0
    mode: str = "environment"
    view: str | None = None  # one of VIEWS instead of a composite
    background: int = 0

    def drag(self, dx: float, dy: float) -> None:
        """Move the background by ``(dx, dy)`` texels."""
        self.offset = (self.offset[0] + dx, self.offset[1] + dy)

    def zoom(self, steps: float, at: tuple[float, float]) -> None:
        """Scale by ``ZOOM_STEP ** steps`` keeping the texel ``at`` (x, y) on the same image point."""
        factor = ZOOM_STEP**steps
        self.scale *= factor
        self.offset = tuple(a - (a - o) * factor for a, o in zip(at, self.offset))

    def key(self, name: str, backgrounds: int) -> str | None:
        """Apply one key (a lower-case name); return ``"screenshot"`` or ``"quit"`` for the window to do.

        >>> s = ViewState()
        >>> s.key("n", 3), s.background, s.key("p", 3), s.key("p", 3), s.background
        (None, 1, None, None, 2)
        >>> s.key("2", 3), s.view, s.key("2", 3), s.view
        (None, '|R|', None, None)
        """
        steps = {"n": 1, "right": 1, "p": -1, "left": -1}
        modes = {"e": "environment", "a": "alpha", "d": "difference"}
        if name in steps:
            self.background = (self.background + steps[name]) % max(backgrounds, 1)
        elif name in modes:
            self.mode, self.view = modes[name], None
        elif name in ("1", "2", "3", "4"):
            chosen = VIEWS[int(name) - 1]
            self.view = None if self.view == chosen else chosen
        elif name == "0":
            self.offset, self.scale = (0.0, 0.0), 1.0
        elif name == "s":
            return "screenshot"
        elif name in ("q", "escape"):
            return "quit"
        return None


def place(image: np.ndarray, shape: tuple[int, int], state: ViewState) -> np.ndarray:
    """A face's texture: the background image at the state's offset and scale, tiled.

    Parameters
    ----------
    image : ndarray, shape (Hi, Wi, 3)
        The background.
    shape : tuple[int, int]
        ``(Ht, Wt)`` of the texture.
    state : ViewState
        Offset and scale.

    Returns
    -------
    ndarray, shape (Ht, Wt, 3), float32
        Texel ``(r, c)`` shows the image pixel under its centre (nearest),
        the image repeated so that no drag uncovers an empty texture.

    Examples
    --------
    >>> image = np.arange(4, dtype=np.float32).reshape(2, 2, 1).repeat(3, axis=2)
    >>> place(image, (4, 4), ViewState(offset=(2.0, 0.0)))[..., 0].tolist()
    [[1.0, 1.0, 0.0, 0.0], [1.0, 1.0, 0.0, 0.0], [3.0, 3.0, 2.0, 2.0], [3.0, 3.0, 2.0, 2.0]]
    """
    hi, wi = image.shape[:2]
    ht, wt = shape
    texels = max(ht / hi, wt / wi) * state.scale  # texels per image pixel
    rows = np.floor((np.arange(ht) + 0.5 - state.offset[1]) / texels).astype(np.int64) % hi
    cols = np.floor((np.arange(wt) + 0.5 - state.offset[0]) / texels).astype(np.int64) % wi
    return np.ascontiguousarray(image[rows[:, None], cols[None, :]], dtype=np.float32)


def matte_views(matte: EnvironmentMatte) -> dict[str, np.ndarray]:
    """The matte's own maps for display, each ``(H, W, 3) float32`` in [0, 1].

    ``alpha`` as grey; ``|R|`` summed over faces (colour, clipped at 1);
    ``rectangle`` the square root of each pixel's rectangle area summed over
    faces; ``residual`` summed over faces. The last two are scaled to their
    maximum.
    """
    A = matte.A
    side = np.sqrt(np.clip((A[..., 1] - A[..., 0]) * (A[..., 3] - A[..., 2]), 0, None)).sum(axis=0)
    grey = {"alpha": matte.alpha, "rectangle": side, "residual": matte.residual.sum(axis=0)}
    out = {name: np.repeat(v[..., None], 3, axis=2) for name, v in grey.items()}
    for name in ("rectangle", "residual"):
        top = out[name].max()
        out[name] = out[name] / top if top > 0 else out[name]
    out["|R|"] = np.clip(np.abs(matte.R).sum(axis=0), 0, 1)
    return {name: np.ascontiguousarray(out[name], dtype=np.float32) for name in VIEWS}


@dataclass
class Controls:
    """GLFW input -> :class:`ViewState`: window pixels become texels of the backdrop's texture.

    ``texels`` is texels per window pixel ``(x, y)``. The ``on_*`` methods
    have GLFW's callback signatures.
    """

    state: ViewState
    texels: tuple[float, float]
    backgrounds: int
    actions: list[str] = field(default_factory=list)  # screenshot / quit, for the window to do
    _cursor: tuple[float, float] = field(default=(0.0, 0.0), init=False, repr=False)
    _dragging: bool = field(default=False, init=False, repr=False)

    def on_button(self, window, button: int, action: int, mods: int) -> None:
        import glfw

        if button == glfw.MOUSE_BUTTON_LEFT:
            self._dragging = action == glfw.PRESS

    def on_cursor(self, window, x: float, y: float) -> None:
        if self._dragging:
            self.state.drag((x - self._cursor[0]) * self.texels[0], (y - self._cursor[1]) * self.texels[1])
        self._cursor = (x, y)

    def on_scroll(self, window, dx: float, dy: float) -> None:
        self.state.zoom(dy, (self._cursor[0] * self.texels[0], self._cursor[1] * self.texels[1]))

    def on_key(self, window, key: int, scancode: int, action: int, mods: int) -> None:
        import glfw

        if action != glfw.PRESS:
            return
        named = {glfw.KEY_RIGHT: "right", glfw.KEY_LEFT: "left", glfw.KEY_ESCAPE: "escape"}
        name = named.get(key) or (chr(key).lower() if 32 < key < 127 else None)
        action_name = self.state.key(name, self.backgrounds) if name else None
        if action_name:
            self.actions.append(action_name)


_SHOW = """
#version 430
uniform sampler2D image;
uniform ivec2 size;   // the window's framebuffer (W, H)
uniform bool composite;  // linear light, encoded to sRGB; the matte's maps are shown as they are
uniform bool absolute;
out vec4 colour;
void main() {
    // Matte row 0 is GL row 0 of the image and the window's top row.
    ivec2 p = ivec2(gl_FragCoord.xy);
    vec2 at = vec2(p.x + 0.5, size.y - p.y - 0.5) / vec2(size);
    vec3 c = texelFetch(image, ivec2(at * vec2(textureSize(image, 0))), 0).rgb;
    c = clamp(absolute ? abs(c) : c, 0.0, 1.0);
    if (composite)  // IEC 61966-2-1, as envmatte.images.linear_to_srgb
        c = mix(1.055 * pow(c, vec3(1.0 / 2.4)) - 0.055, 12.92 * c, lessThanEqual(c, vec3(0.0031308)));
    colour = vec4(c, 1.0);
}
"""


class Viewer:
    """The window: a GLFW window, its GL 4.3 context, the GPU compositor and the drawing.

    Parameters
    ----------
    matte : EnvironmentMatte
    backgrounds : list of StillBackground or VideoBackground
    faces : Mapping[str, StillBackground or VideoBackground], keyword-only
        Sidedrops with their own background, shown unmoved.
    texture_scale : float, keyword-only
        Each face's texture is the matte's size times this (above 1 for
        objects that magnify).
    zoom : int, keyword-only
        Window pixels per matte pixel.
    screenshots : path, keyword-only
        Folder for ``S``'s screenshots (``view-0001.png``, ...).

    Notes
    -----
    GLFW must be initialised on this thread (:func:`view` does it), and every
    method runs there.
    """

    def __init__(
        self,
        matte: EnvironmentMatte,
        backgrounds: list,
        *,
        faces: Mapping[str, object] | None = None,
        texture_scale: float = 1.0,
        zoom: int = 1,
        screenshots: str | Path = ".",
    ):
        import glfw
        import moderngl

        from compositing.gpu import FULL_SCREEN_VERTEX, GL_VERSION, GpuCompositor

        self.matte, self.backgrounds, self.fixed = matte, backgrounds, dict(faces or {})
        for face in self.fixed:
            if matte.face_index(face) == 0:
                raise UsageError(
                    f"face {face!r} is the backdrop, which shows the backgrounds; give only sidedrops their own"
                )
        h, w = matte.shape
        self.shape = (max(1, round(h * texture_scale)), max(1, round(w * texture_scale)))
        self.size = (w * zoom, h * zoom)
        self.screenshots = Path(screenshots)
        self.state = ViewState()
        self.controls = Controls(
            self.state, (self.shape[1] / self.size[0], self.shape[0] / self.size[1]), len(backgrounds)
        )
        glfw.default_window_hints()
        for hint, value in (
            (glfw.CONTEXT_VERSION_MAJOR, GL_VERSION // 100), (glfw.CONTEXT_VERSION_MINOR, GL_VERSION // 10 % 10),
            (glfw.OPENGL_PROFILE, glfw.OPENGL_CORE_PROFILE), (glfw.OPENGL_FORWARD_COMPAT, True),
            (glfw.RESIZABLE, False), (glfw.SAMPLES, 0), (glfw.SRGB_CAPABLE, False),
        ):
            glfw.window_hint(hint, value)
        self.window = glfw.create_window(*self.size, "envmatte view", None, None)
        if not self.window:
            raise UsageError(f"cannot open a {self.size[0]}x{self.size[1]} OpenGL 4.3 window; is a display there?")
        glfw.make_context_current(self.window)
        glfw.swap_interval(1)
        # Window pixels, where the cursor is, may be fewer than the framebuffer's on a high-DPI screen.
        self.pixels = tuple(glfw.get_framebuffer_size(self.window))
        try:
            self.ctx = moderngl.create_context(require=GL_VERSION)
        except Exception as exc:
            glfw.destroy_window(self.window)
            raise UsageError(f"the window has no OpenGL 4.3 context ({exc}); update the graphics driver") from exc
        glfw.set_mouse_button_callback(self.window, self.controls.on_button)
        glfw.set_cursor_pos_callback(self.window, self.controls.on_cursor)
        glfw.set_scroll_callback(self.window, self.controls.on_scroll)
        glfw.set_key_callback(self.window, self.controls.on_key)
        self.compositor = GpuCompositor(matte, {face: self.shape for face in matte.faces}, ctx=self.ctx)
        self._show = self.ctx.program(vertex_shader=FULL_SCREEN_VERTEX, fragment_shader=_SHOW)
        self._vao = self.ctx.vertex_array(self._show, [])
        self._composited: tuple | None = None
        self._views = {}
        for name, image in matte_views(matte).items():
            self._views[name] = self.ctx.texture((w, h), 3, image, dtype="f4")
            self._views[name].filter = (moderngl.NEAREST, moderngl.NEAREST)

    def _shown(self, seconds: float) -> tuple:
        """What the composite depends on: the state and the frame of each background in view."""
        sources = [self.backgrounds[self.state.background], *self.fixed.values()]
        return astuple(self.state), tuple(source.index(seconds) for source in sources)

    def textures(self, seconds: float) -> dict[str, np.ndarray]:
        """Each face's texture at this time and state (what the GPU composites)."""
        current = self.backgrounds[self.state.background].frame(seconds)
        moved = place(current, self.shape, self.state)
        return {
            face: place(self.fixed[face].frame(seconds), self.shape, ViewState()) if face in self.fixed else moved
            for face in self.matte.faces
        }

    def draw(self, seconds: float) -> None:
        """Render one frame into the window's back buffer."""
        if self.state.view is None:
            shown = self._shown(seconds)
            if shown != self._composited:  # a still background left alone is composited once
                self.compositor.render(self.textures(seconds), terms=MODES[self.state.mode])
                self._composited = shown
            image = self.compositor.texture
        else:
            image = self._views[self.state.view]
        self.ctx.screen.use()
        self.ctx.viewport = (0, 0, *self.pixels)
        image.use(0)
        self._show["image"].value = 0
        self._show["size"].value = self.pixels
        self._show["composite"].value = self.state.view is None
        self._show["absolute"].value = self.state.view is None and self.state.mode == "difference"
        self._vao.render(vertices=3)

    def read(self) -> np.ndarray:
        """The window's back buffer (glReadPixels), ``(Hf, Wf, 3) uint8`` top row first."""
        data = self.ctx.screen.read(viewport=(0, 0, *self.pixels), components=3, alignment=1)
        return np.frombuffer(data, np.uint8).reshape(self.pixels[1], self.pixels[0], 3)[::-1].copy()

    def screenshot(self) -> Path:
        """Save what is drawn as the next free ``view-NNNN.png`` in the screenshot folder."""
        n = 1
        while (self.screenshots / f"view-{n:04d}.png").exists():
            n += 1
        path = self.screenshots / f"view-{n:04d}.png"
        write_png(path, self.read())
        return path

    def run(self, *, frames: int | None = None) -> None:
        """Draw and handle input until the window is closed or ``Q`` pressed (or ``frames`` are drawn)."""
        import glfw

        start, drawn = time.monotonic(), 0
        while not glfw.window_should_close(self.window) and (frames is None or drawn < frames):
            glfw.wait_events_timeout(1 / 60)  # idle between events, but play videos
            self.draw(time.monotonic() - start)
            for action in self.controls.actions:
                if action == "screenshot":
                    print(f"saved {self.screenshot()}")
                else:
                    glfw.set_window_should_close(self.window, True)
            self.controls.actions.clear()
            glfw.swap_buffers(self.window)
            drawn += 1

    def close(self) -> None:
        import glfw

        self.compositor.release()
        for background in [*self.backgrounds, *self.fixed.values()]:
            if isinstance(background, VideoBackground):
                background.close()
        glfw.destroy_window(self.window)


def view(
    matte_path: str | Path,
    backgrounds: Sequence[str | Path],
    *,
    faces: Mapping[str, str | Path] | None = None,
    texture_scale: float = 1.0,
    zoom: int | None = None,
    screenshots: str | Path = ".",
    colorspace: str | None = None,
) -> None:
    """Open the viewer on a matte file and run it until the window closes.

    Parameters
    ----------
    matte_path : path
        An environment matte (``.npz``).
    backgrounds : sequence of paths
        Image or video files, folders, globs (see :func:`open_backgrounds`).
    faces : Mapping[str, path], keyword-only
        A fixed image or video per sidedrop.
    texture_scale, screenshots : keyword-only
        As for :class:`Viewer`.
    colorspace : {"srgb", "linear"}, keyword-only
        The backgrounds' transfer curve (see :func:`open_backgrounds`).
    zoom : int, keyword-only
        Window pixels per matte pixel; by default the most that keeps the
        window within 1024 pixels.

    Raises
    ------
    UsageError
        If a file cannot be read, GLFW cannot start (no display), or the GPU
        lacks OpenGL 4.3.
    """
    import glfw

    matte = load_matte(matte_path)
    sources = open_backgrounds(backgrounds, colorspace=colorspace)
    fixed = {face: open_backgrounds([path], colorspace=colorspace)[0] for face, path in (faces or {}).items()}
    if zoom is None:
        zoom = max(1, 1024 // max(matte.shape))
    if not glfw.init():
        raise UsageError("GLFW cannot start: is there a display (DISPLAY or WAYLAND_DISPLAY)?")
    try:
        viewer = Viewer(matte, sources, faces=fixed, texture_scale=texture_scale, zoom=zoom, screenshots=screenshots)
        try:
            viewer.run()
        finally:
            viewer.close()
    finally:
        glfw.terminate()


def _face_option(text: str) -> tuple[str, str]:
    face, sep, path = text.partition("=")
    if not sep or not face or not path:
        raise argparse.ArgumentTypeError(f"{text!r}: give FACE=PATH, e.g. left=forest.png")
    return face, path


def _cmd_view(args: argparse.Namespace) -> None:
    if args.texture_scale <= 0:
        raise UsageError(f"--texture-scale {args.texture_scale}: give a positive factor")
    if not Path(args.screenshots).is_dir():
        raise UsageError(f"--screenshots {args.screenshots}: no such folder; create it first")
    if args.zoom is not None and args.zoom < 1:
        raise UsageError(f"--zoom {args.zoom}: give 1 or more window pixels per matte pixel")
    view(args.matte, args.backgrounds, faces=dict(args.face), texture_scale=args.texture_scale,
         zoom=args.zoom, screenshots=args.screenshots, colorspace=args.colorspace)


def add_view_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``view`` to rigctl's subcommands (``subparsers`` from ``add_subparsers``); returns its parser."""
    p = subparsers.add_parser(
        "view", help="relight a matte interactively over images or videos (GPU composite)",
        description=__doc__.split("\n\n")[1], formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("matte", help="environment matte (.npz)")
    p.add_argument("backgrounds", nargs="+", help="background images, folders, globs (quoted) or videos")
    p.add_argument("--face", action="append", type=_face_option, default=[], metavar="FACE=PATH",
                   help="a sidedrop's own image or video (repeatable); others show the current background")
    p.add_argument("--texture-scale", type=float, default=1.0,
                   help="faces' textures are the matte's size times this (default 1; more for magnifying objects)")
    p.add_argument("--zoom", type=int, help="window pixels per matte pixel (default: fit 1024)")
    p.add_argument("--screenshots", default=".", help="folder for screenshots, key S (default: here)")
    p.add_argument(
        "--colorspace", choices=COLORSPACES,
        help="transfer curve of the backgrounds (default: srgb for 8/16-bit files and videos, linear for float ones)",
    )
    p.set_defaults(func=_cmd_view)
    return p
