"""Equation (1) on the GPU, with OpenGL 4.3 through moderngl.

:class:`GpuCompositor` is :class:`compositing.composite.Compositor` with the
per-frame work in shaders: a frame uploads each face's texture, builds its
summed-area table with two compute passes (prefix sums along rows, one
invocation a row, then down columns, one a column) and evaluates equation (1)
per pixel in a fragment shader into a float framebuffer.

Why summed-area tables and why ``double``
-----------------------------------------
A rectangle of any size costs four look-ups, as on the CPU; a mip-mapped box
filter would only approximate rectangles that are not power-of-two aligned,
and the paper's glossy pixels have large, arbitrary ones. The tables are
``double`` in a shader storage buffer, because float32 tables miss the
1e-3 that 8-bit display needs: measured on 512 x 512 textures in [0, 1], the
worst one-texel box is off by 7.5e-3 (uniform noise), 3.8e-3 (a gradient)
and 1.5e-2 (a half-bright image); subtracting the texture's mean first helps
noise (2e-5) but not images with structure (1.9e-3, 3.8e-3), whose prefix
sums still grow. OpenGL 4.0 made ``double`` core and compute shaders need
4.3, so any context that can build the tables can hold them; a box is four
``double`` reads a channel, cheap even where double arithmetic is slow (on
Mesa's llvmpipe the scattered reads, not the doubles, bound the frame: float
reads measured no faster). The measured difference from the CPU compositor
with float64 tables is the float32 rounding of the output: at most 1.8e-7 on
[0, 1] textures (``benchmarks/bench_viewer.py``); its fixed-point tables add
up to half their step, 3e-5 on 512 x 512 [0, 1] textures.

The boxes themselves, the first texel's table corner, the offsets to the
last, the edge texels' weights and ``R / area`` (and ``(1 - alpha) / area``
for the backdrop seen directly), are the CPU compositor's own fractional
records, computed once per matte by the same code and uploaded as per-pixel
textures, so both compositors take the exact means over fractional
rectangles (sixteen table reads a box; the CPU compositor's
``fractional=False`` rule has no GPU counterpart).
"""

from __future__ import annotations

from collections.abc import Mapping

import moderngl
import numpy as np

from compositing.composite import _background_rects, _checked_shape, _face_rects, _fractional_pass, _Pass, check_textures
from compositing.slant import slanted
from envmatte.errors import UsageError
from envmatte.shaders import full_screen_vertex
from extraction.matte import EnvironmentMatte

#: The OpenGL version the compositor needs (compute shaders; ``double`` is core since 4.0).
GL_VERSION = 430
#: What :meth:`GpuCompositor.render` can composite: equation (1), its first two terms, or its sum.
TERMS = ("all", "base", "reflections")

#: Vertex shader of one triangle covering the viewport: draw it with ``vertices=3`` and no buffer.
FULL_SCREEN_VERTEX = full_screen_vertex(GL_VERSION)

# Table of one face: (Ht + 1) x (Wt + 1) texels of 3 doubles from `base`, row-major.
_ROWS = """
#version 430
layout(local_size_x = 64) in;
layout(std430, binding = 0) buffer Tables { double table[]; };
uniform sampler2D image;
uniform int base;
uniform ivec2 size;  // (Wt, Ht)
void main() {
    int r = int(gl_GlobalInvocationID.x);
    if (r > size.y) return;
    int at = base + r * (size.x + 1) * 3;
    dvec3 run = dvec3(0.0);
    table[at] = 0.0; table[at + 1] = 0.0; table[at + 2] = 0.0;
    for (int c = 0; c < size.x; c++) {
        if (r > 0) run += dvec3(texelFetch(image, ivec2(c, r - 1), 0).rgb);
        at += 3;
        table[at] = run.r; table[at + 1] = run.g; table[at + 2] = run.b;
    }
}
"""

_COLUMNS = """
#version 430
layout(local_size_x = 64) in;
layout(std430, binding = 0) buffer Tables { double table[]; };
uniform int base;
uniform ivec2 size;
void main() {
    int c = int(gl_GlobalInvocationID.x);
    if (c > size.x) return;
    int stride = (size.x + 1) * 3;
    dvec3 run = dvec3(0.0);  // row 0 is zero
    for (int at = base + stride + c * 3; at < base + (size.y + 1) * stride; at += stride) {
        run += dvec3(table[at], table[at + 1], table[at + 2]);
        table[at] = run.r; table[at + 1] = run.g; table[at + 2] = run.b;
    }
}
"""

