"""The gallery and benchmark scripts (``bench/make_gallery.py``, ``bench/run_benchmarks.py``):
argument checks, dry runs, the page writers and the keep-what-was-there rules, with
``furfit`` itself replaced by a fake so that nothing slow runs."""

from __future__ import annotations

import importlib.util
import json
import sys

import pytest

from conftest import REPO

MACHINE = {"date": "2000-01-01 00:00 UTC", "cores": 2, "cpu": "Test CPU", "gl_renderer": "test GL", "python": "3.11", "commit": "abc1234", "load_average": [1.0, 2.0, 3.0]}


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, REPO / "bench" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up while it executes
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def gallery():
    return _load("make_gallery")


@pytest.fixture(scope="module")
def benchmarks():
    return _load("run_benchmarks")


def _fake_furfit(runner, calls, results):
    """A stand-in for ``_runner.run_furfit``: records argv, writes a PNG where a command
    would write one, returns ``results[command]`` (a failure when it is an exception)."""

    def run(argv, *, timeout, env=None):
        from PIL import Image

        calls.append(list(argv))
        for flag in ("--plot", "--sheet", "-o"):
            if flag in argv and argv[argv.index(flag) + 1].endswith(".png"):
                Image.new("RGB", (8, 8), "red").save(argv[argv.index(flag) + 1])
        result = results.get(argv[0], {})
        if isinstance(result, Exception):
            return runner.Outcome(argv, 2, 0.1, None, str(result))
        return runner.Outcome(argv, 0, 0.1, result, None)

    return run


# ---------------------------------------------------------------------- make_gallery


def test_gallery_dry_run_lists_every_image(gallery, tmp_path, capsys):
    assert gallery.main(["--dry-run", "--out", str(tmp_path / "g")]) == 0
    listed = capsys.readouterr().out.splitlines()
    names = [step.name for step in gallery.STEPS]
    assert len(names) == len(set(names)) == len(listed)
    assert {"typeset-sheet.png", "presets.png", "bend.png", "creature-checker.png", "bunny.png", "wind.png", "turntable.gif"} <= set(names)
    assert {f"fit-{photo}.png" for photo in gallery.PHOTOS} <= set(names)
    assert all(line.startswith(str(tmp_path / "g")) for line in listed)
    assert not (tmp_path / "g").exists()  # a dry run writes nothing


def test_gallery_refuses_quick_images_in_the_docs(gallery, capsys):
    with pytest.raises(SystemExit) as exit_:
        gallery.parse_args(["--quick"])
    assert exit_.value.code == 2
    assert "--quick" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        gallery.parse_args(["--only", "no-such.png"])


def test_gallery_run_records_commands_and_keeps_notes(gallery, monkeypatch, tmp_path):
    calls = []
    bend = {"shells": 16, "index_base": 1, **{name: {"max_endpoint_error": e} for name, e in (("thesis", 0.02654), ("refit", 0.0112), ("better", 9.2e-5))}}
    monkeypatch.setattr(gallery, "run_furfit", _fake_furfit(sys.modules["_runner"], calls, {"bend": bend}))
    monkeypatch.setattr(gallery, "machine", lambda renderer=None: dict(MACHINE, gl_renderer=renderer))
    out, doc = tmp_path / "g", tmp_path / "g.md"
    assert gallery.main(["--only", "bend.png", "--out", str(out)]) == 0
    assert calls == [["bend", "--plot", str((out / "bend.png").resolve())]]
    text = doc.read_text()
    assert "![" in text and "(g/bend.png)" in text
    assert "furfit bend --plot" in text and "thesis 0.027, refit 0.011, better 9.2e-05" in text
    assert "_Not generated yet._" in text  # the images not asked for

    # A person's note survives the next run; a failing command is reported, not raised.
    doc.write_text(text.replace("_What this image shows right and wrong: not yet looked at._", "Curves look right.", 1))
    monkeypatch.setattr(gallery, "run_furfit", _fake_furfit(sys.modules["_runner"], calls, {"bend": RuntimeError("bend broke")}))
    assert gallery.main(["--only", "bend.png", "--out", str(out)]) == 1
    text = doc.read_text()
    assert "Curves look right." in text
    assert "bend broke" in text
    assert json.loads((out / "gallery.json").read_text())["images"]["bend.png"]["error"].endswith("bend broke")


