"""Regenerate every image of ``docs/gallery.md`` through the public furfit CLI and API.

    python bench/make_gallery.py [--out docs/gallery] [--doc docs/gallery.md]
                                 [--only NAME ...] [--quick] [--dry-run] [--work DIR]

Each image is made by ``furfit`` commands run as a user would run them (``python -m furfit
… --json`` in a subprocess), or, for the turntable GIF, by the renderer's public API
(``furfit.render.ModelRenderer``); images shown side by side are composited here with
Pillow. Intermediate files (type sets, models, fits) go to a scratch folder, shown as
``work/`` in the page. ``docs/gallery/gallery.json`` records, per image, the commands, the
GL renderer, the machine's load and the date; the page is rebuilt from it, so ``--only``
redoes some images and keeps the others' records. What a person saw in each image is
written in the page between ``<!-- note:NAME -->`` and ``<!-- /note:NAME -->`` and kept
when the page is rebuilt. ``--quick`` makes small, fast versions (a smoke run; do not
commit them); ``--dry-run`` lists the images and exits.
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import json
import os
import re
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

# The helpers beside this script, and the checkout's furfit when it is not installed.
sys.path[:0] = [str(Path(__file__).resolve().parent), str(Path(__file__).resolve().parent.parent)]

from _runner import BUNNY, REPO, load_average, machine, machine_line, now, run_furfit, run_main, shown  # noqa: E402

from furfit.fit._judge import PHOTOS as JUDGED_PHOTOS  # noqa: E402

#: The fur presets, the thesis's fits of real fur (ch. 6.2.1), in the thesis's order.
PRESETS = ("rabbit", "border-collie", "chinchilla", "synthetic", "forearm")
#: The photo crops shown beside their fits: ``furfit bench photos``' held-out and bundled
#: ones (``furfit.fit._judge.PHOTOS``, data/PHOTOS.md), each with its neighbouring crop.
PHOTOS = tuple(entry.name for entry in JUDGED_PHOTOS)
#: The creature's tail and inner-ear furs, derived from the rabbit preset (0.75, 0.45, 0.4)
#: as ``furfit demo`` derives them from the fitted fur (the thesis's rabbit, ch. 4.1): the
#: tail equally dense, thinner and curlier; the ears half as dense and finer.
TAIL = ("0.75", "0.3", "0.7")
EARS = ("0.375", "0.315", "0.4")
#: Size budgets (bytes) of one PNG and of the GIF.
PNG_BUDGET, GIF_BUDGET = 300_000, 1_500_000
DEFAULT_OUT = REPO / "docs" / "gallery"
#: The bundled crops are about 96 pixels wide: the photo-beside-fit images are shown larger.
FIT_ENLARGEMENT = 3


class StepFailed(Exception):
    """A command of a step failed; the message is one line naming it."""


@dataclasses.dataclass
class Step:
    name: str  # the image file in --out
    title: str
    make: Callable[["Gallery", Path], str | None]  # writes the image; returns a caption or None


STEPS: list[Step] = []


def step(name: str, title: str):
    def register(make):
        STEPS.append(Step(name, title, make))
        return make

    return register


class Gallery:
    """The run's state: folders, the quick flag, type sets and models already made (each
    made once, its command still listed under every image that needs it)."""

    def __init__(self, out: Path, work: Path, *, quick: bool, timeout: float, fits: Path | None = None):
        self.out, self.work, self.quick, self.timeout, self.fits = out, work, quick, timeout, fits
        self.replacements = {str(work): "work", str(out.resolve()): _relative(out), f"{REPO}/": "", f"{REPO.parent}/": "../"}  # docs name ../shared/…, never this machine
        self.commands: list[str] = []
        self.made: dict[str, list[str]] = {}
        self.renderer: str | None = None  # reported by the current image's commands
        self.seen_renderer: str | None = None  # by any command of the run

    def furfit(self, *argv: str, timeout: float | None = None) -> dict:
        outcome = run_furfit([str(a) for a in argv], timeout=timeout or self.timeout)
        command = shown(outcome.argv, self.replacements)
        self.commands.append(command)
        if not outcome.ok:
            raise StepFailed(f"{command}: {outcome.error}")
        self.renderer = outcome.result.get("renderer", self.renderer)
        self.seen_renderer = self.renderer or self.seen_renderer
        return outcome.result

    def once(self, key: str, make: Callable[[], object]) -> None:
        """Run ``make`` (furfit calls) the first time ``key`` is asked for; later, list the
        commands it ran again under the current image."""
        if key in self.made:
            self.commands += self.made[key]
            return
        before = len(self.commands)
        make()
        self.made[key] = self.commands[before:]

    # ------------------------------------------------------------------ the inputs

    def size_flags(self) -> list[str]:
        return ["--size", "64", "--shells", "8"] if self.quick else []

    def typeset(self, name: str) -> Path:
        """A type set: a preset, or ``tail``/``ears`` (the creature's other furs)."""
        path = self.work / f"{name}.fts"
        if name in PRESETS:
            fur = ["--preset", name]
        else:
            d, t, c = {"tail": TAIL, "ears": EARS}[name]
            fur = ["--density", d, "--thickness", t, "--curliness", c]
        self.once(f"fts:{name}", lambda: self.furfit("generate", *fur, *self.size_flags(), "-o", path))
        return path

    def creature_types(self, body: str = "rabbit") -> list[Path]:
        return [self.typeset(body), self.typeset("tail"), self.typeset("ears")]

    def creature(self) -> Path:
        path = self.work / "creature.fo"
        self.once("creature", lambda: self.furfit("prepare", "--creature", "-o", path))
        return path

    def render(self, model: Path, types: list[Path], output: Path, *, size: str, camera: str, light: str | None = None, wind: str | None = None, frames: int = 30) -> Path:
        """A still after ``frames`` frames of dynamics (the fur settles under gravity)."""
        size = "160x120" if self.quick else size
        flags = (["--wind", wind] if wind else []) + ([f"--light={light}"] if light else [])
        self.furfit("render", model, "--types", *types, "--size", size, "--camera", camera, "--frames", str(frames), *flags, "-o", output)
        return output


def _relative(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(REPO))
    except ValueError:
        return str(path)


# ---------------------------------------------------------------------- composing


def side_by_side(paths: list[Path], labels: list[str], output: Path, *, gap: int = 6) -> None:
    """The images left to right on white, each with its label above it."""
    from PIL import Image, ImageDraw, ImageFont

    images = [Image.open(path).convert("RGB") for path in paths]
    font = ImageFont.load_default(size=14)
    band = 20 if any(labels) else 0
    width = sum(image.width for image in images) + gap * (len(images) - 1)
    sheet = Image.new("RGB", (width, max(image.height for image in images) + band), "white")
    draw, x = ImageDraw.Draw(sheet), 0
    for image, label in zip(images, labels):
        sheet.paste(image, (x, band))
        draw.text((x + 3, 2), label, fill="black", font=font)
        x += image.width + gap
    save_png(sheet, output)


def save_png(image, output: Path) -> None:
    from furfit._io import write_bytes_atomic

    buffer = io.BytesIO()
    image.save(buffer, format="PNG", optimize=True)
    write_bytes_atomic(output, buffer.getvalue())


def within_budget(path: Path) -> str | None:
    """Re-encode a PNG over :data:`PNG_BUDGET` (optimised, then 256 colours); returns
    what was done, or None when the file was small enough as written."""
    from PIL import Image

    if path.suffix != ".png" or path.stat().st_size <= PNG_BUDGET:
        return None
    image = Image.open(path).convert("RGB")
    save_png(image, path)
    if path.stat().st_size <= PNG_BUDGET:
        return "re-encoded (optimised PNG) to stay under 300 KB"
    save_png(image.quantize(256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE), path)
    return "reduced to 256 colours to stay under 300 KB"


# ---------------------------------------------------------------------- the images


@step("typeset-sheet.png", "A type set's maps: `furfit inspect --sheet`")
def _sheet(g: Gallery, output: Path) -> str:
    g.furfit("inspect", g.typeset("rabbit"), "--sheet", output)
    return "The rabbit preset (d 0.75, t 0.45, c 0.4): 16 shell maps (variance, dominance, alpha as RGB), their normal maps, the fin map and its normals."


@step("presets.png", "The five presets through the GL patch renderer")
def _presets(g: Gallery, output: Path) -> str:
    patches = []
    for name in PRESETS:
        patch = g.work / f"patch-{name}.png"
        g.furfit("render", "--patch", g.typeset(name), *(["--size", "96"] if g.quick else []), "-o", patch)
        patches.append(patch)
    g.commands.append("# composited side by side by bench/make_gallery.py")
    side_by_side(patches, list(PRESETS), output)
    return "The thesis's fits of real fur (ch. 6.2.1) as flat patches, default view (elevation 0.6 rad), comb (tilt 1, azimuth 0), 40-texel fur, one pixel a texel."


@step("bend.png", "The bend curve: thesis, refit and a closer family against the summation")
def _bend(g: Gallery, output: Path) -> str:
    result = g.furfit("bend", "--plot", output)
    errors = ", ".join(f"{name} {result[name]['max_endpoint_error']:.2g}" for name in ("thesis", "refit", "better"))
    return f"N = {result['shells']}, i from {result['index_base']}; largest end-point error over f in [0, 1]: {errors} (see docs/bend.md)."


@step("creature-checker.png", "The demo creature's fur coordinates (cube mapping, eqs. 4.2–4.4)")
def _checker(g: Gallery, output: Path) -> str:
    g.furfit("inspect", g.creature(), "--sheet", output)
    return "A checkerboard in fur texture space; ears (type 3) and the tail (type 2) tinted, bald eyes and nose red."


@step("creature.png", "The demo creature with three type sets")
def _creature(g: Gallery, output: Path) -> str:
    types = g.creature_types()
    # The back view is lit from behind too: with the default light (10, 10, 10) it is in shadow.
    views = [
        g.render(g.creature(), types, g.work / f"creature-{yaw}.png", size="480x360", camera=f"{yaw},20,2.5", light=light)
        for yaw, light in ((30, None), (200, "-10,10,-10"))
    ]
    g.commands.append("# composited side by side by bench/make_gallery.py")
    side_by_side(views, ["front (yaw 30°)", "back (yaw 200°, light behind)"], output)
    return (
        f"Body: rabbit preset; tail: d {TAIL[0]}, t {TAIL[1]}, c {TAIL[2]}; inner ears: d {EARS[0]}, t {EARS[1]}, c {EARS[2]} "
        "(the variants `furfit demo` derives from its fitted fur); 30 frames of dynamics at rest, 16 shells, fins, whiskers."
    )


@step("creature-furs.png", "One creature, three body furs")
def _furs(g: Gallery, output: Path) -> str:
    bodies = ("rabbit", "border-collie", "synthetic")
    stills = [g.render(g.creature(), g.creature_types(body), g.work / f"furs-{body}.png", size="320x240", camera="40,15,2.5") for body in bodies]
    g.commands.append("# composited side by side by bench/make_gallery.py")
    side_by_side(stills, list(bodies), output)
    return "Fur type 1 (the body) from three presets; tail and ears as above."


@step("bunny.png", "The Stanford bunny, prepared with `furfit prepare`")
def _bunny(g: Gallery, output: Path) -> str | None:
    if not BUNNY.exists():
        raise StepFailed(f"skipped: the Stanford bunny is not at {BUNNY}")
    low, high = _heights(BUNNY, (0.45, 0.75))
    model = g.work / "bunny.fo"
    g.furfit("prepare", BUNNY, "--comb", "0.5", "--type-rule", f"y>{low:.4f}=2", "--type-rule", f"y>{high:.4f}=3", "-o", model)
    g.render(model, [g.typeset("rabbit"), g.typeset("chinchilla"), g.typeset("border-collie")], output, size="480x360", camera="20,15,2.6")
    return "27,864 faces, no skin texture (the skin is the default colour); rabbit fur below 45 % of the height, chinchilla to 75 %, border collie above (`--type-rule`), combed down 0.5 rad."


def _heights(obj: Path, fractions: tuple[float, ...]) -> list[float]:
    """Heights (y) at ``fractions`` of an OBJ's vertical extent, for ``--type-rule``."""
    import numpy as np

    ys = np.array([float(line.split()[2]) for line in obj.read_text().splitlines() if line.startswith("v ")])
    return [float(ys.min() + f * (ys.max() - ys.min())) for f in fractions]


@step("wind.png", "Wind off and on (dynamics, eqs. 3.7–3.13, and the bend, eqs. 3.14–3.16)")
def _wind(g: Gallery, output: Path) -> str:
    types = g.creature_types()
    # Seen from +x, world +z is the screen's left: this wind blows from the tail to the head,
    # against the comb, where the change is largest.
    pair = [g.render(g.creature(), types, g.work / f"wind-{label}.png", size="400x300", camera="90,10,2.6", wind=wind, frames=45) for label, wind in (("off", None), ("on", "0,0,3"))]
    difference = g.work / "wind-difference.png"
    _difference(*pair, difference, gain=4)
    g.commands.append("# composited side by side, with |on − off| × 4 (inverted) as the third panel, by bench/make_gallery.py")
    side_by_side([*pair, difference], ["no wind", "wind 0,0,3 (towards the head)", "difference x 4"], output)
    return (
        "The creature from its side after 45 frames (1.5 s) of dynamics, without and with a world-space wind of 3 "
        "towards the head (gravity is about 0.45); the third panel shows where the two differ (darker: more)."
    )


def _difference(first: Path, second: Path, output: Path, *, gain: float) -> None:
    """|second − first| × gain per pixel, inverted so that no change is white."""
    import numpy as np
    from PIL import Image

    a, b = (np.asarray(Image.open(path).convert("RGB"), dtype=np.float32) for path in (first, second))
    change = np.clip(np.abs(b - a).max(axis=2) * gain, 0, 255)
    save_png(Image.fromarray((255 - change).astype(np.uint8)).convert("RGB"), output)


@step("turntable.gif", "A turntable (the renderer's API)")
def _turntable(g: Gallery, output: Path) -> str:
    frames, size = (8, (160, 120)) if g.quick else (36, (320, 240))
    types = g.creature_types()
    model = g.creature()
    g.commands.append(
        f"# python: ModelRenderer(create_context(), load_fo('work/creature.fo'), [load_typeset(p) for p in ({', '.join(repr(_relative_work(g, p)) for p in types)})]),"
        f" camera = OrbitCamera.framing(center, radius, yaw=2πk/{frames}, pitch=15°, distance=2.4), step(1/12 s), render_image({size[0]}, {size[1]}); {frames} frames at 12 fps"
    )
    g.renderer = g.seen_renderer = _turntable_gif(model, types, output, frames=frames, size=size)
    return f"{frames} frames, {size[0]}×{size[1]}, one turn with dynamics on (the fur swings as the camera moves: the thesis's view-space movement force)."


def _relative_work(g: Gallery, path: Path) -> str:
    return shown([str(path)], g.replacements).removeprefix("furfit ")


def _turntable_gif(model_path: Path, type_paths: list[Path], output: Path, *, frames: int, size: tuple[int, int]) -> str:
    """Render the turntable in this process through the public API; returns the GL renderer."""
    import math

    import numpy as np
    from PIL import Image

    from furfit._io import write_bytes_atomic
    from furfit.model import load_fo, load_typeset
    from furfit.render import ModelRenderer, OrbitCamera, create_context

    ctx = create_context()
    renderer = ModelRenderer(ctx, load_fo(model_path), [load_typeset(path) for path in type_paths])
    try:
        images = []
        for index in range(frames):
            geometry = renderer.geometry
            renderer.camera = OrbitCamera.framing(geometry.center, geometry.radius, yaw=2 * math.pi * index / frames + 0.5, pitch=math.radians(15), distance=2.4)
            renderer.step(1.0 / 12.0)
            images.append(Image.fromarray(np.round(np.clip(renderer.render_image(size), 0, 1) * 255).astype(np.uint8)))
    finally:
        renderer.release()
    buffer = io.BytesIO()
    images[0].save(buffer, format="GIF", save_all=True, append_images=images[1:], duration=round(1000 / 12), loop=0, optimize=True)
    write_bytes_atomic(output, buffer.getvalue())
    return ctx.info["GL_RENDERER"]


def _fit_step(entry) -> None:
    """A photo crop of ``furfit bench photos`` (``furfit.fit._judge.PHOTOS``: held out and
    bundled): photo | neighbouring crop | fitted patch (the fit's GL ``render.png``) | the
    demo creature wearing the fit (``furfit render --fit``)."""

    def make(g: Gallery, output: Path) -> str:
        from furfit.fit import _judge

        source = _judge.source_photo(entry.source)
        crop, neighbour = g.work / f"{entry.name}.png", g.work / f"{entry.name}-neighbour.png"
        for path, box in ((crop, entry.box), (neighbour, entry.neighbour)):
            save_png(_as_pil(_judge.cut(source, box)), path)
        g.commands.append(f"# {_relative_work(g, crop)} and {_relative_work(g, neighbour)}: skimage.data.{entry.source}() cut at {entry.box} and {entry.neighbour} by bench/make_gallery.py")
        kept = g.fits / entry.name if g.fits is not None else None
        if kept is not None and (kept / "fitted.json").is_file():  # `furfit bench photos --keep`: the same default fit, seed 0
            folder, result = kept, json.loads((kept / "fitted.json").read_text())
            g.commands.append(f"furfit bench photos --json --keep {_relative_work(g, g.fits)}  # its fit folder {entry.name}/ is `furfit fit {_relative_work(g, crop)} -o …` (seed 0, default options)")
        else:
            folder = g.work / f"fit-{entry.name}"
            quick = ["--screen", "4", "--starts", "1", "--steps", "1", "--rounds", "1", "--fit-size", "32"] if g.quick else []
            result = g.furfit("fit", crop, *quick, "-o", folder, timeout=max(g.timeout, 1800.0))
        still = g.work / f"creature-{entry.name}.png"
        size = "160x120" if g.quick else "320x240"
        g.furfit("render", g.creature(), "--fit", folder, "--size", size, "--camera", "30,20,2.5", "-o", still)
        panels = []
        for path in (crop, neighbour, folder / "render.png"):
            enlarged = g.work / f"{path.stem}-{entry.name}-x{FIT_ENLARGEMENT}.png"
            _enlarged(path, enlarged, factor=FIT_ENLARGEMENT)
            panels.append(enlarged)
        g.commands.append(f"# photo, neighbour and {_relative_work(g, folder / 'render.png')} enlarged {FIT_ENLARGEMENT}× (nearest neighbour), beside the creature, composited by bench/make_gallery.py")
        side_by_side([*panels, still], ["photo", "neighbouring crop", "fitted patch (GL)", "the creature wearing the fit"], output)
        return _fit_caption(result, entry)

    kind = "held out" if entry.held_out else "bundled"
    STEPS.append(Step(f"fit-{entry.name}.png", f"Photo, neighbour, fit, creature: {entry.name} ({kind})", make))


def _as_pil(image):
    import numpy as np
    from PIL import Image

    return Image.fromarray(np.round(np.clip(image, 0.0, 1.0) * 255).astype(np.uint8))


def _enlarged(source: Path, output: Path, *, factor: int) -> None:
    """``source`` scaled up by ``factor`` with nearest-neighbour sampling (pixels stay
    pixels: the crops are 96 pixels wide)."""
    from PIL import Image

    image = Image.open(source).convert("RGB")
    save_png(image.resize((image.width * factor, image.height * factor), Image.Resampling.NEAREST), output)


def _fit_caption(result: dict, entry) -> str:
    """The fitted numbers of ``furfit fit --json`` that a reader of the image needs."""
    params = {**(result.get("params") or {}), **result}  # the fitted d, t, c sit at the top level
    fur = ", ".join(f"{name} {float(params[name]):.3f}" for name in ("density", "thickness", "curliness") if isinstance(params.get(name), (int, float)))
    extra = [fur and f"Fitted {fur}", f"loss {result['loss']:.3g}" if isinstance(result.get("loss"), (int, float)) else None, result.get("result")]
    coat = (result.get("values") or {}).get("coat")
    if isinstance(coat, dict):
        extra.append("coat: root {}, tip {}, brightness spread {:.2f}, lengths {:.2f} ± {:.2f} of the stack".format(
            _rgb(coat["root_colour"]), _rgb(coat["tip_colour"]), coat["brightness_spread"], coat["length_mean"], coat["length_spread"]))  # fmt: skip
    if isinstance(result.get("seconds"), (int, float)):
        extra.append(f"{result['seconds']:.0f} s")
    known = "; ".join(e for e in extra if e)
    return f"Crop {entry.box} of skimage.data.{entry.source}(), neighbour {entry.neighbour}." + (f" {known}." if known else "")


def _rgb(colour) -> str:
    return "(" + ", ".join(f"{c:.2f}" for c in colour) + ")"


for _entry in JUDGED_PHOTOS:
    _fit_step(_entry)


# ---------------------------------------------------------------------- the page

NOTE = re.compile(r"<!-- note:(?P<name>[\w.-]+) -->\n(?P<text>.*?)\n?<!-- /note:(?P=name) -->", re.S)


def existing_notes(doc: Path) -> dict[str, str]:
    """What a person wrote about each image in the current page."""
    if not doc.exists():
        return {}
    return {match["name"]: match["text"].strip() for match in NOTE.finditer(doc.read_text())}


def page(records: dict[str, dict], notes: dict[str, str], *, image_dir: str, run: dict) -> str:
    """The Markdown of ``docs/gallery.md`` from the records of each image."""
    lines = [
        "# Gallery",
        "",
        "Every image on this page is regenerated by one command, from the repository root:",
        "",
        "```",
        "python bench/make_gallery.py",
        "```",
        "",
        "The photo fits take most of its time (one default `furfit fit` a crop, 2–7 minutes each on this shared machine); "
        "`--fits DIR` shows the fit folders that `furfit bench photos --json --keep DIR` wrote instead of fitting again, as the fit "
        "images below were made (`python bench/make_gallery.py --work W --fits W/fits --only fit-…`: the same default fit, seed 0). "
        "(`--only NAME …` redoes some "
        "images, `--dry-run` lists them, `--quick --out DIR` makes small fast versions elsewhere for a smoke test.) Under each image are the commands that made it, exactly as run (each also given `--json`, whose output "
        "the script reads); `work/` is the script's scratch folder for type sets, models and fits. Images side by side "
        "were composited by the script (Pillow).",
        "",
        f"Last run: {machine_line(run)}. The machine is shared with other engineers, so the seconds below are noisy.",
        "",
    ]
    for entry in STEPS:
        record = records.get(entry.name)
        lines += [f"## {entry.title}", ""]
        if record is None:
            lines += ["_Not generated yet._", ""]
            continue
        if record.get("error"):
            lines += [f"_Not generated in the run of {record['date']}: {record['error']}_", ""]
        else:
            lines += [f"![{entry.title}]({image_dir}/{entry.name})", ""]
            if record.get("caption"):
                lines += [record["caption"], ""]
        if record.get("resized"):
            lines += [f"(The script {record['resized']}.)", ""]
        lines += [
            f"Made {record['date']} in {record['seconds']:.0f} s (load average {record['load_average'][0]:g}), "
            f"{'GL renderer ' + record['renderer'] if record.get('renderer') else 'no GL renderer reported by these commands'}, {record.get('bytes', 0) / 1000:.0f} KB:",
            "",
            "```",
            *record["commands"],
            "```",
            "",
            f"<!-- note:{entry.name} -->",
            notes.get(entry.name, "_What this image shows right and wrong: not yet looked at._"),
            f"<!-- /note:{entry.name} -->",
            "",
        ]
    return "\n".join(lines)


# ---------------------------------------------------------------------- main


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    names = [entry.name for entry in STEPS]
    parser = argparse.ArgumentParser(description="Regenerate the images of docs/gallery.md through the furfit CLI and API.")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="folder for the images (default docs/gallery)")
    parser.add_argument("--doc", type=Path, default=None, help="the page to write (default: gallery.md beside --out)")
    parser.add_argument("--only", nargs="+", choices=names, metavar="NAME", help=f"make only these images ({', '.join(names)})")
    parser.add_argument("--quick", action="store_true", help="small, fast images (a smoke run; do not commit them)")
    parser.add_argument("--dry-run", action="store_true", help="list the images and exit")
    parser.add_argument("--work", type=Path, help="scratch folder for type sets, models and fits (default: a temporary folder)")
    parser.add_argument("--fits", type=Path, help="the fit folders `furfit bench photos --keep DIR` wrote: a photo crop whose DIR/NAME/fitted.json exists is shown from it, not fitted again")
    parser.add_argument("--timeout", type=float, default=600.0, help="seconds one furfit command may take (fits: at least 1800)")
    args = parser.parse_args(argv)
    if args.quick and args.out == DEFAULT_OUT:
        parser.error("--quick makes small smoke-test images: give --out a scratch folder, not docs/gallery")
    if args.doc is None:
        args.doc = args.out.parent / f"{args.out.name}.md"
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    chosen = [entry for entry in STEPS if args.only is None or entry.name in args.only]
    if args.dry_run:
        for entry in chosen:
            print(f"{args.out / entry.name}: {entry.title}")
        return 0
    from furfit._io import write_text_atomic

    args.out.mkdir(parents=True, exist_ok=True)
    manifest = args.out / "gallery.json"
    records = json.loads(manifest.read_text())["images"] if manifest.exists() else {}
    failures = 0
    with tempfile.TemporaryDirectory(prefix="furfit-gallery-") as scratch:
        work = (args.work or Path(scratch)).resolve()
        work.mkdir(parents=True, exist_ok=True)
        gallery = Gallery(args.out, work, quick=args.quick, timeout=args.timeout, fits=args.fits.resolve() if args.fits else None)
        for entry in chosen:
            print(f"make_gallery: {entry.name} …", file=sys.stderr, flush=True)
            gallery.commands, gallery.renderer = [], None
            output = (args.out / entry.name).resolve()
            record = {"date": now(), "load_average": load_average()}
            start = time.perf_counter()
            try:
                record["caption"] = entry.make(gallery, output)
                record["resized"] = within_budget(output)
                record["bytes"] = output.stat().st_size
                budget = GIF_BUDGET if output.suffix == ".gif" else PNG_BUDGET
                if record["bytes"] > budget:
                    print(f"make_gallery: {entry.name} is {record['bytes']:,} bytes, over its {budget:,}", file=sys.stderr)
            except StepFailed as error:
                failures += 1
                record["error"] = str(error)
                print(f"make_gallery: {entry.name}: {error}", file=sys.stderr)
            record.update(
                seconds=time.perf_counter() - start, renderer=gallery.renderer, commands=list(gallery.commands), quick=args.quick,
            )  # fmt: skip
            records[entry.name] = record
        run = machine(renderer=gallery.seen_renderer)
    write_text_atomic(manifest, json.dumps({"run": run, "images": records}, indent=1) + "\n")
    image_dir = os.path.relpath(args.out.resolve(), args.doc.resolve().parent)
    write_text_atomic(args.doc, page(records, existing_notes(args.doc), image_dir=image_dir, run=run))
    print(f"make_gallery: wrote {len(chosen) - failures} of {len(chosen)} images to {args.out} and {args.doc}", file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(run_main(main))
