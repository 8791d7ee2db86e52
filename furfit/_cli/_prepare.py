"""``furfit prepare MESH -o MODEL.fo``: a mesh made furry (thesis ch. 4.3), ``furfit
inspect MODEL.fo`` (via :func:`inspect_model`) and ``furfit bench prepare``.

Rules (``--type-rule``, ``--length-rule``; repeatable, applied in order, world units of
the mesh): ``y<0.1=0`` / ``x>0.3=2`` (by height along an axis), ``near(x,y,z,r)=0`` (within
r of a point), ``box(x0,y0,z0,x1,y1,z1)=3`` (inside a box), ``all=2`` (every vertex) and
``image(PATH)=3`` (a painted image through the colour coordinates: grey g gives g·value,
so with ``=3`` black is bald and white type 3).
"""

from __future__ import annotations

import argparse
import math
import re
import time
from pathlib import Path

from .._errors import InvalidInput
from ._common import add_command, number, progress

#: The thesis's table 4.4 (P4 2.6 GHz): polygons and milliseconds of texture application.
THESIS_TABLE_4_4 = {"sphere": (180, 0.686e-3), "torus": (432, 1.652e-3), "knot": (2000, 7.63e-3), "rabbit": (1506, 5.827e-3)}
#: Where the Stanford bunny lives beside the project (never copied into it).
BUNNY = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "stanford-bunny" / "bunny.obj"

_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_RULES = (
    ("height", re.compile(rf"([xyz])\s*([<>])\s*({_NUMBER})")),
    ("near", re.compile(rf"near\(\s*({_NUMBER})\s*,\s*({_NUMBER})\s*,\s*({_NUMBER})\s*,\s*({_NUMBER})\s*\)")),
    ("box", re.compile(r"box\(\s*" + r"\s*,\s*".join([f"({_NUMBER})"] * 6) + r"\s*\)")),
    ("all", re.compile(r"all")),
    ("image", re.compile(r"image\((.+)\)")),
)


def parse_rule(text: str):
    """One ``--type-rule``/``--length-rule`` (module docstring) as a furfit.model rule."""
    from ..model import ByDistance, ByHeight, ByRegion, Painted

    where, equals, value_text = text.rpartition("=")
    try:
        value = float(value_text)
    except ValueError:
        value = math.nan
    if not equals or not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"a rule is WHERE=VALUE (e.g. y<0.1=0, near(0,1,0,0.2)=0, image(m.png)=3), got {text!r}")
    where = where.strip()
    for kind, pattern in _RULES:
        match = pattern.fullmatch(where)
        if match is None:
            continue
        groups = match.groups()
        if kind == "height":
            bound = float(groups[2])
            return ByHeight(value, high=bound, axis=groups[0]) if groups[1] == "<" else ByHeight(value, low=bound, axis=groups[0])
        if kind == "near":
            return ByDistance(value, point=tuple(map(float, groups[:3])), radius=float(groups[3]))
        if kind == "box":
            corners = list(map(float, groups))
            return ByRegion(value, lower=tuple(corners[:3]), upper=tuple(corners[3:]))
        if kind == "all":
            return value
        return Painted(groups[0].strip(), low=0.0, high=value)
    raise argparse.ArgumentTypeError(f"unknown rule {where!r}; use x<N, y>N, near(x,y,z,r), box(x0,y0,z0,x1,y1,z1), all or image(PATH)")


