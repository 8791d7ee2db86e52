"""Whether a window can be opened here, checked without importing any GL or window
library (``furfit view`` says so at once, before loading JAX or the model)."""

from __future__ import annotations

import os
import sys


def display_problem(environ=None) -> str | None:
    """Why no window can be opened here, or None: on Linux and other X11 systems the
    viewer's window (pyglet) needs an X display, ``DISPLAY`` (under Wayland, XWayland's).
    ``environ`` defaults to ``os.environ``."""
    environ = os.environ if environ is None else environ
    if sys.platform in ("win32", "darwin", "cygwin"):
        return None
    if environ.get("DISPLAY"):
        return None
    if environ.get("WAYLAND_DISPLAY"):
        return "no X display for the window: WAYLAND_DISPLAY is set but DISPLAY is not (the window needs XWayland)"
    return "no display to open a window on (DISPLAY and WAYLAND_DISPLAY are unset)"
