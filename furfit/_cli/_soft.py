"""``furfit bench soft``: the soft-shell renderer's speed (value and gradient with respect
to every parameter, compile time, peak memory) and its bias against the discrete
generator + GL renderer (issue 5; ``docs/soft-renderer.md``)."""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import time

from ._common import add_command, number


def add_bench(bench_subparsers) -> None:
    parser = add_command(
        bench_subparsers,
        "soft",
        run_bench,
        help="time the soft renderer's value and gradient and measure its bias against generator + GL",
    )
    parser.add_argument("--seeds", type=number(2, 1000, int), default=8, metavar="N", help="seeds a side per grid point (default 8)")
    parser.add_argument("--grid", choices=("small", "full"), default="small", help="small: the 8 corners of [0.3, 0.8]³; full: 27 points over [0.2, 0.9]³")
    parser.add_argument("--mode", choices=("soft", "straight_through"), default="soft", help="the soft renderer's mode (default soft)")
    parser.add_argument("--sigma", type=number(1e-3, 1.0), default=None, metavar="TEXELS", help="jitter width σ (default: the renderer's)")
    parser.add_argument("--no-collisions", action="store_true", help="leave collisions out of the soft side (no placement from the generator)")
    parser.add_argument("--compare-collisions", action="store_true", help="also measure the bias without collisions")
    parser.add_argument("--independent", action="store_true", help="soft seeds independent of the GL seeds (default: the same keys)")
    parser.add_argument("--null", action="store_true", help="calibration: GL renders of independent seeds in the soft renderer's place (what seed noise alone gives)")
    parser.add_argument("--repeats", type=number(1, 1000, int), default=10, metavar="N", help="timed value-and-gradient runs; the median is reported (default 10)")
    parser.add_argument("--size", type=number(16, 4096, int), default=256, metavar="PX", help="shell map size (default 256)")
    parser.add_argument("--image", type=number(16, 2048, int), default=128, metavar="PX", help="rendered patch size (default 128)")
    parser.add_argument("--shells", type=number(2, 256, int), default=16, metavar="N", help="shells (default 16)")
    parser.add_argument("--hairs", type=number(1, 100_000, int), default=1500, metavar="N", help="max hairs mh (default 1500)")
    parser.add_argument("--skip-bias", action="store_true", help="time only")
    parser.add_argument("--skip-speed", action="store_true", help="measure the bias only")


def _setup(args):
    from ..model._params import GeneratorSettings
    from ..render._patch import PatchView
    from ..render._soft import DEFAULT_SIGMA

    settings = GeneratorSettings(shells=args.shells, size=args.size, max_hairs=args.hairs)
    view = PatchView(height=args.image, width=args.image)
    sigma = DEFAULT_SIGMA if args.sigma is None else args.sigma
    return settings, view, sigma


def _speed(args, settings, view, sigma) -> dict:
    """Median seconds of a jitted value_and_grad of the soft patch render (mean squared
    image, and the fitter's statistics) with respect to the fur parameters, every view
    number, the lighting weights and the bend, with the generator's placement."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from ..fit import image_statistics
    from ..model import THESIS_BEND, FurParams, place_hairs
    from ..render import LightingWeights, soft_render_patch

    key = jax.random.key(0)
    params = FurParams(0.8, 0.5, 0.5)
    windy = eqx.tree_at(lambda v: v.wind, view, jnp.array([0.3, 0.1, 0.0]))  # so that the bend coefficients matter
    placement = jnp.asarray(place_hairs(key, params, settings=settings).attempt)
    inputs = (params, windy, LightingWeights(), THESIS_BEND)

    def image(p, v, w, b):
        return soft_render_patch(key, p, v, settings=settings, weights=w, bend=b, mode=args.mode, sigma=sigma, placement=placement)

    def render_loss(*a):
        return jnp.mean(image(*a) ** 2)

    def statistics_loss(*a):
        return jnp.sum(image_statistics(image(*a)) ** 2)

    result = {}
    for name, loss in (("", render_loss), ("_with_statistics", statistics_loss)):
        function = jax.jit(jax.value_and_grad(loss, argnums=(0, 1, 2, 3)))
        # A cold compile: the CLI's persistent compilation cache would otherwise answer.
        cached = jax.config.jax_enable_compilation_cache
        jax.config.update("jax_enable_compilation_cache", False)
        try:
            start = time.perf_counter()
            compiled = function.lower(*inputs).compile()
            result[f"compile_seconds{name}"] = time.perf_counter() - start
        finally:
            jax.config.update("jax_enable_compilation_cache", cached)
        jax.block_until_ready(compiled(*inputs))
        times = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            jax.block_until_ready(compiled(*inputs))
            times.append(time.perf_counter() - start)
        result[f"seconds_value_and_grad{name}"] = statistics.median(times)
        result[f"min_seconds_value_and_grad{name}"] = min(times)
        memory = compiled.memory_analysis()
        if memory is not None:
            result[f"xla_temp_mb{name}"] = memory.temp_size_in_bytes / 2**20
    result["peak_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # the process's peak RSS so far
    return result


def run_bench(args: argparse.Namespace) -> dict:
    import jax

    from ..validate import FULL_GRID, SMALL_GRID, bias_report, measure_bias
    from ._common import progress

    settings, view, sigma = _setup(args)
    result = {
        "mode": args.mode,
        "sigma": sigma,
        "collisions": not args.no_collisions,
        "seeds": args.seeds,
        "independent_seeds": args.independent or args.null,
        "null": args.null,
        "settings": {"size": settings.size, "shells": settings.shells, "max_hairs": settings.max_hairs},
        "image": [view.height, view.width],
        "device": str(jax.devices()[0]),
        "load_average": os.getloadavg()[0],
    }
    if not args.skip_speed:
        result.update(_speed(args, settings, view, sigma))
    if not args.skip_bias:
        points = SMALL_GRID if args.grid == "small" else FULL_GRID
        runs = [(not args.no_collisions, "")]
        if args.compare_collisions:
            runs.append((args.no_collisions, "_without_collisions" if not args.no_collisions else "_with_collisions"))
        for collisions, suffix in runs:
            bar = lambda grid: progress(grid, total=len(grid), desc=f"bench soft{suffix.replace('_', ' ')}", enabled=not args.json)  # noqa: E731
            rows, names = measure_bias(points, seeds=args.seeds, settings=settings, view=view, mode=args.mode, sigma=sigma, collisions=collisions, independent=args.independent, null=args.null, progress=bar)
            report = bias_report(rows, names)
            result.update({f"{key}{suffix}": value for key, value in report.items()})
        result["statistics"] = len(names)
    return result
