"""furfit: differentiable fitting of shells-and-fins fur to photos.

Subpackages: :mod:`furfit.model` (type-set generator, furry meshes, dynamics),
:mod:`furfit.render` (JAX soft-shell renderer, ModernGL renderer and viewer) and
:mod:`furfit.fit` (photo and bend-curve fitting). Equation numbers refer to the 2004
shells-and-fins thesis as restated in docs/equations.md.
"""

from ._errors import (
    CorruptFile,
    FitFailed,
    FurfitError,
    InvalidInput,
    NoGLContext,
    ResourceLimit,
    UnsupportedVersion,
    WriteFailed,
)

__version__ = "0.1.0"

__all__ = [
    "CorruptFile",
    "FitFailed",
    "FurfitError",
    "InvalidInput",
    "NoGLContext",
    "ResourceLimit",
    "UnsupportedVersion",
    "WriteFailed",
    "__version__",
]