# Layers 0 .. FACES - 1 of `corners`, `edges` and `weight` are the faces'
# reflection boxes, layer FACES the backdrop seen directly (read from face
# 0's table), layers FACES + 1 .. FACES + SECOND the faces' second regions
# (a matte's A2 and R2; SECOND is FACES or 0). A box is (a, dx, dy, used) and its edges (first, last along x,
# then y), as compositing.composite._fractional_pass and _gather_fractional:
# the table read at rows a, a + stride, a + dy, a + dy + ey and columns
# 0, 1, dx, dx + ex from there, ex and ey 0 for a box inside one texel.
_COMPOSITE = """
#version 430
#define FACES {faces}
#define SECOND {second}
layout(std430, binding = 0) buffer Tables {{ double table[]; }};
uniform sampler2D foreground;
uniform isampler2DArray corners;
uniform sampler2DArray edges;
uniform sampler2DArray weight;
uniform int base[FACES];
uniform int stride[FACES];
uniform bool present[FACES];
uniform bool base_terms;
uniform bool reflections;
out vec4 colour;

vec3 box(int layer, int face, ivec2 p) {{
    ivec4 k = texelFetch(corners, ivec3(p, layer), 0);
    if (k.w == 0 || !present[face]) return vec3(0.0);
    dvec4 e = dvec4(texelFetch(edges, ivec3(p, layer), 0));
    double mx = e.y > 0.0 ? 1.0 : 0.0, my = e.w > 0.0 ? 1.0 : 0.0;
    double cx[4] = double[4](-e.x, e.x - mx, mx - e.y, e.y);
    double cy[4] = double[4](-e.z, e.z - my, my - e.w, e.w);
    int s = stride[face];
    int ox[4] = int[4](0, 1, k.y, k.y + int(mx));
    int oy[4] = int[4](0, s, k.z, k.z + s * int(my));
    dvec3 sum = dvec3(0.0);
    for (int i = 0; i < 4; i++) {{
        dvec3 row = dvec3(0.0);
        for (int j = 0; j < 4; j++) {{
            int at = base[face] + 3 * (k.x + oy[i] + ox[j]);
            row += cx[j] * dvec3(table[at], table[at + 1], table[at + 2]);
        }}
        sum += cy[i] * row;
    }}
    return vec3(dvec3(texelFetch(weight, ivec3(p, layer), 0).rgb) * sum);
}}

void main() {{
    ivec2 p = ivec2(gl_FragCoord.xy);  // (column, matte row): read back top row first
    vec3 c = base_terms ? texelFetch(foreground, p, 0).rgb + box(FACES, 0, p) : vec3(0.0);
    if (reflections)
        for (int i = 0; i < FACES; i++) c += box(i, i, p);
    if (reflections)
        for (int i = 0; i < SECOND; i++) c += box(FACES + 1 + i, i, p);
    colour = vec4(c, 1.0);
}}
"""


def create_context() -> moderngl.Context:
    """A standalone offscreen OpenGL 4.3 context (EGL, so no display is needed).

    Raises
    ------
    UsageError
        If no such context can be made (no EGL or no OpenGL 4.3 driver).
    """
    try:
        ctx = moderngl.create_standalone_context(backend="egl", require=GL_VERSION)
    except Exception as exc:
        raise UsageError(
            f"cannot create an offscreen OpenGL {GL_VERSION // 100}.{GL_VERSION // 10 % 10} context "
            f"({exc}); install Mesa's EGL (libegl1, libgl1-mesa-dri) or composite on the CPU"
        ) from exc
    # moderngl leaves a new context current, and a thread with an EGL context
    # current cannot make a GLX one (a GLFW window's) current: leave it, and
    # enter it only while drawing (``with ctx:``, as GpuCompositor does).
    with ctx:
        pass
    return ctx