def test_gallery_budget_shrinks_big_pngs(gallery, tmp_path):
    import numpy as np
    from PIL import Image

    rng = np.random.default_rng(0)
    ramp = np.linspace(0, 200, 600)[None, :, None] + np.linspace(0, 50, 600)[:, None, None]
    image = np.clip(ramp + rng.integers(0, 6, (600, 600, 3)), 0, 255).astype(np.uint8)
    path = tmp_path / "big.png"
    Image.fromarray(image).save(path)
    assert path.stat().st_size > gallery.PNG_BUDGET
    assert gallery.within_budget(path) is not None
    assert path.stat().st_size <= gallery.PNG_BUDGET
    assert Image.open(path).size == (600, 600)
    assert gallery.within_budget(path) is None  # already small: left alone


# ---------------------------------------------------------------------- run_benchmarks


def test_benchmarks_dry_run_and_bad_arguments(benchmarks, capsys):
    assert benchmarks.main(["--dry-run", "--args", "fit=--targets 3", "--timeout", "fit=5"]) == 0
    out = capsys.readouterr().out
    for name in ("generate", "prepare", "soft", "fit", "viewer"):
        assert f"furfit bench {name}" in out
    assert "furfit bench fit --targets 3 --json  (timeout 5 s)" in out
    assert "bend --index-base 1" in out and "bend --index-base 0" in out
    for bad in (["--only", "nope"], ["--args", "nope=1"], ["--timeout", "fit=soon"], ["--from-json", "fit=/no/such.json"]):
        with pytest.raises(SystemExit) as exit_:
            benchmarks.parse_args(bad)
        assert exit_.value.code == 2


GENERATE = {
    "first_call_seconds": 2.0,
    "repeats": 5,
    "note": "a note",
    "rows": [{"density": 0.8, "thickness": 0.2, "curliness": 0.2, "seconds": 0.1, "cpu_seconds": 0.05, "fast_seconds": 0.09, "thin_seconds": 0.2, "encode_seconds": 0.1,
              "hairs_placed": 1032, "hairs_dropped": 0, "thesis_fast_seconds": 1.987, "thesis_complete_seconds": 378}],
}  # fmt: skip
BEND = {
    "shells": 16, "index_base": 1, "fit": "endpoint", "family": "poly", "fit_range": [0.0, 1.0], "samples": 101,
    "thesis": {"coefficients": {"a": 0.861986, "b": 0.176676, "c": 0.04743, "d": 0.36726}, "max_endpoint_error": 0.0265, "rms_endpoint_error": 0.0103, "max_curve_error": 0.0663, "max_length_error": 0.0078},
    "refit": {"coefficients": {"a": 0.8982, "b": 0.2222, "c": 0.0318, "d": 0.3705}, "max_endpoint_error": 0.0112, "rms_endpoint_error": 0.0045, "max_curve_error": 0.0649, "max_length_error": 0.0018},
    "better": {"family": "poly", "coefficients": {"wind": [[0.0] * 4] * 3, "hair": [[0.0] * 4] * 3}, "max_endpoint_error": 9.2e-5, "rms_endpoint_error": 3.7e-5, "max_curve_error": 1.3e-4, "max_length_error": 5.9e-5},
}  # fmt: skip


SOFT = {
    "settings": {"size": 256}, "image": [128, 128], "mode": "soft", "sigma": 0.1, "collisions": True, "device": "cpu:0", "peak_mb": 790.0, "seeds": 8, "statistics": 109,
    "seconds_value_and_grad": 0.24, "min_seconds_value_and_grad": 0.233, "compile_seconds": 0.96, "xla_temp_mb": 210.0,
    "bias_mean_z": 0.0476, "bias_max_z": 0.441, "worst_statistics": [{"statistic": "luminance.q05", "mean_abs_z": 0.118, "max_abs_z": 0.441}],
    "table": [
        {"density": 0.8, "thickness": 0.3, "curliness": 0.3, "mean_abs_z": 0.0597, "max_abs_z": 0.441, "worst_statistic": "luminance.q05", "pixel_difference": 0.02, "bare_skin": False},
        {"density": 0.2, "thickness": 0.2, "curliness": 0.2, "mean_abs_z": None, "max_abs_z": None, "worst_statistic": None, "pixel_difference": 0.01, "bare_skin": True},
    ],
}  # fmt: skip


