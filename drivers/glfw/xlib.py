"""The few Xlib calls GLFW does not wrap: flush to the server, read the screen back.

Called on the GLFW thread only, on GLFW's own X connection (``glfw.get_x11_display()``).

``grab`` reads a rectangle of the *root* window, i.e. what the X server has
in the screen's framebuffer (with a compositor, the composited image), not
what OpenGL believes it drew: a window covering the pattern, a scaled or
misplaced window, or a compositor altering colours all show up. Reading
GL's front buffer instead is not portable (Mesa's software rasteriser
returns zeros for it after a swap).
"""

from __future__ import annotations

import ctypes
import ctypes.util
from typing import Optional

import numpy as np

_ZPIXMAP = 2
_ALL_PLANES = ctypes.c_ulong(-1).value
_LSB_FIRST = 0


class _XErrorEvent(ctypes.Structure):
    _fields_ = [
        ("type", ctypes.c_int),
        ("display", ctypes.c_void_p),
        ("resourceid", ctypes.c_ulong),
        ("serial", ctypes.c_ulong),
        ("error_code", ctypes.c_ubyte),
        ("request_code", ctypes.c_ubyte),
        ("minor_code", ctypes.c_ubyte),
    ]


class _XImage(ctypes.Structure):
    # The leading fields of Xlib's XImage (the function table that follows is not needed).
    _fields_ = [
        ("width", ctypes.c_int),
        ("height", ctypes.c_int),
        ("xoffset", ctypes.c_int),
        ("format", ctypes.c_int),
        ("data", ctypes.c_void_p),
        ("byte_order", ctypes.c_int),
        ("bitmap_unit", ctypes.c_int),
        ("bitmap_bit_order", ctypes.c_int),
        ("bitmap_pad", ctypes.c_int),
        ("depth", ctypes.c_int),
        ("bytes_per_line", ctypes.c_int),
        ("bits_per_pixel", ctypes.c_int),
        ("red_mask", ctypes.c_ulong),
        ("green_mask", ctypes.c_ulong),
        ("blue_mask", ctypes.c_ulong),
    ]


_ERROR_HANDLER = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(_XErrorEvent))


class XlibError(RuntimeError):
    """An Xlib call failed (the display module turns it into a DeviceError)."""


_lib: Optional[ctypes.CDLL] = None


def _x11() -> ctypes.CDLL:
    global _lib
    if _lib is None:
        path = ctypes.util.find_library("X11") or "libX11.so.6"
        try:
            lib = ctypes.CDLL(path)
        except OSError as exc:
            raise XlibError(f"cannot load libX11 ({exc})") from exc
        lib.XSync.argtypes = [ctypes.c_void_p, ctypes.c_int]
        lib.XSync.restype = ctypes.c_int
        lib.XDefaultScreen.argtypes = [ctypes.c_void_p]
        lib.XDefaultScreen.restype = ctypes.c_int
        lib.XDefaultRootWindow.argtypes = [ctypes.c_void_p]
        lib.XDefaultRootWindow.restype = ctypes.c_ulong
        lib.XDisplayWidth.argtypes = [ctypes.c_void_p, ctypes.c_int]
        lib.XDisplayWidth.restype = ctypes.c_int
        lib.XDisplayHeight.argtypes = [ctypes.c_void_p, ctypes.c_int]
        lib.XDisplayHeight.restype = ctypes.c_int
        lib.XGetImage.argtypes = [
            ctypes.c_void_p,
            ctypes.c_ulong,
            ctypes.c_int,
            ctypes.c_int,
            ctypes.c_uint,
            ctypes.c_uint,
            ctypes.c_ulong,
            ctypes.c_int,
        ]
        lib.XGetImage.restype = ctypes.POINTER(_XImage)
        lib.XDestroyImage.argtypes = [ctypes.POINTER(_XImage)]
        lib.XDestroyImage.restype = ctypes.c_int
        lib.XSetErrorHandler.argtypes = [_ERROR_HANDLER]
        lib.XSetErrorHandler.restype = _ERROR_HANDLER
        _lib = lib
    return _lib


def sync(display: Optional[int]) -> None:
    """Wait until the X server has processed every request sent so far (the swap included)."""
    if display:
        _x11().XSync(display, 0)


def screen_size(display: int) -> tuple[int, int]:
    """``(width, height)`` of the default screen (all monitors together)."""
    lib = _x11()
    screen = lib.XDefaultScreen(display)
    return lib.XDisplayWidth(display, screen), lib.XDisplayHeight(display, screen)


def grab(display: int, x: int, y: int, w: int, h: int) -> np.ndarray:
    """The screen's pixels in ``(x, y, w, h)`` (desktop coordinates) as ``(h, w, 3) uint8`` RGB."""
    lib = _x11()
    sw, sh = screen_size(display)
    if x < 0 or y < 0 or x + w > sw or y + h > sh:
        raise XlibError(f"the rectangle {[x, y, w, h]} lies outside the {sw}x{sh} X screen")
    codes: list[int] = []

    def on_error(_display, event):  # Xlib's default handler would exit the process
        codes.append(event.contents.error_code)
        return 0

    handler = _ERROR_HANDLER(on_error)
    previous = lib.XSetErrorHandler(handler)
    try:
        image = lib.XGetImage(display, lib.XDefaultRootWindow(display), x, y, w, h, _ALL_PLANES, _ZPIXMAP)
        lib.XSync(display, 0)
    finally:
        lib.XSetErrorHandler(previous)
    if not image:
        raise XlibError(f"XGetImage of the screen failed (X error code {codes[0] if codes else '?'})")
    try:
        return _to_rgb(image.contents)
    finally:
        lib.XDestroyImage(image)


def _to_rgb(img: _XImage) -> np.ndarray:
    h, w, bpl, bpp = img.height, img.width, img.bytes_per_line, img.bits_per_pixel
    raw = np.frombuffer(ctypes.string_at(img.data, bpl * h), dtype=np.uint8).reshape(h, bpl)
    if bpp == 32:
        order = "<u4" if img.byte_order == _LSB_FIRST else ">u4"
        pixels = raw[:, : 4 * w].copy().view(order).reshape(h, w).astype(np.uint32)
    elif bpp == 24:
        b = raw[:, : 3 * w].reshape(h, w, 3).astype(np.uint32)
        if img.byte_order != _LSB_FIRST:
            b = b[:, :, ::-1]
        pixels = b[:, :, 0] | (b[:, :, 1] << 8) | (b[:, :, 2] << 16)
    else:
        raise XlibError(f"the X screen has {bpp} bits per pixel; only 24- and 32-bit TrueColor are supported")
    out = np.empty((h, w, 3), np.uint8)
    for c, mask in enumerate((img.red_mask, img.green_mask, img.blue_mask)):
        if mask == 0:
            raise XlibError("the X screen is not TrueColor (no channel masks)")
        shift = (mask & -mask).bit_length() - 1
        top = mask >> shift
        values = (pixels >> np.uint32(shift)) & np.uint32(top)
        if top == 255:
            out[:, :, c] = values
        else:  # e.g. a 30-bit screen: 10 bits a channel, back to the nearest 8-bit code
            out[:, :, c] = np.rint(values * (255.0 / top)).astype(np.uint8)
    return out
