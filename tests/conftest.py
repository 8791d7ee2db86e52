"""Shared fixtures: one standalone GL context (checked for errors after every test that
uses it), the Stanford bunny from ../shared when present, and JAX on the CPU."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import pytest

REPO = Path(__file__).resolve().parent.parent
BUNNY = REPO.parent / "shared" / "data" / "stanford-bunny" / "bunny.obj"


@pytest.fixture(scope="session")
def _gl_context():
    import moderngl

    ctx = moderngl.create_standalone_context(backend="egl")
    yield ctx
    ctx.release()


@pytest.fixture
def gl_ctx(_gl_context):
    """The session's standalone EGL context, made current (a test may have made another
    one current); fails the test if it leaves a GL error."""
    from furfit.render._gl import make_current

    make_current(_gl_context)
    _gl_context.error  # clear any error left by an earlier test
    yield _gl_context
    error = _gl_context.error
    assert error == "GL_NO_ERROR", f"GL error after test: {error}"


@pytest.fixture(scope="session")
def bunny_path() -> Path:
    """The scanned Stanford bunny (27,864 faces), or skip where ../shared is absent."""
    if not BUNNY.exists():
        pytest.skip(f"Stanford bunny not found at {BUNNY} (only in the project's CI/dev checkout)")
    return BUNNY


@pytest.fixture
def fake_fts(tmp_path, monkeypatch):
    """A .fts path whose loading by ``furfit render``/``view`` returns a small synthetic type set."""
    from _gl_helpers import synthetic_typeset

    from furfit._cli import _render

    path = tmp_path / "a.fts"
    path.write_bytes(b"placeholder")
    typeset = synthetic_typeset(shells=6, size=32, hairs=30)
    monkeypatch.setattr(_render, "load_typeset", lambda p: typeset)
    return path
