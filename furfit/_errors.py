"""The one error hierarchy furfit raises for problems a user can fix, and the resource
bounds that keep a hostile file from exhausting memory.

Every subclass of :class:`FurfitError` is turned by the CLI into one line on stderr and
exit code 2. Anything else escaping a command is a bug (exit 1). See ``docs/errors.md``.

::

    FurfitError
    ├── InvalidInput (also a ValueError)
    │   └── ResourceLimit        input larger than a bound in LIMITS
    ├── CorruptFile
    │   └── UnsupportedVersion
    ├── WriteFailed              disk full, read-only file system, ...
    ├── NoGLContext
    └── FitFailed

:class:`Terminated` is not a user error: it is how SIGTERM/SIGHUP reach the code (as
``KeyboardInterrupt`` does for SIGINT) so that half-written outputs are cleaned up.
"""

from __future__ import annotations

import os


class FurfitError(Exception):
    """Base class: a problem with the user's input or environment, not a bug."""

    #: A short hint printed after the message by the CLI ("try …"), or ``None``.
    hint: str | None = None

    def __init__(self, message: str, *, hint: str | None = None):
        super().__init__(message)
        if hint is not None:
            self.hint = hint


class InvalidInput(FurfitError, ValueError):
    """An argument or parameter is out of range, of the wrong type or inconsistent."""


class ResourceLimit(InvalidInput):
    """An input is larger than furfit accepts (image pixels, mesh faces, hair count)."""


class CorruptFile(FurfitError):
    """A file furfit reads is truncated, malformed or inconsistent."""


class UnsupportedVersion(CorruptFile):
    """A file was written by a format version this furfit cannot read."""


class WriteFailed(FurfitError):
    """An output could not be written: the disk is full, the file system read-only, …
    The previous file at the target path is left as it was."""


class NoGLContext(FurfitError):
    """No OpenGL context could be created (no EGL, no display, no driver)."""

    hint = "install Mesa's EGL (Debian: apt-get install libegl1 libgl1-mesa-dri) or run on a machine with a GPU driver"

    def __init__(self, message: str, *, hint: str | None = None):
        super().__init__(message, hint=hint)
        if hint is None and os.environ.get("FURFIT_NO_GL", "") not in ("", "0"):
            self.hint = "unset FURFIT_NO_GL to use OpenGL"  # the cause here; installing Mesa would not help


class FitFailed(FurfitError):
    """The optimiser found no usable solution (every start failed or produced NaN)."""


class Terminated(KeyboardInterrupt):
    """Raised in the main thread on SIGTERM or SIGHUP (see ``furfit._io.terminate_raises``),
    so that ``finally``/``except`` clean-up runs as it does for Ctrl-C."""

    def __init__(self, signum: int):
        super().__init__(f"terminated by signal {signum}")
        self.signum = signum


def check_range(name: str, value, low: float, high: float) -> float:
    """Return ``value`` as a float, raising :class:`InvalidInput` naming ``name`` if it is
    not a finite number in ``[low, high]``."""
    try:
        number = float(value)
    except (TypeError, ValueError, OverflowError):  # OverflowError: an int beyond float
        raise InvalidInput(f"{name} must be a number, got {_short(value)}") from None
    if not (low <= number <= high):  # also false for NaN
        raise InvalidInput(f"{name} must be in [{low:g}, {high:g}], got {_short(value)}")
    return number


def _short(value, limit: int = 60) -> str:
    """``repr(value)``, cut: a hostile file's value must not make a megabyte message."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


#: Resource bounds: name -> (default, what is counted). Each can be raised (or lowered)
#: with the environment variable ``FURFIT_MAX_<NAME>`` (e.g. ``FURFIT_MAX_MESH_FACES``).
#: The defaults keep the largest accepted input within a few GiB of memory.
LIMITS: dict[str, tuple[int, str]] = {
    "image_pixels": (40_000_000, "pixels"),  # float32 RGB: 480 MB
    "mesh_faces": (5_000_000, "faces"),  # 5x the 1 M faces prepare must scale to
    "mesh_vertices": (5_000_000, "vertices"),
    "hairs": (100_000, "hairs"),  # GeneratorSettings.max_hairs's bound
    # shells x size x size of a type set: 16 shells of 2048² (the generator peaks near
    # 2.6 GB there; a reader decodes 6 bytes per texel, 400 MB)
    "typeset_texels": (16 * 2048 * 2048, "texels (shells x size x size)"),
    "zip_member_bytes": (256 << 20, "bytes uncompressed"),  # a 4096² RGB shell map is 48 MiB
    "file_bytes": (2 << 30, "bytes"),  # any one input file read whole
}


def limit(name: str) -> int:
    """The bound ``name`` of :data:`LIMITS`, or its ``FURFIT_MAX_<NAME>`` override."""
    default, _ = LIMITS[name]
    variable = f"FURFIT_MAX_{name.upper()}"
    text = os.environ.get(variable)
    if text is None:
        return default
    try:
        value = int(text)
    except ValueError:
        raise InvalidInput(f"environment variable {variable} must be an integer, got {text!r}") from None
    if value < 1:
        raise InvalidInput(f"environment variable {variable} must be >= 1, got {value}")
    return value


def check_limit(name: str, count: int, *, what: str) -> int:
    """Return ``count``, raising :class:`ResourceLimit` when it exceeds ``limit(name)``.

    ``what`` names the input, e.g. ``"bunny.obj"`` or ``"photo.jpg (40000x40000)"``.
    """
    bound = limit(name)
    if count > bound:
        unit = LIMITS[name][1]
        raise ResourceLimit(
            f"{what} has {count:,} {unit}, more than the limit of {bound:,}",
            hint=f"set FURFIT_MAX_{name.upper()} to raise the limit if the machine has the memory",
        )
    return count