def add_parser(subparsers) -> None:
    parser = add_command(
        subparsers, "prepare", run, help="make a mesh furry: fur texture coordinates, per-vertex fur, fins -> .fo",
        description="Load a mesh (OBJ, PLY, STL, OFF, glTF/GLB), give it fur texture coordinates by cube mapping "
        "(thesis eqs. 4.2-4.4 with the ch. 4.3.3 correction), per-vertex fur length, type and comb, and write a .fo "
        "model; a skinned glTF/GLB keeps its skeleton, joint weights and animations (fur from the bind pose). "
        "With --creature, write the built-in demo creature instead.",
    )  # fmt: skip
    parser.add_argument("mesh", nargs="?", type=Path, help="the input mesh (omit with --creature)")
    parser.add_argument("-o", "--output", type=Path, required=True, metavar="MODEL.fo", help="the .fo file to write")
    parser.add_argument("--creature", action="store_true", help="write the procedural demo creature (rabbit-like, three fur types)")
    parser.add_argument("--animated", action="store_true", help="with --creature: with the skeleton and clips (breathe, ear_twitch, hop) of data/creature.glb")
    parser.add_argument("--scale", type=number(1e-3, 1e4), default=4.0, metavar="S", help="fur-map repeats across the model's largest extent (eq. 4.4 sfact, default 4)")
    parser.add_argument("--length", type=number(0.0, 1e6), metavar="L", help="fur length in world units (default 3%% of the largest extent)")
    parser.add_argument("--type", dest="fur_type", type=number(0, 3, int), default=1, metavar="N", help="fur type of every vertex before the rules: 0 bald, 1-3 (default 1)")
    parser.add_argument("--type-rule", action="append", type=parse_rule, default=[], metavar="RULE", help="set fur types by rule, e.g. 'y<0.05=0' (repeatable, see docs/fo-format.md)")
    parser.add_argument("--length-rule", action="append", type=parse_rule, default=[], metavar="RULE", help="set fur lengths by rule, after --length (repeatable)")
    parser.add_argument("--comb", type=number(0.0, math.pi / 2), metavar="RADIANS", help="tilt of the hair from the normal towards --comb-toward (default 0; creature 0.6)")
    parser.add_argument("--comb-toward", type=_vector3, default=(0.0, -1.0, 0.0), metavar="X,Y,Z", help="direction the hair is combed towards (default 0,-1,0: down)")
    parser.add_argument("--mass", type=number(0.0, 1e6), metavar="M", help="per-vertex mass for the dynamics (default 1)")


