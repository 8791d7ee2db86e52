"""What the statistics identify (furfit.fit._identify.identifiability): the Cramér–Rao
bound from the discrete-generator + GL ensemble, on a tiny generator and view."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from furfit.fit import _identify as I
from furfit.model import FurParams, GeneratorSettings

TINY_SETTINGS = GeneratorSettings(size=64, max_hairs=400, shells=8, thin_hairs=True)
TINY_VIEW = dataclasses.replace(I.BENCH_VIEW, height=32, width=32)


@pytest.fixture(scope="module")
def thin(_gl_context):
    from furfit.render._gl import make_current

    make_current(_gl_context)
    return I.identifiability(FurParams(0.55, 0.2, 0.55), view=TINY_VIEW, seeds=6, settings=TINY_SETTINGS, ctx=_gl_context)


def test_the_bound_is_a_positive_information(thin, gl_ctx):
    information = np.asarray(thin["information"])
    np.testing.assert_allclose(information, information.T, rtol=1e-6, atol=1e-9)
    assert not thin["unbounded"] and thin["condition"] >= 1.0
    # The bound is the square root of the diagonal of the inverse information.
    np.testing.assert_allclose([thin["sd"][n] for n in thin["free"]], np.sqrt(np.diag(np.linalg.inv(information))), rtol=1e-6)
    for name in thin["free"]:
        # Each parameter alone is known at least as well as with the others unknown.
        assert 0 < thin["sd_others_known"][name] <= thin["sd"][name] * (1 + 1e-6)


def test_thin_hairs_hide_their_curl(thin, gl_ctx):
    """Table 4.1 scales the curl magnitudes by the radius (c·r texels): thin hairs barely
    wander, so curliness is far less identified than thickness (docs/fitting.md)."""
    assert thin["sd"]["curliness"] > 3 * thin["sd"]["thickness"]
