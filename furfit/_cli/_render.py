"""``furfit render``: a headless GL render of a furry model (``MODEL.fo --types …``) or of a
flat fur patch (``--patch A.fts``), written as PNG (and an animated GIF with ``--frames``)."""

from __future__ import annotations

import argparse
import io
import math
import time
from pathlib import Path

from .._errors import FurfitError, InvalidInput
from ._common import add_command, number


def _vector(text: str, count: int = 3) -> tuple[float, ...]:
    try:
        values = tuple(float(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {count} comma-separated numbers, got {text!r}") from None
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected {count} comma-separated finite numbers, got {text!r}")
    return values


def parse_vector3(text: str) -> tuple[float, ...]:
    return _vector(text, 3)


def parse_size(text: str) -> tuple[int, int]:
    parts = text.lower().split("x")
    try:
        width, height = (int(parts[0]), int(parts[0])) if len(parts) == 1 else (int(parts[0]), int(parts[1]))
    except (ValueError, IndexError):
        raise argparse.ArgumentTypeError(f"expected PX or WxH, got {text!r}") from None
    if len(parts) > 2 or not (1 <= width <= 4096 and 1 <= height <= 4096):
        raise argparse.ArgumentTypeError(f"size must be PX or WxH with 1..4096 pixels a side, got {text!r}")
    return width, height


def add_parser(subparsers) -> None:
    parser = add_command(
        subparsers, "render", run, help="render a furry model or a flat fur patch headlessly (PNG, GIF)",
        description="Render MODEL.fo with up to three type sets, or with --patch a close-up of a flat fur "
        "patch (the image the fitter compares with photos), through a headless OpenGL context.",
    )  # fmt: skip
    parser.add_argument("model", nargs="?", type=Path, help="a .fo furry model (omit with --patch)")
    parser.add_argument("--types", nargs="+", type=Path, metavar="FTS", help="one to three .fts type sets for the model's fur types 1..3")
    parser.add_argument("--fit", type=Path, metavar="DIR", help="model: wear the coat `furfit fit -o DIR` fitted (type set, colours, length, comb, lighting, exposure) instead of --types")
    parser.add_argument("--patch", type=Path, metavar="FTS", help="render a flat patch of this type set instead of a model")
    parser.add_argument("--size", type=parse_size, metavar="WxH", help="image size in pixels (patch: PX or WxH, default 256; model: default 640x480)")
    parser.add_argument("--view", type=parse_vector3, metavar="X,Y,Z", help="patch: direction to the eye (z > 0 up from the skin); default elevation 0.6 rad")
    parser.add_argument("--comb", type=lambda t: _vector(t, 2), metavar="TILT,AZIMUTH", help="patch: hair tilt from the normal and its azimuth, radians (default 1,0)")
    parser.add_argument("--length", type=number(0.0, 1000.0), metavar="TEXELS", help="patch: fur length in texels (default 40)")
    parser.add_argument("--scale", type=number(0.01, 64.0), metavar="PX", help="patch: pixels per texel (default 1)")
    parser.add_argument("--soft", action="store_true", help="patch: render with the differentiable soft renderer instead of GL")
    parser.add_argument("--camera", type=parse_vector3, metavar="YAW,PITCH,DIST", help="model: orbit angles in degrees and distance in model radii (default 30,20,3)")
    parser.add_argument("--light", type=parse_vector3, metavar="X,Y,Z", help="light: patch direction; model position relative to the centre in model radii (default 10,10,10)")
    parser.add_argument("--wind", type=parse_vector3, metavar="X,Y,Z", help="wind force (patch: bends the shells; model: fed to the dynamics)")
    from ._view import add_gust_options

    add_gust_options(parser)  # model: gusts on top of --wind
    parser.add_argument("--frames", type=number(1, 10000, int), default=1, metavar="N", help="model: simulate N frames of dynamics (default 1)")
    parser.add_argument("--fps", type=number(1.0, 1000.0), default=30.0, help="model: simulated frames per second (default 30)")
    parser.add_argument("--gif", type=Path, metavar="OUT.gif", help="model: also write the N frames as an animated GIF")
    parser.add_argument("--no-fins", action="store_true", help="model: leave out the fins")
    parser.add_argument("--per-pixel", action="store_true", help="model: per-pixel lighting from the type sets' normal maps (default: lit per vertex, as the thesis's listing; a patch is always per pixel)")
    parser.add_argument("--exposure", type=number(0.0, 100.0), default=1.0, help="model: multiply the rendered light (default 1)")
    add_renderer_options(parser)
    parser.add_argument("-o", "--output", type=Path, required=True, metavar="OUT.png", help="the still to write; the format follows the extension: .png, .jpg/.jpeg or .webp")


def add_renderer_options(parser) -> None:
    """The model renderer's options shared by ``furfit render`` and ``furfit view`` (issue 19)."""
    parser.add_argument("--lod", choices=("on", "off"), default="on", help="model: level of detail, layers by projected fur size (default on)")
    parser.add_argument("--msaa", type=int, choices=(0, 2, 4), default=0, help="model: multisample with alpha-to-coverage for the fur (default 0: off, blended)")
    parser.add_argument("--self-shadow", choices=("eq3.4", "banks"), default="eq3.4", help="model: fur-over-fur shadow, eq. 3.4 (default) or eq. 2.5 Banks")
    parser.add_argument("--shadows", action="store_true", help="model: a shadow map from the key light (fur and body onto skin, fur and a floor)")
    parser.add_argument("--animation", metavar="NAME", help="model: play the skinned model's clip NAME (looped; its motion drives the dynamics), e.g. hop")


def renderer_options(args) -> dict:
    """``ModelRenderer`` keywords from :func:`add_renderer_options`'s arguments."""
    return {"lod": args.lod == "on", "msaa": args.msaa, "banks_shadow": args.self_shadow == "banks", "shadows": args.shadows, "animation": args.animation}


def check_animation(model, name: str | None) -> None:
    """Refuse ``--animation NAME`` that ``model`` cannot play (InvalidInput listing its clips)."""
    if name is None:
        return
    if getattr(model, "rig", None) is None:
        raise InvalidInput(f"--animation {name}: the model has no skeleton; prepare a skinned glTF: furfit prepare MODEL.glb -o MODEL.fo")
    model.rig.animation(name)


def encode_images(images, *, fps: float = 30.0, gif: bool = False, format: str = "PNG") -> bytes:
    """The first of ``images`` as a ``format`` still ("PNG", "JPEG", "WEBP"), or with
    ``gif`` all of them as an animated GIF at ``fps``."""
    import numpy as np
    from PIL import Image

    from .._images import encode_image

    if not gif:
        return encode_image(images[0], format=format)
    frames = [Image.fromarray(np.round(np.clip(image, 0.0, 1.0) * 255.0).astype(np.uint8)) for image in images]
    buffer = io.BytesIO()
    frames[0].save(buffer, format="GIF", save_all=True, append_images=frames[1:], duration=round(1000.0 / fps), loop=0)
    return buffer.getvalue()


def load_typeset(path: Path):
    """A ``.fts`` type set through the generator's loader (``furfit.model.load_typeset``)."""
    try:
        from ..model import load_typeset as load
    except ImportError:
        raise FurfitError("cannot read .fts type sets: furfit.model.load_typeset is not available in this build") from None
    if not path.exists():
        raise InvalidInput(f"{path}: no such type set")
    return load(path)


def _patch_view(args):
    import jax.numpy as jnp

    from ..render import PatchView

    width, height = args.size or (256, 256)
    fields = {"width": width, "height": height}
    if args.view is not None:
        x, y, z = args.view
        norm = math.sqrt(x * x + y * y + z * z)
        if norm == 0.0 or z <= 0.0:
            raise InvalidInput(f"--view must point up from the skin (z > 0), got {args.view}")
        elevation = math.acos(z / norm)
        if elevation >= 1.4:
            raise InvalidInput(f"--view is {elevation:.3f} rad from the normal; the patch needs < 1.4")
        fields.update(view_elevation=elevation, view_azimuth=math.atan2(y, x))
    if args.comb is not None:
        fields.update(comb_tilt=args.comb[0], comb_azimuth=args.comb[1])
    if args.length is not None:
        fields["fur_length"] = args.length
    if args.scale is not None:
        fields["pixels_per_texel"] = args.scale
    if args.light is not None:
        light = jnp.asarray(args.light, dtype=jnp.float32)
        if float(jnp.linalg.norm(light)) == 0.0:
            raise InvalidInput("--light must not be the zero vector")
        fields["light_direction"] = light / jnp.linalg.norm(light)
    if args.wind is not None:
        fields["wind"] = jnp.asarray(args.wind, dtype=jnp.float32)
    return PatchView(**fields)


def _soft_patch(typeset, view):
    import jax
    import numpy as np

    try:
        from ..render import soft_render_patch
    except ImportError:
        raise FurfitError("--soft needs furfit.render.soft_render_patch (the soft renderer), which this build does not have") from None
    from ..model import FurParams, GeneratorSettings

    manifest = typeset.manifest
    try:
        params = FurParams(**{name: float(manifest["params"][name]) for name in FurParams.NAMES})
        settings = GeneratorSettings(**{k: tuple(v) if isinstance(v, list) else v for k, v in manifest["settings"].items()})
        if manifest.get("seed") is not None:
            key = jax.random.key(int(manifest["seed"]))
        else:  # generated from an explicit key: its recorded data
            key = jax.random.wrap_key_data(np.asarray(manifest["key_data"], dtype=np.uint32))
    except (KeyError, TypeError, ValueError) as error:
        raise InvalidInput(f"the type set's manifest lacks what --soft needs (params, seed or key_data, settings): {error}") from None
    return np.asarray(soft_render_patch(key, params, view, settings=settings), dtype=np.float32)


def _run_patch(args) -> dict:
    from .._images import image_format
    from .._io import write_bytes_atomic

    for name in ("model", "types", "camera", "gif", "no_fins", "gust", "animation"):
        if getattr(args, name):
            raise InvalidInput(f"--patch renders a flat patch; {name.replace('_', '-')} does not apply")
    if args.frames != 1:
        raise InvalidInput("--patch renders one still; --frames does not apply")
    view = _patch_view(args)
    typeset = load_typeset(args.patch)
    start = time.perf_counter()
    if args.soft:
        image, renderer = _soft_patch(typeset, view), "soft (JAX)"
    else:
        from ..render import create_context
        from ..render._gl import render_patch_gl

        ctx = create_context()
        image, renderer = render_patch_gl(typeset, view, ctx=ctx), ctx.info["GL_RENDERER"]
    seconds = time.perf_counter() - start
    write_bytes_atomic(args.output, encode_images([image], format=image_format(args.output)))
    return {
        "output": str(args.output),
        "width": view.width,
        "height": view.height,
        "renderer": renderer,
        "seconds": seconds,
        "mean_rgb": [float(c) for c in image.reshape(-1, 3).mean(axis=0)],
    }


def load_model(path: Path):
    """A ``.fo`` furry model (``furfit.model.load_fo``)."""
    from ..model import load_fo

    return load_fo(path)


def _run_model(args) -> dict:
    import numpy as np

    from .._images import image_format
    from .._io import write_files_atomic
    from ..render import create_context
    from ..render._gl_model import ModelRenderer, OrbitCamera
    from ._common import progress
    from ._view import gust_function

    if args.model is None:
        raise InvalidInput("give a MODEL.fo to render (or --patch A.fts for a flat patch)")
    if getattr(args, "fit", None) is not None and args.types:
        raise InvalidInput("give either --fit DIR or --types, not both")
    if getattr(args, "fit", None) is None and (not args.types or len(args.types) > 3):
        raise InvalidInput("--types needs one to three .fts type sets (fur types 1, 2, 3)")
    for name in ("view", "comb", "length", "scale"):
        if getattr(args, name) is not None:
            raise InvalidInput(f"--{name} applies to --patch renders only")
    if args.soft:
        raise InvalidInput("--soft applies to --patch renders only")
    if args.gif is not None and args.gif.suffix.lower() != ".gif":
        raise InvalidInput(f"--gif must name a .gif file, got {args.gif}")
    model = load_model(args.model)
    check_animation(model, args.animation)
    scene = None
    if getattr(args, "fit", None) is not None:
        from ..render._fitted import apply_fitted, load_fitted

        scene = apply_fitted(model, load_fitted(args.fit))
        model, typesets = scene.model, scene.typesets
    else:
        typesets = [load_typeset(path) for path in args.types]
    width, height = args.size or (640, 480)
    ctx = create_context()
    start = time.perf_counter()
    if scene is not None:
        renderer = scene.renderer(ctx, wind=args.wind or (0.0, 0.0, 0.0), **renderer_options(args))
    else:
        renderer = ModelRenderer(ctx, model, typesets, wind=args.wind or (0.0, 0.0, 0.0), per_pixel_lighting=args.per_pixel, **renderer_options(args))
    renderer.gust = gust_function(args.gust, args.gust_seed)
    try:
        geometry = renderer.geometry
        yaw, pitch, distance = args.camera or (30.0, 20.0, 3.0)
        if not 0.0 < distance <= 1e4:  # farther, the depth range's near/far collapse to one float
            raise InvalidInput(f"--camera distance must be in (0, 10000] model radii, got {distance:g}")
        renderer.camera = OrbitCamera.framing(geometry.center, geometry.radius, yaw=math.radians(yaw), pitch=math.radians(pitch), distance=distance)
        if args.light is not None:
            renderer.light = np.array([*(geometry.center + np.asarray(args.light) * geometry.radius), 1.0])
        renderer.exposure = args.exposure * (scene.exposure if scene is not None else 1.0)
        renderer.show_fins = not args.no_fins
        frames, dt = [], 1.0 / args.fps
        render_seconds = 0.0
        for index in progress(range(args.frames), desc="frames", enabled=args.frames > 30):
            renderer.step(dt)
            if args.gif is not None or index == args.frames - 1:
                clock = time.perf_counter()
                frames.append(renderer.render_image((width, height)))
                render_seconds += time.perf_counter() - clock
        fins = renderer.last_fin_count
    finally:
        renderer.release()
    outputs = {args.output: encode_images(frames[-1:], format=image_format(args.output))}
    if args.gif is not None:  # encoded before either is written: both new, or both as they were
        outputs[args.gif] = encode_images(frames, fps=args.fps, gif=True)
    write_files_atomic(outputs)
    return {
        "output": str(args.output),
        "gif": None if args.gif is None else str(args.gif),
        "width": width,
        "height": height,
        "frames": args.frames,
        "renderer": ctx.info["GL_RENDERER"],
        "vertices": int(len(geometry.positions)),
        "faces": int(geometry.face_count),
        "fins": int(fins),
        "types": len(typesets),
        "dynamics": renderer.dynamics,
        "lighting": "pixel" if renderer.per_pixel_lighting else "vertex",
        **{"lod": args.lod, "msaa": args.msaa, "self_shadow": args.self_shadow, "shadows": args.shadows},
        "animation": args.animation,
        "seconds": time.perf_counter() - start,
        "render_seconds_per_frame": render_seconds / len(frames),
    }


def run(args) -> dict:
    from .._images import image_format
    from .._io import check_output_file

    image_format(args.output)  # every output checked before anything slow
    check_output_file(args.output)
    if args.gif is not None:
        check_output_file(args.gif)
        if args.gif.resolve() == args.output.resolve():
            raise InvalidInput(f"--gif and -o name the same file {args.output}")
    if args.patch is not None:
        return _run_patch(args)
    return _run_model(args)
