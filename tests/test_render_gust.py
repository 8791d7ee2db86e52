"""Gusts in the GL renderer and on the command line (issue 21): ``ModelRenderer.gust`` adds a
turbulent wind to the steady one (eq. 3.12's Ev) every step, so the fur keeps moving where a
constant wind lets it settle; ``--gust`` is refused where it cannot apply."""

from __future__ import annotations

import numpy as np
import pytest

from furfit._cli import main
from furfit._cli._view import gust_function
from furfit.render._gl_model import ModelRenderer

from _gl_helpers import synthetic_model, synthetic_typeset


def _forces(gl_ctx, gust, frames=60):
    renderer = ModelRenderer(gl_ctx, synthetic_model(subdivisions=1), [synthetic_typeset(shells=4, size=32)], wind=(0.4, 0.0, 0.2), dynamics=True)
    renderer.gust = gust
    try:
        history = []
        for _ in range(frames):
            renderer.step(1.0 / 30.0)
            history.append(renderer.forces.copy())
        assert renderer.clock == pytest.approx(frames / 30.0)
        return np.stack(history)
    finally:
        renderer.release()


def test_the_renderer_keeps_moving_with_gusts_and_settles_without(gl_ctx):
    steady, gusty = _forces(gl_ctx, None), _forces(gl_ctx, gust_function(0.5, seed=3))
    assert np.abs(np.diff(steady[-10:], axis=0)).max() < 1e-4
    assert np.abs(np.diff(gusty[-10:], axis=0)).max(axis=(1, 2)).min() > 1e-4
    assert gust_function(0.0) is None and gust_function(None) is None


def test_gust_does_not_apply_to_a_patch(tmp_path, capsys):
    assert main(["render", "--patch", str(tmp_path / "x.fts"), "--gust", "0.5", "-o", str(tmp_path / "p.png")]) == 2
    assert "gust does not apply" in capsys.readouterr().err


@pytest.mark.parametrize("value", ["-1", "nan", "1e9"])
def test_gust_strength_out_of_range_is_refused(value, tmp_path, capsys):
    assert main(["render", "--patch", str(tmp_path / "x.fts"), "--gust", value, "-o", str(tmp_path / "p.png")]) == 2
    assert "--gust" in capsys.readouterr().err
