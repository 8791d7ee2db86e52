"""The fit's compiled steps kept between processes (furfit.fit._exported): exported once per
signature, loaded by a later process, and what a process compiles counted."""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from furfit.fit import _exported
from furfit.fit._exported import CompileCount, PersistentStep


def _solve(a, b):
    # a QR solve: lowers to LAPACK custom calls, which export checks by default
    q, r = jnp.linalg.qr(a)
    return jax.scipy.linalg.solve_triangular(r, q.T @ b)


@pytest.fixture
def folder(tmp_path, monkeypatch):
    monkeypatch.setattr(_exported, "export_folder", lambda: tmp_path / _exported.FOLDER)
    return tmp_path / _exported.FOLDER


def test_a_step_is_exported_once_and_loaded_by_a_new_one(folder):
    a = jnp.asarray(np.random.default_rng(0).normal(size=(5, 3)), jnp.float32)
    b = jnp.arange(5.0, dtype=jnp.float32)
    first = PersistentStep("solve", _solve, "test")
    expected = np.asarray(_solve(a, b))
    np.testing.assert_allclose(np.asarray(first(a, b)), expected, rtol=1e-5)
    assert list(first.sources.values()) == ["exported"]
    assert len(list(folder.rglob("*.jaxexport"))) == 1
    again = PersistentStep("solve", _solve, "test")  # as a new process would make it
    np.testing.assert_allclose(np.asarray(again(a, b)), expected, rtol=1e-5)
    assert list(again.sources.values()) == ["loaded"]
    # A new signature or identity is a new export, not a wrong reuse.
    other = PersistentStep("solve", _solve, "another problem")
    other(a, b)
    again(a[:4], b[:4])
    assert list(other.sources.values()) == ["exported"] and sorted(again.sources.values()) == ["exported", "loaded"]
    assert len(list(folder.rglob("*.jaxexport"))) == 3


def test_a_prefetched_step_is_ready_before_its_first_call(folder):
    """A new process's step loads and compiles what an earlier one exported on the
    prefetch thread: its first call then compiles nothing and gives the same numbers."""
    a = jnp.asarray(np.random.default_rng(1).normal(size=(5, 3)), jnp.float32)
    b = jnp.arange(5.0, dtype=jnp.float32)
    expected = np.asarray(PersistentStep("solve", _solve, "prefetch")(a, b))
    again = PersistentStep("solve", _solve, "prefetch")  # as a new process would make it
    thread = _exported.prefetch([again])
    thread.join()
    assert list(again.sources.values()) == ["prefetched"]
    with CompileCount() as count:
        np.testing.assert_array_equal(np.asarray(again(a, b)), expected)
    assert count.counts["compile_or_load_seconds"] == 0.0 and count.counts["cache_hits"] == 0
    other = PersistentStep("solve", _solve, "another identity")
    other.prefetch()
    assert not other.sources  # nothing exported under its identity


def test_a_call_waits_for_the_prefetch_of_its_signature(folder, monkeypatch):
    """A call that arrives while the prefetch thread loads its signature waits for that
    load instead of loading the step a second time."""
    import threading

    a = jnp.ones((4, 3), jnp.float32)
    b = jnp.ones(4, jnp.float32)
    PersistentStep("solve", _solve, "wait")(a, b)
    again = PersistentStep("solve", _solve, "wait")
    started, release = threading.Event(), threading.Event()
    compiled = again._compiled

    def slow(*args):
        started.set()
        release.wait()
        return compiled(*args)

    monkeypatch.setattr(again, "_compiled", slow)
    thread = _exported.prefetch([again])
    started.wait()
    made = []
    monkeypatch.setattr(again, "_step", lambda *args: made.append(args))
    caller = threading.Thread(target=lambda: made.append(again(a, b)))
    caller.start()
    caller.join(timeout=0.5)
    assert caller.is_alive()  # waiting for the prefetch, not loading the step itself
    release.set()
    caller.join()
    thread.join()
    assert list(again.sources.values()) == ["prefetched"]
    assert len(made) == 1 and isinstance(made[0], jax.Array)  # the call's result, no load of its own


def test_a_step_takes_keys_numpy_arrays_and_python_numbers(folder):
    """The fit's steps take a PRNG key (an extended dtype), numpy arrays and floats."""

    def noisy(key, x, scale):
        return x * scale + jax.random.normal(key, x.shape)

    key, x = jax.random.key(3), np.linspace(0.0, 1.0, 4, dtype=np.float64)
    expected = np.asarray(noisy(key, jnp.asarray(x), 2.0))
    for made in ("exported", "loaded"):
        step = PersistentStep("noisy", noisy, "test")
        np.testing.assert_allclose(np.asarray(step(key, x, 2.0)), expected, rtol=1e-6)
        assert list(step.sources.values()) == [made]


def test_a_damaged_file_is_exported_again(folder):
    a, b = jnp.eye(3, dtype=jnp.float32), jnp.ones(3, jnp.float32)
    PersistentStep("solve", _solve, "test")(a, b)
    (path,) = folder.rglob("*.jaxexport")
    path.write_bytes(b"not an export")
    step = PersistentStep("solve", _solve, "test")
    np.testing.assert_allclose(np.asarray(step(a, b)), np.ones(3), rtol=1e-5)
    assert list(step.sources.values()) == ["exported"]


def test_without_a_cache_folder_a_step_is_plain_jit(monkeypatch):
    monkeypatch.setattr(_exported, "export_folder", lambda: None)
    step = PersistentStep("solve", _solve, "test")
    np.testing.assert_allclose(np.asarray(step(jnp.eye(2), jnp.ones(2))), np.ones(2), rtol=1e-5)
    assert step.sources == {}


