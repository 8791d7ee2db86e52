"""Creating an OpenGL context, or saying clearly why none can be made."""

from __future__ import annotations

import os

from .._errors import NoGLContext

#: Set to 1 to make every GL context creation fail, as on a machine with no GL (for tests).
NO_GL_ENV = "FURFIT_NO_GL"


def refuse_if_disabled() -> None:
    """Raise :class:`~furfit.NoGLContext` when ``FURFIT_NO_GL`` is set (simulated no GL)."""
    if os.environ.get(NO_GL_ENV, "") not in ("", "0"):
        raise NoGLContext(f"OpenGL is disabled by the environment variable {NO_GL_ENV}")


def create_context(*, version: int = 330):
    """A headless (standalone, EGL) ModernGL context of at least GL ``version``.

    Raises :class:`~furfit.NoGLContext` naming what to install when none can be made.
    """
    refuse_if_disabled()
    try:
        import moderngl
    except ImportError as error:  # pragma: no cover - moderngl is a dependency
        raise NoGLContext(f"moderngl is not importable: {error}", hint="pip install moderngl") from None
    try:
        ctx = moderngl.create_standalone_context(backend="egl", require=version)
    except Exception as error:
        message = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise NoGLContext(f"no headless OpenGL {version // 100}.{version % 100 // 10} context could be created ({message})") from None
    return ctx
