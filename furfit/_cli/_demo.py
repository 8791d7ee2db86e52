"""``furfit demo``: the newcomer's five minutes, offline.

Fits the bundled fur photo crop, generates the fitted type set (plus a tail and an
inner-ear variant of it, like the thesis's three-type rabbit, ch. 4.1), puts them on the
bundled demo creature and opens the viewer; where no window can be opened (checked before
the fit) it writes a turntable GIF and a still PNG instead and says why and where.
``--preset`` shows a thesis preset instead of fitting (seconds rather than minutes).
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

from ..model._params import PRESETS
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
    parser.add_argument("--out", type=Path, default=Path("furfit-demo"), metavar="DIR", help="folder for the results (default ./furfit-demo): made new, or replaced as a whole if an earlier furfit run wrote it")
    parser.add_argument("--force", action="store_true", help="replace --out even if it holds files furfit did not write (never '.', home, '/' or a folder containing the current one)")
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--photo", type=Path, help="fit this photo instead of the bundled crop")
    source.add_argument("--preset", choices=PRESETS, help="no fit: show this thesis preset as the body fur (seconds instead of minutes)")
    parser.add_argument("--seed", type=number(0, 2**31 - 1, int), default=0, help="seed of the fitter and of the type sets (default 0)")
    parser.add_argument("--frames", type=number(2, 720, int), default=48, help="turntable frames without a display (default 48)")
    parser.add_argument("--size", type=_size, default=(480, 360), metavar="WxH", help="turntable size in pixels (default 480x360)")
    parser.add_argument("--no-window", action="store_true", help="write the GIF and PNG even where a display exists")
    parser.add_argument("--view-frames", type=number(1, 10_000_000, int), metavar="N", help="close the viewer after N frames (scripted runs; default: when closed)")


def _size(text: str) -> tuple[int, int]:
    from ._render import parse_size as parse

    return parse(text)


#: The demo's steady world wind (force units, eq. 3.12) and the RMS of the gusts on top
#: (``gust_wind``), in the turntable and the viewer: the fur keeps moving.
DEMO_WIND, DEMO_GUST = (0.4, 0.0, 0.2), 0.3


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


def _write_turntable(make_renderer, folder: Path, args) -> dict:
    """Write ``still.png`` and ``turntable.gif`` of the creature drawn by ``make_renderer()``
    into ``folder``; their paths."""
    from .._io import write_bytes_atomic
    from ._render import encode_images
    from ._view import gust_function

    renderer = make_renderer()
    renderer.gust = gust_function(DEMO_GUST, args.seed)
    try:
        frames = _turntable(renderer, renderer.geometry, args.frames, args.size)
    finally:
        renderer.release()
    write_bytes_atomic(folder / "still.png", encode_images(frames[:1]))
    write_bytes_atomic(folder / "turntable.gif", encode_images(frames, fps=24.0, gif=True))
    return {"gif": str(args.out / "turntable.gif"), "png": str(args.out / "still.png")}


def run(args) -> dict:
    import numpy as np

    from .._display import window_problem
    from .._errors import NoGLContext
    from .._io import atomic_directory, check_output_folder, write_bytes_atomic, write_text_atomic
    from ..model import demo_creature, generate_typeset, preset, save_fo, save_typeset
    from ..render import ModelRenderer, apply_fitted, create_context, fitted_from_summary, render_patch_gl
    from .._images import labelled_panels
    from ._fit import checked_photo
    from ._render import encode_images

    check_output_folder(args.out, force=args.force)  # before anything slow
    start = time.perf_counter()
    timings: dict[str, float] = {}
    # The photo, GL and whether a window can be opened: all before any slow work.
    photo = None if args.photo is None else checked_photo(args.photo)
    ctx = create_context()
    no_window = "--no-window" if args.no_window else window_problem()
    if no_window:
        _step(f"no window ({no_window}): will write a turntable GIF and a still PNG")

    result = None
    if args.preset is not None:
        body = preset(args.preset)
        _step(f"no fit: the thesis's {args.preset} preset, density {body.density:.3f}, thickness {body.thickness:.3f}, curliness {body.curliness:.3f}")
    else:
        _step("fitting the fur photo (density, thickness, curliness, colour, hair brightness, scale, comb) …")
        clock = time.perf_counter()
        result = _fit(args.photo, args.seed)
        timings["fit"] = time.perf_counter() - clock
        body = result.params
        _step(f"fitted density {float(body.density):.3f}, thickness {float(body.thickness):.3f}, curliness {float(body.curliness):.3f} (loss {result.loss:.3g}, {result.result})")

    clock = time.perf_counter()
    type_params = (body, *variant_params(body))
    # The body wears the fitted coat (the fit's generator settings; colours, length, comb,
    # lighting and exposure applied by apply_fitted); tail and ears are its variants.
    settings = {} if result is None else {"settings": result.settings}
    typesets = [generate_typeset(args.seed + index, params, **settings) for index, params in enumerate(progress(type_params, desc="type sets"))]
    timings["type_sets"] = time.perf_counter() - clock

    if result is None:
        scene, model = None, demo_creature()

        def make_renderer():
            return ModelRenderer(ctx, model, typesets, wind=DEMO_WIND)
    else:
        fitted = fitted_from_summary(json.loads(json.dumps(result.as_dict(), default=float)), typesets[0], where="the demo's fit")
        scene = apply_fitted(demo_creature(), fitted, typesets=typesets)
        model = scene.model

        def make_renderer():
            return scene.renderer(ctx, wind=DEMO_WIND)
    written = {}
    with atomic_directory(args.out, force=args.force) as folder:
        if result is not None:
            write_text_atomic(folder / "fitted.json", json.dumps(result.as_dict(), indent=2, default=float))
        for name, typeset in zip(("fitted.fts", "tail.fts", "ears.fts"), typesets):
            save_typeset(typeset, folder / name)
        save_fo(model, folder / "creature.fo")
        if result is not None:
            target = photo if photo is not None else _bundled_image()
            gl_patch = render_patch_gl(typesets[0], result.view(*target.shape[:2]))
            write_bytes_atomic(folder / "compare.png", encode_images([labelled_panels([target, gl_patch], ["photo", "fitted GL"])]))
        if no_window:
            clock = time.perf_counter()
            written = _write_turntable(make_renderer, folder, args)
            timings["turntable"] = time.perf_counter() - clock
    summary = {
        "out": str(args.out),
        "density": float(body.density),
        "thickness": float(body.thickness),
        "curliness": float(body.curliness),
        "preset": args.preset,
        "fur_colour": None if result is None else np.clip(np.asarray(result.values["fur_colour"], dtype=np.float64), 0.0, 1.0).tolist(),
        "loss": None if result is None else result.loss,
        "result": None if result is None else result.result,
        "model": str(args.out / "creature.fo"),
        "type_sets": [str(args.out / name) for name in ("fitted.fts", "tail.fts", "ears.fts")],
    }
    if not no_window:
        from ..render._viewer import run_viewer
        from ._view import gust_function

        _step("opening the viewer (drag to rotate; see docs/viewer.md for the keys)")
        try:
            summary["viewer"] = run_viewer(model, typesets, name="demo creature", save_path=args.out / "creature.fo", wind=DEMO_WIND,
                                           gust=gust_function(DEMO_GUST, args.seed), frames=args.view_frames,
                                           configure=None if scene is None else scene.configure)  # fmt: skip
        except NoGLContext as error:  # the check passed, the window did not: still show the fur
            no_window = str(error)
            written = _write_turntable(make_renderer, args.out, args)
    if no_window:
        _step(f"no window ({no_window}): wrote {written['gif']} and {written['png']}")
    summary.update(written, window=not no_window, no_window_reason=no_window or None)
    summary.update(seconds=time.perf_counter() - start, timings=timings)
    return summary


def _bundled_image():
    from ..fit import bundled_photo
    from .._images import load_image

    return load_image(bundled_photo())