def test_compile_count_sees_a_new_compilation():
    with CompileCount() as count:
        jax.jit(lambda x: jnp.sin(x) * 3.25 + 0.125)(jnp.ones(7)).block_until_ready()
    counts = count.as_dict()
    assert counts["trace_seconds"] > 0 and counts["compile_or_load_seconds"] > 0
    with CompileCount() as idle:
        pass
    assert idle.as_dict()["trace_seconds"] == 0.0


_TINY_FIT = """
import json, sys, jax, numpy as np
from furfit._cli._fit import enable_compilation_cache
enable_compilation_cache()
import furfit.fit as fit
image = np.random.default_rng(1).uniform(0.2, 0.8, size=(32, 32, 3)).astype(np.float32)
with fit.CompileCount() as count:
    result = fit.fit_photo(image, key=jax.random.key(0), fit_size=16, screen=1, starts=1, steps=1, rounds=1, curl_samples=0, correction="collisions")
import gc
from furfit.fit._exported import PersistentStep
sources = sorted(source for step in gc.get_objects() if isinstance(step, PersistentStep) for source in step.sources.values())
print(json.dumps({**count.as_dict(), "loss": result.loss, "sources": sources}))
"""


@pytest.mark.slow
def test_a_second_process_compiles_nothing_new(tmp_path):
    """A fit in a fresh process with a warm compile cache: no XLA compilation misses the
    cache and every step is loaded from its export, none traced again."""
    env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": str(tmp_path / "cache"), "PYTHONPATH": str(Path(__file__).resolve().parent.parent)}
    env.pop("FURFIT_NO_CACHE", None)
    runs = [json.loads(subprocess.run([sys.executable, "-c", _TINY_FIT], env=env, capture_output=True, text=True, check=True).stdout.splitlines()[-1]) for _ in range(2)]
    first, second = runs
    assert first["cache_misses"] > 0
    assert second["cache_misses"] == 0
    assert first["sources"] and set(first["sources"]) == {"exported"}
    assert len(second["sources"]) == len(first["sources"]) and set(second["sources"]) <= {"loaded", "prefetched"}
    assert "prefetched" in second["sources"]  # loaded on the prefetch thread before the fit called it
    assert second["loss"] == pytest.approx(first["loss"], rel=1e-5)


def test_bench_cli_reports_each_process_cpu_and_compiles(monkeypatch):
    """``furfit bench cli --json``: one row per fresh process with its wall and CPU
    seconds and the compiles its ``furfit fit --json`` reported (the processes faked)."""
    import argparse

    from furfit._cli import _fit

    calls = []

    def fake_run(command, env, capture_output, text):
        calls.append((command, env))
        misses = 40 if len(calls) == 1 else 0
        return subprocess.CompletedProcess(command, 0, json.dumps({"seconds": 3.0, "loss": 1.5, "compilation": {"cache_misses": misses, "trace_seconds": 0.5}}), "")

    monkeypatch.setattr(subprocess, "run", fake_run)
    table = _fit.run_bench_cli(argparse.Namespace(processes=3, cold=True, json=True))
    assert [command[1:4] for command, _ in calls] == [["-m", "furfit", "fit"]] * 3
    assert all(env["JAX_COMPILATION_CACHE_DIR"] == calls[0][1]["JAX_COMPILATION_CACHE_DIR"] for _, env in calls)
    assert [row["cache_misses"] for row in table["rows"]] == [40, 0, 0]
    assert all(row["cpu_seconds"] >= 0.0 and row["wall_seconds"] >= 0.0 for row in table["rows"])
    assert table["later_median_cpu_seconds"] is not None and table["cold_cache"] is True


def test_coat_colours_compile_once_for_any_hair_count():
    """A type set's coat colours (the generator's ``_coat_colours``, run on every fit's
    coat stage) are those of ``hair_colour`` for any hair count, and two counts share one
    compilation (every call has the one chunk shape ``_COLOUR_CHUNK``): eager ops on each
    photo's own hair count were compiled anew in every process (the cache misses of
    ``furfit bench cli``)."""
    from furfit.model import _generator
    from furfit.model._params import Coat, hair_colour

    coat = Coat(band_width=0.35, band_position=0.7)
    rng = np.random.default_rng(0)
    heights = np.arange(16, dtype=np.float32) / 16
    sizes = []
    for count in (527, 611):
        lengths, brightness = rng.uniform(0.1, 1.0, count).astype(np.float32), rng.uniform(0.3, 1.0, count).astype(np.float32)
        reference = _generator._byte(np.asarray(hair_colour(coat, heights[None, :] / np.maximum(lengths[:, None], 1e-6), brightness[:, None])))
        np.testing.assert_array_equal(_generator._coat_colours(coat, heights, lengths, brightness), reference)
        sizes.append(_generator._JITTED[hair_colour]._cache_size())
    assert sizes[0] == sizes[1]


def test_a_fit_command_does_not_import_trimesh():
    """``furfit fit`` reads no mesh, so the command line's held-signal imports leave trimesh
    (about a second of a fresh process) out for it, and keep it for the commands that do."""
    code = "import sys, furfit._cli as c; c._import_heavy(sys.argv[1]); print('trimesh' in sys.modules)"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parent.parent)}
    seen = {command: subprocess.run([sys.executable, "-c", code, command], env=env, capture_output=True, text=True, check=True).stdout.strip() for command in ("fit", "render")}
    assert seen == {"fit": "False", "render": "True"}
