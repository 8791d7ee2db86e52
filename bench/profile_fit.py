"""Where a photo fit's time goes: fit a bundled crop several times in one process and print
the seconds spent in each stage, then the parts of one solver Jacobian.

    python bench/profile_fit.py [--photo chelsea-crown | --image PATH] [--reps 3] [--json] [FIT OPTION=VALUE ...]

Stages are the fitter's compiled steps (``screen``, ``refine``, ``image_stats``,
``samples``, …) and its discrete + GL work (``gl_renders``: the generator and GL, for
the corrections), each timed to completion (``block_until_ready``); a stage that calls
others (``refine_rounds``, ``regress_curliness``: its ``samples`` and the collision outcomes)
includes their time. The first repetition includes tracing and
compilation (or loading the compilation cache and the exported steps); each repetition
also reports what it compiled (``CompileCount``: compiles not in the cache, cache loads,
seconds tracing and lowering). Fit options go to ``fit_photo``, e.g.
``curl_samples=16 starts=1``.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import time
from pathlib import Path

sys.path[:0] = [str(Path(__file__).resolve().parent), str(Path(__file__).resolve().parent.parent)]

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import furfit.fit  # noqa: E402
from furfit._cli._fit import enable_compilation_cache  # noqa: E402
from furfit.fit import _problem  # noqa: E402

#: Functions of the fitter's modules timed besides its compiled steps.
TIMED_FUNCTIONS = ("screen_starts", "refine_rounds", "regress_curliness", "gl_renders", "solve_exposure", "amortised_points", "features", "gauss_newton", "fit_coat", "collision_outcomes", "statistic_scales", "stroke_orientation")


def fitter_modules() -> list:
    """The modules of ``furfit.fit`` (each may hold its own reference to a timed function)."""
    return [module for name, module in sorted(sys.modules.items()) if name.startswith("furfit.fit._")]


class StageTimer:
    """Accumulates seconds and calls per stage of functions wrapped by :meth:`wrap`."""

    def __init__(self):
        self.seconds = collections.defaultdict(float)
        self.calls = collections.Counter()

    def wrap(self, name, function):
        def timed(*args, **kwargs):
            start = time.perf_counter()
            result = jax.block_until_ready(function(*args, **kwargs))
            self.seconds[name] += time.perf_counter() - start
            self.calls[name] += 1
            return result

        return timed

    def table(self) -> dict:
        return {name: {"seconds": round(self.seconds[name], 3), "calls": self.calls[name]} for name in sorted(self.seconds, key=self.seconds.get, reverse=True)}

    def clear(self):
        self.seconds.clear()
        self.calls.clear()


def instrument(timer: StageTimer) -> None:
    """Time every compiled step of every problem and :data:`TIMED_FUNCTIONS`."""
    compiled = _problem.compiled_steps

    def timed_compiled(problem):
        steps = compiled(problem)
        return steps._replace(**{name: timer.wrap(name, getattr(steps, name)) for name in steps._fields})

    wrapped = {"compiled_steps": timed_compiled}
    for module in fitter_modules():
        for name in TIMED_FUNCTIONS:
            if hasattr(module, name):
                wrapped.setdefault(name, timer.wrap(name, getattr(module, name)))
    for module in fitter_modules():
        for name, function in wrapped.items():
            if hasattr(module, name):
                setattr(module, name, function)


def jacobian_parts(result: furfit.fit.FitResult, repeats: int = 5) -> dict:
    """Milliseconds of one residual evaluation and its forward-mode Jacobian, and of the
    soft render's Jacobian split into the maps (their fur-parameter columns) and the
    drawing of fixed maps, at the fit."""
    problem, full, base = result.problem, jnp.asarray(result.full), jnp.asarray(result.base.vector())
    args = (result.key, jnp.asarray(result.target), jnp.asarray(result.scales), full, base, jnp.asarray(result.offset), jnp.asarray(result.whiten))
    pool = problem.pool_keys(result.key)[0]
    x = jnp.asarray(result.x)
    params, views, weights = problem.scenes(problem.values(x, full), base)
    maps = _problem.shell_maps(pool, params, problem.settings, None, varying=problem.varying_fur)

    def draw_fixed_maps(x):
        _, views, weights = problem.scenes(problem.values(x, full), base)
        return _problem.render_maps(maps, _problem.supersampled(views[0], problem.supersample), weights, problem.bend)

    def maps_of(x):
        return _problem.shell_maps(pool, problem.scenes(problem.values(x, full), base)[0], problem.settings, None, varying=problem.varying_fur)

    parts = {
        "residuals": lambda x: problem.residuals(x, args),
        "residuals_jacobian": jax.jacfwd(lambda x: problem.residuals(x, args)),
        "maps": maps_of,
        "maps_jacobian": jax.jacfwd(maps_of),
        "draw_fixed_maps": draw_fixed_maps,
        "draw_fixed_maps_jacobian": jax.jacfwd(draw_fixed_maps),
    }
    out = {}
    for name, function in parts.items():
        function = jax.jit(function)
        jax.block_until_ready(function(x))
        start = time.perf_counter()
        for _ in range(repeats):
            jax.block_until_ready(function(x))
        out[name] = round(1000 * (time.perf_counter() - start) / repeats, 1)
    return {"free": list(problem.free), "milliseconds": out}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--photo", default=furfit.fit.BUNDLED_PHOTOS[0], choices=furfit.fit.BUNDLED_PHOTOS)
    parser.add_argument("--image", type=Path, default=None, help="fit this image file instead of a bundled photo (e.g. a `furfit bench cli` crop)")
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("options", nargs="*", metavar="OPTION=VALUE", help="fit options (integers, true/false or words), e.g. curl_samples=16 start=screen coat=false")
    args = parser.parse_args(argv)
    options = {}
    for item in args.options:
        name, _, value = item.partition("=")
        options[name] = int(value) if value.lstrip("-").isdigit() else {"true": True, "false": False}.get(value.lower(), value)
    enable_compilation_cache()
    timer = StageTimer()
    instrument(timer)
    reps = []
    for rep in range(args.reps):
        timer.clear()
        start, cpu = time.perf_counter(), time.process_time()
        with furfit.fit.CompileCount() as compiles:
            result = furfit.fit.fit_photo(furfit.fit.bundled_photo(args.photo) if args.image is None else args.image, key=jax.random.key(0), **options)
        reps.append({
            "seconds": round(time.perf_counter() - start, 2), "cpu_seconds": round(time.process_time() - cpu, 2), "loss": result.loss,
            "fur": {name: result.values[name] for name in furfit.fit.FUR}, "compilation": compiles.as_dict(), "stages": timer.table(),
        })  # fmt: skip
        if not args.json:
            c = reps[-1]["compilation"]
            print(f"rep {rep}: {reps[-1]['seconds']:.1f} s ({reps[-1]['cpu_seconds']:.1f} s CPU), loss {result.loss:.2f}; "
                  f"{c['cache_misses']} compiles not in the cache, {c['cache_hits']} loaded, tracing {c['trace_seconds']:.1f} s, lowering {c['lower_seconds']:.1f} s")
            for name, row in reps[-1]["stages"].items():
                print(f"    {name:20s} {row['seconds']:7.2f} s  ({row['calls']} calls)")
    jacobian = jacobian_parts(result)
    if args.json:
        print(json.dumps({"photo": args.photo if args.image is None else str(args.image), "options": options, "reps": reps, "jacobian": jacobian}, indent=1))
    else:
        print("one solver step's parts at the fit (ms):", jacobian["milliseconds"], "free:", ", ".join(jacobian["free"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
