"""GLSL shared by the pattern windows (drivers/glfw) and the GPU compositor (compositing/gpu.py)."""

from __future__ import annotations


def full_screen_vertex(version: int = 330) -> str:
    """Vertex shader of one triangle covering the viewport: draw it with ``vertices=3`` and no vertex buffer.

    Examples
    --------
    >>> full_screen_vertex(430).splitlines()[0]
    '#version 430'
    """
    return f"""#version {version}
void main() {{
    // One triangle covering the viewport, no vertex buffer.
    vec2 p = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
    gl_Position = vec4(p * 2.0 - 1.0, 0.0, 1.0);
}}
"""