def _vector3(text: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(part) for part in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected three comma-separated numbers, got {text!r}")
    return values  # type: ignore[return-value]


def run(args) -> dict:
    from ..model import animated_creature, demo_creature, load_gltf, load_mesh, prepare_gltf, prepare_mesh, save_fo, with_fur

    if args.output.suffix.lower() != ".fo":
        raise InvalidInput(f"output {args.output} must end in .fo")
    if args.animated and not args.creature:
        raise InvalidInput("--animated applies to --creature; a skinned MESH.glb keeps its own animations")
    lengths = ([] if args.length is None else [args.length]) + list(args.length_rule)
    started = time.perf_counter()
    notes: tuple[str, ...] = ()
    if args.creature:
        if args.mesh is not None:
            raise InvalidInput("give a MESH or --creature, not both")
        model = animated_creature() if args.animated else demo_creature()
        overrides = {
            "length": lengths or None,
            "fur_type": args.type_rule or None,
            "comb": args.comb,
            "comb_toward": args.comb_toward,
            "mass": args.mass,
        }
        model = with_fur(model, **overrides)
        report = None
        load_seconds = time.perf_counter() - started
    else:
        if args.mesh is None:
            raise InvalidInput("give a MESH to prepare, or --creature")
        gltf = load_gltf(args.mesh) if args.mesh.suffix.lower() in (".glb", ".gltf") else None
        mesh = load_mesh(args.mesh) if gltf is None else gltf.mesh
        notes = () if gltf is None else gltf.notes
        load_seconds = time.perf_counter() - started
        prepare = dict(
            sfact=args.scale,
            length=lengths or None,
            fur_type=args.fur_type,
            type_rule=args.type_rule,
            comb=args.comb or 0.0,
            comb_toward=args.comb_toward,
            mass=1.0 if args.mass is None else args.mass,
            skin_texture=f"{args.output.stem}_skin.png" if mesh.image is not None else None,
        )
        if gltf is None:
            model, report = prepare_mesh(mesh, **prepare)
        else:
            model, report, notes = prepare_gltf(gltf, **prepare)
    written = time.perf_counter()
    save_fo(model, args.output)
    result = {
        "output": str(args.output),
        "vertices": model.vertex_count,
        "faces": model.face_count,
        "tex_coords": len(model.tex_coords),
        "fin_edges": len(model.fin_edges),
        "whiskers": len(model.whiskers),
        "fur_types": _share(model),
        "skin_texture": model.skin_texture,
        "skeleton": _skeleton(model),
        "notes": list(notes),
        "repairs": [] if report is None else report.repairs,
        "boundary_edges": model.boundary_edges,
        "non_manifold_edges": 0 if report is None else report.non_manifold_edges,
        "inconsistent_edges": 0 if report is None else report.inconsistent_edges,
        "welded_vertices": 0 if report is None else report.welded_vertices,
        "corrected_faces": None if report is None else report.corrected_faces,
        "seconds": None if report is None else report.seconds,
        "load_seconds": load_seconds,
        "write_seconds": time.perf_counter() - written,
    }
    return result


def _skeleton(model) -> str:
    """One line on the model's rig: joints and clips, or that it is static."""
    rig = model.rig
    if rig is None:
        return "none (a static mesh)"
    clips = ", ".join(f"{a.name} ({a.duration:.3g} s)" for a in rig.animations) or "none"
    return f"{rig.joint_count} joints; animations: {clips}"


def _share(model) -> dict[str, float]:
    share = model.type_share()
    return {("bald" if kind == 0 else f"type{kind}"): round(value, 6) for kind, value in share.items()}


# --- inspect -----------------------------------------------------------------------


def inspect_model(path, *, sheet=None) -> dict:
    """Counts, bounds and fur-type shares of the ``.fo`` at ``path``; with ``sheet`` also
    a checkerboard render of its fur coordinates (PNG, headless GL)."""
    import numpy as np

    from ..model import read_fo

    model, header = read_fo(path)
    result = {
        "file": str(path),
        "format_version": header["version"],
        "vertices": model.vertex_count,
        "faces": model.face_count,
        "tex_coords": len(model.tex_coords),
        "edges": len(model.edges),
        "fin_edges": len(model.fin_edges),
        "boundary_edges": model.boundary_edges,
        "whiskers": len(model.whiskers),
        "bounds": model.bounds.astype(np.float64).round(6).tolist(),
        "fur_types": _share(model),
        "length": {"min": float(model.length.min()), "mean": float(model.length.mean()), "max": float(model.length.max())},
        "fur_uv_range": [model.tex_coords[:, 2:].min(axis=0).tolist(), model.tex_coords[:, 2:].max(axis=0).tolist()],
        "skin_texture": model.skin_texture,
        "skin_loaded": model.skin_image is not None,
        "skeleton": _skeleton(model),
    }
    if sheet is not None:
        from .._images import save_png

        if Path(sheet).suffix.lower() != ".png":
            raise InvalidInput(f"--sheet {sheet} must end in .png")
        save_png(sheet, render_checker(model))
        result["sheet"] = str(sheet)
    return result


def _look_at(eye, centre, up) -> "np.ndarray":
    import numpy as np

    forward = centre - eye
    forward /= np.linalg.norm(forward)
    side = np.cross(forward, up)
    side /= np.linalg.norm(side)
    true_up = np.cross(side, forward)
    view = np.eye(4)
    view[0, :3], view[1, :3], view[2, :3] = side, true_up, -forward
    view[:3, 3] = -view[:3, :3] @ eye
    return view


def render_checker(model, *, size: tuple[int, int] = (640, 480), view=(0.8, 0.5, 1.0), checks: float = 2.0, ctx=None) -> "np.ndarray":
    """The model's skin with its fur coordinates drawn as a checkerboard (``checks``
    squares per fur-map repeat), tinted by fur type, seen from direction ``view``
    (world, from the model's centre) with a perspective camera that frames the model.
    Headless GL (``furfit.render.create_context``; raises NoGLContext without GL).
    Returns (H, W, 3) float32 in [0, 1], row 0 at the top."""
    import moderngl
    import numpy as np

    from ..render import create_context
    from ..render._gl import program, read_rgb, set_uniform

    own = ctx is None
    ctx = create_context() if own else ctx
    width, height = size
    corners = model.faces.ravel()
    vertices = np.empty(len(corners), np.dtype([("p", "f4", 3), ("n", "f4", 3), ("uv", "f4", 2), ("type", "f4")]))
    vertices["p"], vertices["n"] = model.positions[corners], model.normals[corners]
    vertices["uv"] = model.tex_coords[model.face_tex.ravel(), 2:]
    vertices["type"] = model.fur_type[corners]
    low, high = model.bounds.astype(np.float64)
    centre, radius = 0.5 * (low + high), 0.5 * float(np.linalg.norm(high - low))
    direction = np.asarray(view, dtype=np.float64)
    direction /= np.linalg.norm(direction)
    fov = math.radians(35.0)
    distance = 0.85 * radius / math.sin(fov / 2)  # the bounding sphere is loose
    eye = centre + distance * direction
    up = np.array([0.0, 1.0, 0.0]) if abs(direction[1]) < 0.99 else np.array([0.0, 0.0, 1.0])
    near, far = max(distance - radius * 1.5, 1e-4 * distance), distance + radius * 1.5
    aspect, f = width / height, 1.0 / math.tan(fov / 2)
    projection = np.array([[f / max(aspect, 1.0), 0, 0, 0], [0, f * min(aspect, 1.0), 0, 0],
                           [0, 0, (far + near) / (near - far), 2 * far * near / (near - far)], [0, 0, -1, 0]])  # fmt: skip
    previous = ctx.fbo or ctx.detect_framebuffer(0)  # re-bound before ours is released
    resources = []
    try:
        prog = program(ctx, "checker.vert", "checker.frag")
        buffer = ctx.buffer(vertices.tobytes())
        resources.append(buffer)
        vao = ctx.vertex_array(prog, [(buffer, "3f 3f 2f 1f", "in_position", "in_normal", "in_fur_uv", "in_type")])
        resources.append(vao)
        colour = ctx.texture((width, height), 4, dtype="f4")
        depth = ctx.depth_renderbuffer((width, height))
        fbo = ctx.framebuffer([colour], depth)
        resources += [fbo, colour, depth]
        set_uniform(prog, "view_projection", projection @ _look_at(eye, centre, up))
        light = direction + np.array([0.3, 0.6, 0.0])
        set_uniform(prog, "to_light", light / np.linalg.norm(light))
        set_uniform(prog, "checks", float(checks))
        set_uniform(prog, "ambient", 0.3)
        fbo.use()
        ctx.viewport = (0, 0, width, height)
        fbo.clear(1.0, 1.0, 1.0, 1.0, depth=1.0)
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.disable(moderngl.CULL_FACE | moderngl.BLEND)
        vao.render(moderngl.TRIANGLES)
        return read_rgb(fbo)
    finally:
        previous.use()
        for resource in reversed(resources):
            resource.release()
        if own:
            ctx.release()


# --- bench -------------------------------------------------------------------------


def _knot(segments: int = 100, sides: int = 10):
    """A (2, 3) torus-knot tube, ``2·segments·sides`` triangles (trimesh.creation has no
    knot; this matches the thesis's 2,000-polygon knot)."""
    import numpy as np

    s = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    r = 2.0 + np.cos(3 * s)
    curve = np.stack([r * np.cos(2 * s), r * np.sin(2 * s), -np.sin(3 * s)], axis=1)
    tangent = np.roll(curve, -1, axis=0) - np.roll(curve, 1, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.cross(tangent, [0.0, 0.0, 1.0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    binormal = np.cross(tangent, normal)
    a = np.linspace(0.0, 2 * np.pi, sides, endpoint=False)
    ring = 0.4 * (np.cos(a)[None, :, None] * normal[:, None] + np.sin(a)[None, :, None] * binormal[:, None])
    positions = (curve[:, None] + ring).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(segments), np.arange(sides), indexing="ij")
    p00, p01 = i * sides + j, i * sides + (j + 1) % sides
    p10, p11 = ((i + 1) % segments) * sides + j, ((i + 1) % segments) * sides + (j + 1) % sides
    faces = np.concatenate([np.stack([p00, p10, p11], -1).reshape(-1, 3), np.stack([p00, p11, p01], -1).reshape(-1, 3)])
    return positions, faces


def _bench_meshes(max_faces: int, bunny: Path | None):
    """(name, thesis seconds or None, mesh) rows: table 4.4's models, the Stanford bunny,
    then icospheres for the scaling curve up to ``max_faces``."""
    import numpy as np
    import trimesh

    from ..model import load_mesh
    from ..model._creature import creature_mesh

    def arrays(mesh):
        return np.asarray(mesh.vertices), np.asarray(mesh.faces)

    yield "sphere", THESIS_TABLE_4_4["sphere"], arrays(trimesh.creation.uv_sphere(count=(8, 8)))
    yield "torus", THESIS_TABLE_4_4["torus"], arrays(trimesh.creation.torus(1.0, 0.3, major_sections=24, minor_sections=9))
    yield "knot", THESIS_TABLE_4_4["knot"], _knot()
    yield "rabbit (demo creature)", THESIS_TABLE_4_4["rabbit"], creature_mesh()
    if bunny is not None and bunny.exists():
        yield "stanford bunny", None, load_mesh(bunny)
    for level in range(3, 9):
        faces = 20 * 4**level
        if faces > max_faces:
            break
        yield f"icosphere {faces:,}", None, arrays(trimesh.creation.icosphere(subdivisions=level))


def add_bench(bench_subparsers) -> None:
    parser = add_command(bench_subparsers, "prepare", run_bench, help="time mesh preparation against the thesis's table 4.4")
    parser.add_argument("--max-faces", type=number(1000, 5_000_000, int), default=1_400_000, metavar="N", help="largest icosphere of the scaling curve (default 1,400,000 faces)")
    parser.add_argument("--bunny", type=Path, default=BUNNY, metavar="OBJ", help=f"the Stanford bunny (default {BUNNY}; skipped when absent)")
    parser.add_argument("--repeats", type=number(1, 1000, int), default=None, metavar="N", help="timed runs per row, best kept (default: more for small meshes)")


def run_bench(args) -> dict:
    from ..model import prepare_mesh

    rows = []
    meshes = list(_bench_meshes(args.max_faces, args.bunny))
    for name, thesis, mesh in progress(meshes, desc="bench prepare"):
        model, report = prepare_mesh(mesh)  # warm-up (and the face count after repairs)
        repeats = args.repeats or max(3, min(50, 200_000 // max(report.input_faces, 1)))
        best = min(prepare_mesh(mesh)[1].seconds for _ in range(repeats))
        rows.append({
            "name": name,
            "faces": report.faces,
            "seconds": best,
            "ns_per_face": best / report.faces * 1e9,
            "thesis_faces": None if thesis is None else thesis[0],
            "thesis_seconds": None if thesis is None else thesis[1],
            "repeats": repeats,
            "corrected_faces": report.corrected_faces,
            "repairs": report.repairs,
        })  # fmt: skip
    scaling = [row for row in rows if row["name"].startswith("icosphere")]
    result = {
        "rows": rows,
        "target": "Stanford bunny (27,864 faces) <= 0.050 s, parsing excluded; linear to 1 M faces",
        "linearity": None if len(scaling) < 2 else scaling[-1]["ns_per_face"] / scaling[0]["ns_per_face"],
    }
    return result  # without --json: the table of furfit._cli._bench (table 4.4 beside ours)