class GpuCompositor:
    """Composites one environment matte over textures of fixed sizes, on the GPU.

    Parameters
    ----------
    matte, texture_shapes
        As for :class:`compositing.composite.Compositor`.
    ctx : moderngl.Context, optional, keyword-only
        An OpenGL 4.3 context to render in (a window's, for a viewer); by
        default an offscreen one of its own. Each method enters it
        (``with ctx:``) and leaves the thread's current context as it was.

    Raises
    ------
    UsageError
        Naming the face, as for :class:`~compositing.composite.Compositor`;
        or if there is no OpenGL 4.3 context or the tables exceed its
        storage buffer size.
    """

    def __init__(
        self,
        matte: EnvironmentMatte,
        texture_shapes: Mapping[str, tuple[int, int]],
        *,
        ctx: moderngl.Context | None = None,
    ):
        self.matte = matte
        self.texture_shapes = {face: _checked_shape(matte, face, s) for face, s in texture_shapes.items()}
        self._own_context = ctx is None
        self.ctx = create_context() if ctx is None else ctx
        if self.ctx.version_code < GL_VERSION:
            raise UsageError(f"the GPU compositor needs OpenGL 4.3, this context has {self.ctx.version_code}")
        h, w = matte.shape
        m = len(matte.faces)
        # Table offsets (in doubles) of each face with a shape; int32 indices in GLSL.
        self._base, total = [0] * m, 0
        for i, face in enumerate(matte.faces):
            if face in self.texture_shapes:
                ht, wt = self.texture_shapes[face]
                self._base[i] = total
                total += (ht + 1) * (wt + 1) * 3
        with self.ctx:
            limit = self.ctx.info["GL_MAX_SHADER_STORAGE_BLOCK_SIZE"]
        if total * 8 > limit or total >= 2**31:
            raise UsageError(
                f"the textures' summed-area tables need {total * 8 / 2**20:.0f} MiB, more than this OpenGL's "
                f"{limit / 2**20:.0f} MiB storage buffer; give smaller texture_shapes"
            )
        boxes = slanted(matte)  # as the CPU compositor draws them
        layers = m + 1 + (m if boxes.A2 is not None else 0)
        corners = np.zeros((layers, h, w, 4), np.int32)
        edges = np.zeros((layers, h, w, 4), np.float32)
        weights = np.zeros((layers, h, w, 3), np.float32)
        whole = np.array([0, h * w])  # one band
        self._stride = [0] * m
        for i, face in enumerate(matte.faces):
            if face in self.texture_shapes:
                shape = self.texture_shapes[face]
                self._stride[i] = shape[1] + 1
                _scatter(corners[i], edges[i], weights[i], _fractional_pass(_face_rects(boxes, face), shape, whole))
                if boxes.A2 is not None:
                    second = _fractional_pass(_face_rects(boxes, face, second=True), shape, whole)
                    _scatter(corners[m + 1 + i], edges[m + 1 + i], weights[m + 1 + i], second)
        if matte.faces[0] in self.texture_shapes:
            shape = self.texture_shapes[matte.faces[0]]
            _scatter(corners[m], edges[m], weights[m], _fractional_pass(_background_rects(matte), shape, whole))
        with self.ctx:
            self._upload(total, corners, edges, weights)

    def _upload(self, total: int, corners: np.ndarray, edges: np.ndarray, weights: np.ndarray) -> None:
        """Create the GPU objects: the matte's textures, the tables' buffer, the shaders."""
        ctx = self.ctx
        h, w = self.matte.shape
        m = len(self.matte.faces)
        self._tables = ctx.buffer(reserve=max(total, 1) * 8)
        self._images = {
            face: ctx.texture((wt, ht), 3, dtype="f4") for face, (ht, wt) in self.texture_shapes.items()
        }
        self._foreground = ctx.texture((w, h), 3, np.ascontiguousarray(self.matte.F), dtype="f4")
        layers = corners.shape[0]
        self._corners = ctx.texture_array((w, h, layers), 4, corners, dtype="i4")
        self._edges = ctx.texture_array((w, h, layers), 4, edges, dtype="f4")
        self._weight = ctx.texture_array((w, h, layers), 3, weights, dtype="f4")
        for t in (self._foreground, self._corners, self._edges, self._weight, *self._images.values()):
            t.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self._rows = ctx.compute_shader(_ROWS)
        self._columns = ctx.compute_shader(_COLUMNS)
        self._program = ctx.program(vertex_shader=FULL_SCREEN_VERTEX, fragment_shader=_COMPOSITE.format(faces=m, second=layers - m - 1))
        self._program["foreground"].value = 0
        self._program["corners"].value = 1
        self._program["edges"].value = 2
        self._program["weight"].value = 3
        self._program["base"].value = self._base
        self._program["stride"].value = self._stride
        self._vao = ctx.vertex_array(self._program, [])
        #: The composite of the last frame, ``W x H`` RGBA32F, matte row 0 at GL row 0.
        self.texture = ctx.texture((w, h), 4, dtype="f4")
        self._fbo = ctx.framebuffer(color_attachments=[self.texture])

    def render(self, textures: Mapping[str, np.ndarray], *, terms: str = "all") -> moderngl.Texture:
        """Composite into :attr:`texture` on the GPU, reading nothing back.

        Parameters
        ----------
        textures : Mapping[str, ndarray (Ht, Wt, 3)]
            As for :meth:`__call__`.
        terms : {"all", "base", "reflections"}, keyword-only
            Which terms of equation (1): all; only ``F + (1 - alpha) B``
            (the traditional alpha composite through this matte's coverage
            and direct view); or only ``sum_i R_i M(T_i, A_i)``, all minus
            base, as :meth:`~compositing.composite.Compositor.contributions`
            splits them.

        Returns
        -------
        moderngl.Texture
            :attr:`texture`.
        """
        if terms not in TERMS:
            raise UsageError(f"terms must be one of {', '.join(TERMS)}, got {terms!r}")
        check_textures(self.matte, self.texture_shapes, textures)
        present = [face in textures for face in self.matte.faces]
        with self.ctx:
            self._draw(textures, present, terms)
        return self.texture

    def _draw(self, textures: Mapping[str, np.ndarray], present: list[bool], terms: str) -> None:
        self._tables.bind_to_storage_buffer(0)
        for i, face in enumerate(self.matte.faces):
            if not present[i]:
                continue
            ht, wt = self.texture_shapes[face]
            image = self._images[face]
            image.write(np.ascontiguousarray(textures[face], dtype=np.float32))
            image.use(0)
            for shader, n in ((self._rows, ht + 1), (self._columns, wt + 1)):
                shader["base"].value = self._base[i]
                shader["size"].value = (wt, ht)
                shader.run(group_x=(n + 63) // 64)
                self.ctx.memory_barrier(moderngl.SHADER_STORAGE_BARRIER_BIT)
        self._program["present"].value = present
        self._program["base_terms"].value = terms != "reflections"
        self._program["reflections"].value = terms != "base"
        self._foreground.use(0)
        self._corners.use(1)
        self._edges.use(2)
        self._weight.use(3)
        self._fbo.use()
        self._vao.render(moderngl.TRIANGLES, vertices=3)

    def __call__(self, textures: Mapping[str, np.ndarray], *, terms: str = "all") -> np.ndarray:
        """Composite over one frame's textures and read the result back.

        ``textures`` are as for :class:`~compositing.composite.Compositor`
        (sent to the GPU as float32), and so are the result, ``C`` of
        equation (1) as (H, W, 3) float32, and the UsageError that names a
        face; ``terms`` is as for :meth:`render`.
        """
        self.render(textures, terms=terms)
        h, w = self.matte.shape
        with self.ctx:
            data = self._fbo.read(components=4, dtype="f4")
        return np.frombuffer(data, np.float32).reshape(h, w, 4)[..., :3].copy()

    def release(self) -> None:
        """Free the GPU objects (the context stays; one of its own is released too)."""
        with self.ctx:
            self._release()
        if self._own_context:
            self.ctx.release()

    def _release(self) -> None:
        for obj in (
            self._fbo, self.texture, self._vao, self._program, self._rows, self._columns,
            self._foreground, self._corners, self._edges, self._weight, self._tables, *self._images.values(),
        ):
            obj.release()


def _scatter(corners: np.ndarray, edges: np.ndarray, weights: np.ndarray, boxes: _Pass) -> None:
    """Per-pixel ``(a, dx, dy, 1)``, edge weights and weight of each listed box; others stay unused (0)."""
    # int32 in GLSL: the tables' total (checked before) bounds every index.
    pixel = boxes.records[:, 3]
    flat_c = corners.reshape(-1, 4)
    flat_c[pixel, :3] = boxes.records[:, :3]
    flat_c[pixel, 3] = 1
    edges.reshape(-1, 4)[pixel] = boxes.weights[:, 4:8]
    weights.reshape(-1, 3)[pixel] = boxes.weights[:, 8:11]
