"""``furfit bench soft``: bad options exit 2 with one line; a tiny run prints the JSON
keys the issue names."""

from __future__ import annotations

import json

import pytest

from furfit._cli import main


@pytest.mark.parametrize("options", [["--seeds", "1"], ["--sigma", "2"], ["--grid", "huge"], ["--mode", "hard"]])
def test_bad_options_exit_2(options, capsys):
    assert main(["bench", "soft", *options]) == 2
    assert capsys.readouterr().err.count("\n") == 1


@pytest.mark.slow
def test_tiny_bench_reports_speed_and_bias(capsys):
    code = main(["bench", "soft", "--json", "--size", "32", "--image", "16", "--shells", "4", "--hairs", "40", "--repeats", "1", "--seeds", "2"])
    assert code == 0
    result = json.loads(capsys.readouterr().out)
    for key in ("bias_max_z", "bias_mean_z", "seconds_value_and_grad", "compile_seconds", "peak_mb", "table"):
        assert key in result
    assert result["seconds_value_and_grad"] > 0 and result["compile_seconds"] > 0 and len(result["table"]) == 8
