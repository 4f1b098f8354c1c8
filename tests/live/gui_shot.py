"""`python -m tests.live.gui_shot OUT.npz ARGS...`: run `linetracer-run ARGS` (with --gui, on $DISPLAY) and,
while its PyBullet window is still open, screenshot the screen with the run's last prediction drawn, then
with the overlay showing an all-zero prediction (nothing likely: nothing drawn).

The screenshots come from Xlib's XGetImage on the root window (libX11 through ctypes; PyBullet's window
needs libX11 anyway): PyBullet's own getCameraImage renders the scene without its debug drawing, which is
what the overlay is. The GUI renders in a thread of its own, so each shot is retaken until the screen
shows what it must (the overlay's colour present, then gone), or the deadline passes.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys
import time

import numpy as np

import live.cli
from live.gui import MAGENTA

DEADLINE_S = 10.0
Z_PIXMAP = 2
ALL_PLANES = ctypes.c_ulong(~0 & 0xFFFFFFFFFFFFFFFF)


class _XImage(ctypes.Structure):
    """The leading fields of Xlib's XImage (X11/Xlib.h), as far as reading its pixels needs."""

    _fields_ = [("width", ctypes.c_int), ("height", ctypes.c_int), ("xoffset", ctypes.c_int),
                ("format", ctypes.c_int), ("data", ctypes.c_void_p), ("byte_order", ctypes.c_int),
                ("bitmap_unit", ctypes.c_int), ("bitmap_bit_order", ctypes.c_int), ("bitmap_pad", ctypes.c_int),
                ("depth", ctypes.c_int), ("bytes_per_line", ctypes.c_int), ("bits_per_pixel", ctypes.c_int),
                ("red_mask", ctypes.c_ulong), ("green_mask", ctypes.c_ulong), ("blue_mask", ctypes.c_ulong)]


def _xlib():
    x11 = ctypes.CDLL(ctypes.util.find_library("X11") or "libX11.so.6")
    x11.XOpenDisplay.restype = ctypes.c_void_p
    x11.XOpenDisplay.argtypes = [ctypes.c_char_p]
    x11.XDefaultRootWindow.restype = ctypes.c_ulong
    x11.XDefaultRootWindow.argtypes = [ctypes.c_void_p]
    x11.XGetWindowAttributes.argtypes = [ctypes.c_void_p, ctypes.c_ulong, ctypes.c_void_p]
    x11.XGetImage.restype = ctypes.POINTER(_XImage)
    x11.XGetImage.argtypes = [ctypes.c_void_p, ctypes.c_ulong, ctypes.c_int, ctypes.c_int, ctypes.c_uint,
                              ctypes.c_uint, ctypes.c_ulong, ctypes.c_int]
    x11.XDisplayWidth.argtypes = x11.XDisplayHeight.argtypes = [ctypes.c_void_p, ctypes.c_int]
    x11.XFree.argtypes = [ctypes.c_void_p]
    x11.XCloseDisplay.argtypes = [ctypes.c_void_p]
    return x11


def screenshot() -> np.ndarray:
    """(H, W, 3) uint8 RGB of the whole screen of $DISPLAY."""
    x11 = _xlib()
    display = x11.XOpenDisplay(None)
    if not display:
        raise RuntimeError("cannot open $DISPLAY")
    try:
        width, height = x11.XDisplayWidth(display, 0), x11.XDisplayHeight(display, 0)
        image = x11.XGetImage(display, x11.XDefaultRootWindow(display), 0, 0, width, height, ALL_PLANES, Z_PIXMAP)
        if not image:
            raise RuntimeError("XGetImage returned nothing")
        im = image.contents
        if im.bits_per_pixel != 32:
            raise RuntimeError(f"a {im.bits_per_pixel}-bit screen; start Xvfb with -screen 0 WxHx24")
        raw = np.frombuffer(ctypes.string_at(im.data, im.bytes_per_line * im.height), dtype="<u4")
        pixels = raw.reshape(im.height, im.bytes_per_line // 4)[:, : im.width]  # (H, W) packed
        channels = []
        for mask in (im.red_mask, im.green_mask, im.blue_mask):
            shift = (mask & -mask).bit_length() - 1
            channels.append(((pixels & mask) >> shift).astype(np.uint8))
        x11.XFree(ctypes.c_void_p(im.data))  # XDestroyImage is a macro: free the pixels, then the struct
        x11.XFree(ctypes.cast(image, ctypes.c_void_p))
        return np.stack(channels, axis=-1)  # (H, W, 3)
    finally:
        x11.XCloseDisplay(display)


def overlay_pixels(rgb: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixels within a few levels of the overlay's colour at full probability."""
    target = np.round(MAGENTA * 255)  # (3,)
    return (np.abs(rgb.astype(np.int16) - target) <= 24).all(axis=-1)


def _shoot_until(condition) -> np.ndarray:
    deadline = time.monotonic() + DEADLINE_S
    while True:
        shot = screenshot()
        if condition(shot) or time.monotonic() > deadline:
            return shot
        time.sleep(0.05)


def main(out: str, argv: list[str]) -> int:
    shots = {}
    drive = live.cli.drive

    def drive_then_shoot(env, *args, **kwargs):
        result = drive(env, *args, **kwargs)
        shots["with_overlay"] = _shoot_until(lambda s: overlay_pixels(s).any())
        nothing = np.zeros(env.observation_space["image"].shape)  # (H, W)
        kwargs["overlay"].show(np.asarray(env.unwrapped.sim.observe().pose), nothing)
        shots["without_overlay"] = _shoot_until(lambda s: not overlay_pixels(s).any())
        return result

    live.cli.drive = drive_then_shoot
    code = live.cli.main(argv)
    np.savez_compressed(out, **shots)
    return code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2:]))
