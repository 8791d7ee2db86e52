"""``furfit bend``: JSON keys, the acceptance bounds for N = 16 and both index
conventions, every printed number against an independent float64 loop, the plot, and
bad input writing nothing."""

from __future__ import annotations

import contextlib
import io
import json
import math

import numpy as np
import pytest

from furfit._cli import main
from test_model_bend_families import loop_errors, loop_summation

SHELLS = 16
ERROR_KEYS = ("max_endpoint_error", "rms_endpoint_error", "max_curve_error", "max_length_error")


def run_cli(*argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["bend", *argv])
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module", params=[0, 1], ids=["i=0..N-1", "i=1..N"])
def printed(request, tmp_path_factory):
    plot = tmp_path_factory.mktemp("bend") / "bend.png"
    code, out, err = run_cli("--shells", str(SHELLS), "--index-base", str(request.param), "--json", "--plot", str(plot))
    assert code == 0, err
    return json.loads(out), plot


def quadratic(coefficients):
    a, b, c, d = (coefficients[k] for k in "abcd")

    def tip(f):
        return (a * f - b * f * f, 1.0 - c * f - d * f * f)

    def curve(f, u):
        wind, hair = tip(f)
        return (wind * u * u, hair * u * u + u * (1.0 - u))

    return tip, curve


def polynomial(coefficients):
    """PolynomialBend's documented formula: wf = Σ wind[m][j] f^(2m+1) u^(j+1), hf = u + Σ hair[m][j] f^(2m+2) u^(j+1)."""
    wind, hair = coefficients["wind"], coefficients["hair"]

    def curve(f, u):
        w = sum(wind[m][j] * f ** (2 * m + 1) * u ** (j + 1) for m in range(len(wind)) for j in range(len(wind[m])))
        h = u + sum(hair[m][j] * f ** (2 * m + 2) * u ** (j + 1) for m in range(len(hair)) for j in range(len(hair[m])))
        return (w, h)

    return (lambda f: curve(f, 1.0)), curve


def test_keys_and_acceptance(printed):
    result, _ = printed
    for name in ("thesis", "refit", "better"):
        assert set(ERROR_KEYS) | {"coefficients"} <= set(result[name])
    assert result["thesis"]["coefficients"] == {"a": 0.861986, "b": 0.176676, "c": 0.04743, "d": 0.36726}
    assert result["refit"]["solver"]["result"] == "successful"
    assert result["better"]["family"] == "poly"
    thesis = result["thesis"]["max_endpoint_error"]
    assert result["refit"]["max_endpoint_error"] <= 0.5 * thesis
    assert result["better"]["max_endpoint_error"] <= thesis / 20
    grid = result["grid"]
    assert len(grid["force"]) >= 11 and grid["force"][0] == 0.0 and grid["force"][-1] == 1.0
    for name in ("summation", "thesis", "refit", "better"):
        assert np.shape(grid[name]) == (len(grid["force"]), 2)


def test_every_printed_number_matches_a_float64_loop(printed):
    result, _ = printed
    base, samples = result["index_base"], result["samples"]
    forces = np.linspace(0.0, 1.0, samples)
    families = {
        "thesis": quadratic(result["thesis"]["coefficients"]),
        "refit": quadratic(result["refit"]["coefficients"]),
        "better": polynomial(result["better"]["coefficients"]),
    }
    grid = result["grid"]
    for row, force in enumerate(grid["force"]):
        np.testing.assert_allclose(grid["summation"][row], loop_summation(force, SHELLS, base)[-1], atol=1e-6)
        for name, (tip, _) in families.items():
            np.testing.assert_allclose(grid[name][row], tip(force), atol=2e-6)
    for name, (tip, curve) in families.items():
        ends, curves, lengths = loop_errors(tip, curve, SHELLS, base, forces)
        expected = (ends.max(), math.sqrt(np.mean(ends**2)), curves.max(), lengths.max())
        np.testing.assert_allclose([result[name][key] for key in ERROR_KEYS], expected, atol=3e-6, err_msg=name)


def test_human_table_shows_every_family(printed, capsys):
    from furfit._cli._bend import _print_table

    result, _ = printed
    _print_table(result)
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in lines[2:5]] == ["thesis", "refit", "better"]
    assert f"{result['thesis']['max_endpoint_error']:.3g}" in lines[2]


def test_plot_is_a_png_and_nothing_else_was_left(printed):
    _, plot = printed
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in plot.parent.iterdir()] == [plot.name]


def test_exact_family_and_bad_input(tmp_path):
    code, out, err = run_cli("--family", "exact", "--json")
    assert code == 0, err
    result = json.loads(out)
    assert result["better"]["coefficients"] == {"shells": 16.0, "index_base": 1.0}
    assert all(result["better"][key] < 1e-6 for key in ERROR_KEYS)

    missing = tmp_path / "no-such-folder" / "bend.png"
    code, out, err = run_cli("--plot", str(missing))
    assert code == 2 and "does not exist" in err and out == ""
    assert not missing.parent.exists()
    code, _, err = run_cli("--range", "0.8", "0.2")
    assert code == 2 and "LO < HI" in err and err.count("\n") == 1
    code, out, err = run_cli("--index-base", "2")
    assert code == 2 and out == "" and err.count("\n") == 1