def test_benchmark_tables_put_the_thesis_beside_ours(benchmarks):
    generate = "\n".join(benchmarks.format_generate(GENERATE))
    assert "| 0.8, 0.2, 0.2 | 0.1 | 0.05 | 0.09 | 0.2 | 0.1 | 1032/0 | 1.99 | 378 | 3,780× |" in generate
    bend = "\n".join(benchmarks.format_bend({"1": BEND}))
    assert "| thesis (eqs. 3.14/3.15) | 0.8620, 0.1767, 0.0474, 0.3673 | 0.0265 |" in bend
    assert "| better (poly) | poly: 24 numbers | 9.2e-05 |" in bend
    soft = "\n".join(benchmarks.format_soft(SOFT))
    assert "| value and gradient of a mean-squared render | 0.24 | 0.233 | 0.96 | 210 |" in soft
    assert "| 0.2, 0.2, 0.2 | — | — | — | 0.01 | bare skin (no hair drawn) |" in soft
    assert "mean |z| 0.0476, max |z| 0.441 over the points with fur" in soft


def test_benchmarks_run_keeps_other_sections_and_reports_failures(benchmarks, monkeypatch, tmp_path):
    calls = []
    monkeypatch.setattr(benchmarks, "machine", lambda renderer=None: dict(MACHINE))
    monkeypatch.setattr(benchmarks, "run_furfit", _fake_furfit(sys.modules["_runner"], calls, {"bench": GENERATE, "bend": BEND}))
    page = tmp_path / "b.md"
    assert benchmarks.main(["--only", "generate", "bend", "--out", str(page)]) == 0
    assert calls == [["bench", "generate"], ["bend", "--index-base", "1"], ["bend", "--index-base", "0"]]
    text = page.read_text()
    assert "furfit bench generate --json" in text and "Test CPU" in text and "378" in text
    assert "<!-- bench:bend -->" in text and "i = 1..N" in text

    # A later run of another bench keeps these sections; its failure is reported in its own.
    monkeypatch.setattr(benchmarks, "run_furfit", _fake_furfit(sys.modules["_runner"], calls, {"bench": RuntimeError("viewer: no GL")}))
    assert benchmarks.main(["--only", "viewer", "--out", str(page)]) == 1
    text = page.read_text()
    assert "378" in text and "<!-- bench:bend -->" in text
    assert "**Failed: viewer: no GL.**" in text
    assert text.index("bench:generate") < text.index("bench:viewer") < text.index("bench:bend")  # the page's order


def test_benchmarks_from_json_and_unknown_layouts(benchmarks, monkeypatch, tmp_path):
    saved = tmp_path / "fit.json"
    saved.write_text(json.dumps({"something": "else"}))
    monkeypatch.setattr(benchmarks, "machine", lambda renderer=None: dict(MACHINE))
    monkeypatch.setattr(benchmarks, "run_furfit", _fake_furfit(sys.modules["_runner"], [], {}))
    page = tmp_path / "b.md"
    assert benchmarks.main(["--only", "prepare", "--from-json", f"fit={saved}", "--out", str(page)]) == 0  # prepare's fake JSON has no rows
    text = page.read_text()
    assert f"From a result saved earlier, `{saved}`" in text
    assert text.count("raw JSON below") == 2 and '"something": "else"' in text
    # A bench given by --from-json is not also run, even when --only names it.
    calls = []
    monkeypatch.setattr(benchmarks, "run_furfit", _fake_furfit(sys.modules["_runner"], calls, {}))
    assert benchmarks.main(["--only", "fit", "--from-json", f"fit={saved}", "--out", str(page)]) == 0
    assert calls == [] and f"From a result saved earlier, `{saved}`" in page.read_text()


