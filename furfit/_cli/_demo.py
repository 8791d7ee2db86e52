"""``furfit demo``: the newcomer's five minutes, offline.

Fits the bundled fur photo crop, generates the fitted type set (plus a tail and an
inner-ear variant of it, like the thesis's three-type rabbit, ch. 4.1), puts them on the
bundled demo creature and opens the viewer; with no display it writes a turntable GIF and
a still PNG instead and says where.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

from ._common import add_command, number, progress


def add_parser(subparsers) -> None:
    parser = add_command(
        subparsers,
        "demo",
        run,
        help="fit the bundled fur photo, put the fur on the demo creature and show it",
        description="Fit the bundled photo crop (or --photo), make the fitted type sets, prepare the bundled "
        "demo creature and open the viewer; without a display write a turntable GIF and a still PNG.",
    )
    parser.add_argument("--out", type=Path, default=Path("furfit-demo"), metavar="DIR", help="folder for the results (default ./furfit-demo; replaced as a whole)")
    parser.add_argument("--photo", type=Path, help="fit this photo instead of the bundled crop")
    parser.add_argument("--seed", type=number(0, 2**31 - 1, int), default=0, help="seed of the fitter and of the type sets (default 0)")
    parser.add_argument("--frames", type=number(2, 720, int), default=48, help="turntable frames without a display (default 48)")
    parser.add_argument("--size", type=_size, default=(480, 360), metavar="WxH", help="turntable size in pixels (default 480x360)")
    parser.add_argument("--no-window", action="store_true", help="write the GIF and PNG even where a display exists")


def _size(text: str) -> tuple[int, int]:
    from ._render import _size as parse

    return parse(text)


def _step(message: str) -> None:
    print(f"furfit demo: {message}", file=sys.stderr, flush=True)


def variant_params(body):
    """The creature's other two fur types, derived from the fitted body fur as the thesis
    describes its rabbit (ch. 4.1): the tail "equally dense, but thinner and curlier", the
    inner ears "a less prominent hair type" (sparser and finer)."""
    from ..model import FurParams

    d, t, c = (float(body.density), float(body.thickness), float(body.curliness))
    tail = FurParams(density=d, thickness=max(t - 0.15, 0.3), curliness=min(c + 0.3, 1.0))
    ears = FurParams(density=0.5 * d, thickness=max(0.7 * t, 0.3), curliness=c)
    return tail, ears


def _fit(photo: Path | None, seed: int):
    import jax

    from ..fit import fit_default_photo, fit_photo

    bar = progress(total=1, desc="fitting")
    state = {"stage": None}

    def report(stage: str, done: int, total: int) -> None:
        if stage != state["stage"]:
            state["stage"] = stage
            bar.set_description(f"fitting: {stage}")
            bar.reset(total=max(total, 1))
        bar.n = done
        bar.refresh()

    try:
        key = jax.random.key(seed)
        if photo is None:
            return fit_default_photo(key=key, progress=report)
        return fit_photo(photo, key=key, progress=report)
    finally:
        bar.close()


def _turntable(renderer, geometry, frames: int, size: tuple[int, int]):
    from ..render import OrbitCamera

    images = []
    for index in progress(range(frames), desc="turntable frames"):
        yaw = 2.0 * math.pi * index / frames + 0.5
        renderer.camera = OrbitCamera.framing(geometry.center, geometry.radius, yaw=yaw, pitch=math.radians(15.0), distance=3.0)
        renderer.step(1.0 / 24.0)
        images.append(renderer.render_image(size))
    return images


def run(args) -> dict:
    import numpy as np

    from .._display import display_problem
    from .._images import load_image
    from .._io import atomic_directory, write_bytes_atomic, write_text_atomic
    from ..model import demo_creature, generate_typeset, save_fo, save_typeset
    from ..render import create_context, render_patch_gl
    from ._render import _encode

    start = time.perf_counter()
    timings: dict[str, float] = {}
    no_window = args.no_window or display_problem() is not None
    # Fail on a bad photo or a missing GL before any slow work.
    photo = None if args.photo is None else load_image(args.photo)
    ctx = create_context()

    _step("fitting the fur photo (density, thickness, curliness, colour, hair brightness, scale, comb) …")
    clock = time.perf_counter()
    result = _fit(args.photo, args.seed)
    timings["fit"] = time.perf_counter() - clock
    body = result.params
    _step(f"fitted density {float(body.density):.3f}, thickness {float(body.thickness):.3f}, curliness {float(body.curliness):.3f} (loss {result.loss:.3g}, {result.result})")

    clock = time.perf_counter()
    type_params = (body, *variant_params(body))
    # The body wears the fitted coat (fitted generator settings; colours, length, comb,
    # lighting and exposure applied by apply_fitted); tail and ears are its variants.
    typesets = [generate_typeset(args.seed + index, params, settings=result.settings) for index, params in enumerate(progress(type_params, desc="type sets"))]
    timings["type_sets"] = time.perf_counter() - clock

    from ..render._fitted import apply_fitted, fitted_from_summary

    fitted = fitted_from_summary(json.loads(json.dumps(result.as_dict(), default=float)), typesets[0], where="the demo's fit")
    scene = apply_fitted(demo_creature(), fitted, typesets=typesets)
    model = scene.model
    fur_colour = np.clip(np.asarray(result.values["fur_colour"], dtype=np.float64), 0.0, 1.0)
    renderer = scene.renderer(ctx, wind=(0.4, 0.0, 0.2))
    written = {}
    with atomic_directory(args.out) as folder:
        write_text_atomic(folder / "fitted.json", json.dumps(result.as_dict(), indent=2, default=float))
        for name, typeset in zip(("fitted.fts", "tail.fts", "ears.fts"), typesets):
            save_typeset(typeset, folder / name)
        save_fo(model, folder / "creature.fo")
        target = photo if photo is not None else _bundled_image()
        gl_patch = render_patch_gl(typesets[0], result.view(*target.shape[:2]))
        write_bytes_atomic(folder / "compare.png", _encode([np.concatenate([target, gl_patch], axis=1)]))
        if no_window:
            clock = time.perf_counter()
            try:
                frames = _turntable(renderer, renderer.geometry, args.frames, args.size)
            finally:
                renderer.release()
            write_bytes_atomic(folder / "still.png", _encode(frames[:1]))
            write_bytes_atomic(folder / "turntable.gif", _encode(frames, fps=24.0, gif=True))
            timings["turntable"] = time.perf_counter() - clock
            written = {"gif": str(args.out / "turntable.gif"), "png": str(args.out / "still.png")}
        else:
            renderer.release()
    summary = {
        "out": str(args.out),
        **written,
        "density": float(body.density),
        "thickness": float(body.thickness),
        "curliness": float(body.curliness),
        "fur_colour": fur_colour.tolist(),
        "loss": result.loss,
        "result": result.result,
        "model": str(args.out / "creature.fo"),
        "type_sets": [str(args.out / name) for name in ("fitted.fts", "tail.fts", "ears.fts")],
        "seconds": time.perf_counter() - start,
        "timings": timings,
    }
    if no_window:
        reason = "--no-window" if args.no_window else display_problem()
        _step(f"no window ({reason}): wrote {summary['gif']} and {summary['png']}")
    else:
        from ..render._viewer import run_viewer

        _step("opening the viewer (drag to rotate; see docs/viewer.md for the keys)")
        run_viewer(model, typesets, name="demo creature", save_path=args.out / "creature.fo", wind=(0.4, 0.0, 0.2), configure=scene.configure)
    return summary


def _bundled_image():
    from ..fit import bundled_photo
    from .._images import load_image

    return load_image(bundled_photo())
