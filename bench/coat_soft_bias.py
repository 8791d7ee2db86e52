"""The soft twin's bias with a coat (issue 18): ``measure_bias`` (furfit/render/_soft_bias.py,
as ``furfit bench soft`` runs it) on a grid that includes the coat's values — two coats
(long lying guard hairs with and without an undercoat, banding and brightness spread; the
banded one gathered into locks, ``Coat.clumping``) at the corners of (density, thickness) —
against the targets max |z| <= 2, mean |z| <= 0.5.

    python bench/coat_soft_bias.py [--seeds N] [--coats NAME ...] [--json OUT.json]
    python bench/coat_soft_bias.py --maps [--coats NAME ...]

``--maps``: which of the soft maps makes the bias, at the dense point (0.9, 0.4, 0.6), seeds
0-2: the luminance standard deviation of the GL render, of the soft render on the
straight-through maps, on the soft maps, and on the soft maps with each one replaced by its
straight-through twin (the same placement).

Small maps (64 x 64, 300 hairs, 16 shells) so that it runs on a shared CPU in minutes.
"""

from __future__ import annotations

import argparse
import json
import time

import jax.numpy as jnp

from furfit.model import Coat, FurParams, GeneratorSettings
from furfit.render import PatchView
from furfit.validate._soft_bias import bias_report, measure_bias

COATS = {
    "long-banded": Coat(length_mean=0.6, length_spread=0.35, root_colour=(0.5, 0.35, 0.25), tip_colour=(0.9, 0.8, 0.6),
                        band_colour=(0.3, 0.2, 0.12), band_position=0.65, band_width=0.3, brightness_spread=0.3, skin_cover=1.0),
    "undercoat": Coat(length_mean=0.45, length_spread=0.3, undercoat_density=0.6, undercoat_hairs=600, undercoat_thickness=0.3,
                      undercoat_length=0.3, root_colour=(0.4, 0.3, 0.25), tip_colour=(0.8, 0.7, 0.55), brightness_spread=0.2, skin_cover=0.6),
}  # fmt: skip
#: The coat stage's locks (k 0.9, one guide for every 10 guard hairs, as its 150 for 1500) on the banded coat.
COATS["long-banded-locks"] = Coat(**{**COATS["long-banded"].as_dict(), "clumping": 0.9, "clump_guides": 30})
POINTS = ((0.4, 0.4, 0.3), (0.9, 0.4, 0.6), (0.4, 0.8, 0.6), (0.9, 0.8, 0.3))
VIEW = PatchView(height=64, width=64, fur_length=30.0, comb_tilt=1.1, fur_colour=jnp.ones(3))


def which_map(settings: GeneratorSettings, seeds: int = 3, point=(0.9, 0.4, 0.6)) -> dict:
    """Mean over ``seeds`` of the luminance standard deviation of each render (see ``--maps``)."""
    import dataclasses

    import jax
    import numpy as np

    from furfit.fit._stats import LUMA
    from furfit.model import generate_typeset, place_hairs
    from furfit.render import create_context, render_patch_gl
    from furfit.render._soft import render_patch_soft, soft_shell_maps

    ctx, params, luma, out = create_context(), FurParams(*point), np.asarray(LUMA), {}
    for seed in range(seeds):
        key = jax.random.key(seed)
        placement = jax.numpy.asarray(place_hairs(key, params, settings=settings).attempt)
        straight = soft_shell_maps(key, params, settings=settings, mode="straight_through", placement=placement)
        soft = soft_shell_maps(key, params, settings=settings, mode="soft", placement=placement)
        renders = {"gl": render_patch_gl(generate_typeset(key, params, settings=settings), VIEW, ctx=ctx), "straight_through": render_patch_soft(straight, VIEW), "soft": render_patch_soft(soft, VIEW)}
        for name in ("alpha", "variance", "dominance", "normals", "colours"):
            renders[f"soft, straight {name}"] = render_patch_soft(dataclasses.replace(soft, **{name: getattr(straight, name)}), VIEW)
        for name, image in renders.items():
            out[name] = out.get(name, 0.0) + float((np.asarray(image) @ luma).std()) / seeds
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=6)
    parser.add_argument("--coats", nargs="*", choices=tuple(COATS), default=tuple(COATS))
    parser.add_argument("--json", default=None)
    parser.add_argument("--maps", action="store_true", help="which soft map makes the bias (see the docstring)")
    args = parser.parse_args()
    if args.maps:
        for name in args.coats:
            stds = which_map(GeneratorSettings(shells=16, size=64, max_hairs=300, coat=COATS[name]))
            print(name, json.dumps({k: round(v, 5) for k, v in stds.items()}), flush=True)
        return
    out = {"seeds": args.seeds, "points": POINTS, "coats": {}}
    for name in args.coats:
        coat = COATS[name]
        settings = GeneratorSettings(shells=16, size=64, max_hairs=300, coat=coat)
        start = time.perf_counter()
        rows, names = measure_bias(POINTS, seeds=args.seeds, settings=settings, view=VIEW)
        report = bias_report(rows, names)
        out["coats"][name] = {"coat": coat.as_dict(), "bias_max_z": report["bias_max_z"], "bias_mean_z": report["bias_mean_z"],
                              "table": report["table"], "worst_statistics": report["worst_statistics"], "seconds": time.perf_counter() - start}  # fmt: skip
        print(f"{name}: max |z| {report['bias_max_z']:.2f}, mean |z| {report['bias_mean_z']:.2f} ({time.perf_counter() - start:.0f} s)", flush=True)
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(out, handle, indent=1)


if __name__ == "__main__":
    main()
