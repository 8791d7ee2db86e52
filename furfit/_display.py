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


def leave_headless_context() -> None:
    """Make no EGL context current on this thread, so that a window's GLX context can be
    made and detected after a headless one (``furfit demo`` fits and renders through EGL,
    then opens the viewer). With libglvnd, a thread whose current context is EGL's answers
    ``glXGetCurrentContext`` with NULL even after pyglet has made its GLX context current,
    and ModernGL's "detect" then fails. The EGL contexts stay valid: ``make_current`` makes
    them current again. A no-op where libEGL is absent or nothing is current."""
    import ctypes
    import ctypes.util

    name = ctypes.util.find_library("EGL") or "libEGL.so.1"
    try:
        egl = ctypes.CDLL(name)
    except OSError:
        return
    egl.eglGetCurrentContext.restype = ctypes.c_void_p
    egl.eglGetCurrentDisplay.restype = ctypes.c_void_p
    egl.eglMakeCurrent.argtypes = [ctypes.c_void_p] * 4
    if egl.eglGetCurrentContext():
        egl.eglMakeCurrent(egl.eglGetCurrentDisplay(), None, None, None)  # EGL_NO_SURFACE, EGL_NO_CONTEXT


def window_problem() -> str | None:
    """Why no viewer window can be opened here, or None: :func:`display_problem`, else the
    one-line reason a hidden 1x1 window of the viewer's kind (moderngl-window, pyglet,
    GL 3.3) failed to open. Costs about a second where it succeeds; ``furfit demo`` asks
    before its slow fit so that a failure costs nothing."""
    problem = display_problem()
    if problem is not None:
        return problem
    from ._errors import NoGLContext
    from .render._viewer import open_window

    try:
        window = open_window(title="furfit window check", size=(1, 1), vsync=False, visible=False)
    except NoGLContext as error:
        return str(error)
    window.destroy()
    return None