def test_gallery_fit_caption_gives_the_fitted_numbers(gallery):
    entry = gallery.JUDGED_PHOTOS[0]
    coat = {"root_colour": [0.3, 0.2, 0.1], "tip_colour": [0.9, 0.8, 0.7], "brightness_spread": 0.4, "length_mean": 0.5, "length_spread": 0.3}
    caption = gallery._fit_caption({"density": 0.5, "thickness": 0.25, "curliness": 0.125, "loss": 1.5, "result": "successful", "seconds": 42.4, "values": {"coat": coat}}, entry)
    assert "density 0.500, thickness 0.250, curliness 0.125; loss 1.5; successful; coat: root (0.30, 0.20, 0.10), tip (0.90, 0.80, 0.70), brightness spread 0.40, lengths 0.50 ± 0.30 of the stack; 42 s." in caption
    assert gallery._fit_caption({}, entry) == f"Crop {entry.box} of skimage.data.{entry.source}(), neighbour {entry.neighbour}."  # nothing known: nothing claimed


def test_runner_reports_a_failing_command_in_one_line(gallery):
    runner = sys.modules["_runner"]
    outcome = runner.run_furfit(["generate", "--density", "2", "-o", "never.fts"], timeout=60)
    assert not outcome.ok and outcome.returncode == 2
    assert "--density" in outcome.error and "\n" not in outcome.error
    assert not (REPO / "never.fts").exists()
    assert runner.shown(["render", "/tmp/x y/a.fo"], {"/tmp/x y": "work"}) == "furfit render 'work/a.fo'"


def test_profile_fit_times_stages_and_passes_results_through(monkeypatch):
    """bench/profile_fit.py's timer: each wrapped call is counted and timed, its result
    returned unchanged; instrument wraps the fitter's compiled steps of every problem."""
    profile = _load("profile_fit")
    timer = profile.StageTimer()
    double = timer.wrap("double", lambda x: 2 * x)
    assert double(3) == 6 and double(4) == 8
    assert timer.calls["double"] == 2 and timer.seconds["double"] >= 0
    assert list(timer.table()) == ["double"]
    from furfit.fit import _fit, _problem
    from furfit.render import PatchView

    for module in profile.fitter_modules():
        for name in ("compiled_steps", *profile.TIMED_FUNCTIONS):
            if hasattr(module, name):
                monkeypatch.setattr(module, name, getattr(module, name))  # restored after the test
    timer.clear()
    profile.instrument(timer)
    assert _fit.refine_rounds.__name__ == "timed" and _fit.compiled_steps is _problem.compiled_steps
    problem = _problem.Problem(shape=(16, 16), free=("density",), views=(PatchView(height=16, width=16),))
    steps = _fit.compiled_steps(problem)
    assert set(steps._fields) == {"image_stats", "screen", "placed", "refine", "residuals", "render", "samples", "residual_curve"}
    assert steps.image_stats.__name__ == "timed"


def test_curl_training_samples_compares_the_three_kinds_of_training(monkeypatch, capsys):
    """bench/curl_training_samples.py, on tiny settings and views: one test error per kind
    of training sample, each between 0 and 1, beside the leave-one-out and prior errors."""
    from furfit.model import GeneratorSettings
    from furfit.render import PatchView

    script = _load("curl_training_samples")
    monkeypatch.setattr(script, "SETTINGS", GeneratorSettings(size=64, max_hairs=150, shells=8, thin_hairs=True))
    monkeypatch.setattr(script, "VIEWS", (PatchView(height=24, width=24, pixels_per_texel=0.4), PatchView(height=24, width=24, pixels_per_texel=0.4, view_elevation=0.0)))
    assert script.main(["0.6", "0.6", "--samples", "6", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["trained_on"]) == {"gl", "soft", "soft without collisions"}
    assert all(0.0 <= v <= 1.0 for v in out["trained_on"].values()) and 0.0 < out["prior_mae"] <= 0.5
    assert out["samples"] == 6 and set(out["seconds_per_sample"]) == set(out["trained_on"])
