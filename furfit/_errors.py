"""The one error hierarchy furfit raises for problems a user can fix.

Every subclass of :class:`FurfitError` is turned by the CLI into one line on stderr and
exit code 2. Anything else escaping a command is a bug (exit 1).
"""

from __future__ import annotations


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


class NoGLContext(FurfitError):
    """No OpenGL context could be created (no EGL, no display, no driver)."""

    hint = "install Mesa's EGL (Debian: apt-get install libegl1 libgl1-mesa-dri) or run on a machine with a GPU driver"


class FitFailed(FurfitError):
    """The optimiser found no usable solution (every start failed or produced NaN)."""


def check_range(name: str, value, low: float, high: float) -> float:
    """Return ``value`` as a float, raising :class:`InvalidInput` naming ``name`` if it is
    not a finite number in ``[low, high]``."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InvalidInput(f"{name} must be a number, got {value!r}") from None
    if not (low <= number <= high):  # also false for NaN
        raise InvalidInput(f"{name} must be in [{low:g}, {high:g}], got {value!r}")
    return number
