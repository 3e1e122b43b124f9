"""Pattern displays on real monitors: GLFW windows drawn with moderngl.

One fullscreen window per rig monitor (matched by name, position as
fallback), or borderless windows at offsets on one wide screen
(``layout: windowed``, e.g. under Xvfb). Patterns are drawn texel-exact:
integer scaling only, no filtering, no sRGB, black around the region.
GLFW runs on a thread of its own (:mod:`drivers.glfw.thread`), so the
displays may be called from any thread.

Registry factory: :func:`create_display` (entry point ``glfw`` in the
``envmatte.displays`` group). Settings: :mod:`drivers.glfw.settings`.
"""

from drivers.glfw.display import GlfwDisplay, create_display
from drivers.glfw.settings import GlfwDisplaySettings
from drivers.settings import publishes

# The factory publishes its settings model here, beside the entry point it is named by.
publishes(GlfwDisplaySettings)(create_display)

__all__ = ["GlfwDisplay", "GlfwDisplaySettings", "create_display"]
