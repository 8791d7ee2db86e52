"""The ``.fo`` furry-model file (FurGLe obj, thesis ch. 4.3.1), read and written.

The thesis's three line kinds, exactly as ch. 4.3.1 gives them, with direct (1-based,
never negative/relative) references as in ``.obj``::

    v x y z nx ny nz length fur_type      one per vertex (fur_type an integer, 0 bald)
    t colour_u colour_v fur_u fur_v       one per texture coordinate
    p v1/t1 v2/t2 v3/t3                   one per triangle

furfit adds lines that start with ``#`` so that a thesis reader, skipping comments as an
``.obj`` reader does, still loads the file::

    #furfit version 1                     format version (absent: a thesis file)
    #furfit counts V T F W                line counts, so truncation is detected
    #furfit skin NAME                     colour image, relative to the .fo's folder
    #c dx dy dz mass                      one per vertex, in order: combed direction, mass
    #w vertex length                      one per whisker (1-based vertex)

and, for a skinned model (issue 19; an older furfit skips them as comments too)::

    #furfit rig J A K                     joints, animations, animation keys
    #b parent tx ty tz qx qy qz qw sx sy sz ibm(16, row-major)   one per joint (parent 1-based, 0 root)
    #bn NAME                              one per joint, in order
    #br m(16, row-major)                  the world matrix above the root joints
    #j j1 j2 j3 j4 w1 w2 w3 w4            one per vertex, in order (joints 1-based)
    #a NAME                               one per animation
    #k anim joint path interp time x y z w   one per key (path 0 translation, 1 rotation,
                                          2 scale; interp 0 linear, 1 step)

Any other ``#`` line is a comment. See docs/fo-format.md.
"""

from __future__ import annotations

import io
import os
import re
from pathlib import Path

import numpy as np

from .. import __version__
from .._errors import CorruptFile, FurfitError, InvalidInput, UnsupportedVersion, _short, check_limit
from .._io import read_text, write_files_atomic
from ._mesh import FUR_TYPES, WHISKER_DTYPE, FurModel

#: The newest format version this furfit reads and the one it writes.
FO_VERSION = 1

_FACE = re.compile(r"\s*p\s+(\d+)/(\d+)\s+(\d+)/(\d+)\s+(\d+)/(\d+)\s*", re.ASCII)
# keyword -> (number of numbers after it, what a line holds) for the numeric line kinds
_KINDS = {
    "v": (8, "x y z nx ny nz length fur_type"),
    "t": (4, "colour_u colour_v fur_u fur_v"),
    "#c": (4, "dx dy dz mass"),
    "#w": (2, "vertex length"),
    "#b": (27, "parent tx ty tz qx qy qz qw sx sy sz and 16 inverse-bind numbers"),
    "#br": (16, "a 4x4 matrix, row-major"),
    "#j": (8, "j1 j2 j3 j4 w1 w2 w3 w4"),
    "#k": (9, "animation joint path interpolation time x y z w"),
}
#: The rig's line kinds (read only with a '#furfit rig' header line).
_RIG_TEXT = ("#bn", "#a")


_FLOAT32_MAX = float(np.finfo(np.float32).max)


def _fail(path, line: int, message: str) -> CorruptFile:
    return CorruptFile(f"{path}: line {line}: {message}")


def _numbers(path, lines: list[str], numbers: list[int], keyword: str) -> np.ndarray:
    """Parse the numeric lines of one kind into an (N, k) float64 array; any malformed
    line raises :class:`CorruptFile` naming its line number."""
    count, layout = _KINDS[keyword]
    if not lines:
        return np.zeros((0, count))
    rest = [line.split(None, 1)[1] if " " in line or "\t" in line else "" for line in lines]
    if not all(rest):  # loadtxt skips blank lines: a bare 'v' would shift every line number after it
        raise _fail(path, numbers[rest.index("")], f"'{keyword}' needs {count} numbers ({layout}), got 0")
    try:
        data = np.loadtxt(rest, dtype=np.float64, ndmin=2, comments=None)
        if data.shape[1] != count:
            raise ValueError
    except ValueError:
        for text, number in zip(rest, numbers):
            fields = text.split()
            if len(fields) != count:
                raise _fail(path, number, f"'{keyword}' needs {count} numbers ({layout}), got {len(fields)}") from None
            for field in fields:
                try:
                    float(field)
                    if not field.isascii():  # float() takes Arabic-Indic and other Unicode digits
                        raise ValueError
                except ValueError:
                    raise _fail(path, number, f"'{keyword}': {_short(field)} is not a number (ASCII digits, as in 1.5e-3)") from None
        raise CorruptFile(f"{path}: unreadable '{keyword}' lines") from None
    # float32 is what the model keeps: larger values would overflow (with numpy's warning) later
    bad = ~(np.abs(data) <= _FLOAT32_MAX).all(axis=1)  # also NaN
    if bad.any():
        row = int(np.argmax(bad))
        raise _fail(path, numbers[row], f"'{keyword}' has a NaN or infinite value, or one beyond float32 (> 3.4e38): {_short(float(data[row][~(np.abs(data[row]) <= _FLOAT32_MAX)][0]))}")
    return data


def _faces(path, lines: list[str], numbers: list[int]) -> np.ndarray:
    """``p v1/t1 v2/t2 v3/t3`` lines -> (F, 6) int64 (1-based as written)."""
    if not lines:
        return np.zeros((0, 6), np.int64)
    for line, number in zip(lines, numbers):
        if _FACE.fullmatch(line) is None:
            if re.search(r"-\d", line):
                raise _fail(path, number, "relative (negative) references are not allowed; .fo references are direct")
            raise _fail(path, number, "a polygon must be 'p v1/t1 v2/t2 v3/t3' (a triangle, 1-based vertex/texture references)")
    tokens = " ".join(lines).replace("p", " ").replace("/", " ").split()
    # A reference too long for int64 cannot name an existing entry: clamp it so the
    # range check below reports it as missing.
    tokens = [token if len(token) <= 18 else "999999999999999999" for token in tokens]
    return np.array(tokens, dtype=np.int64).reshape(-1, 6)


def _is_integer(text: str) -> bool:
    """ASCII digits only: ``str.isdigit`` also accepts '²', which ``int`` refuses."""
    return text.isascii() and text.isdigit()


def _header(path, value: str, number: int, header: dict) -> None:
    fields = value.split()
    key = fields[0] if fields else ""
    if key in header:
        raise _fail(path, number, f"'#furfit {key}' appears twice")
    if key == "version":
        if len(fields) != 2 or not _is_integer(fields[1]):
            raise _fail(path, number, "'#furfit version' needs one integer")
        version = int(fields[1])
        if version > FO_VERSION:
            raise UnsupportedVersion(f"{path}: line {number}: .fo format version {version}; this furfit reads up to {FO_VERSION}", hint="upgrade furfit")
        header[key] = version
    elif key == "counts":
        if len(fields) != 5 or not all(_is_integer(field) for field in fields[1:]):
            raise _fail(path, number, "'#furfit counts' needs four integers: vertices, texture coordinates, polygons, whiskers")
        header[key] = tuple(int(field) for field in fields[1:])
    elif key == "rig":
        if len(fields) != 4 or not all(_is_integer(field) for field in fields[1:]):
            raise _fail(path, number, "'#furfit rig' needs three integers: joints, animations, animation keys")
        header[key] = tuple(int(field) for field in fields[1:])
    elif key == "skin":
        name = value[len("skin"):].strip()
        if not name:
            raise _fail(path, number, "'#furfit skin' needs a file name")
        header[key] = name
    # other '#furfit' keys are comments for forward compatibility within a version


def read_fo(path: str | os.PathLike, *, load_skin: bool = True) -> tuple[FurModel, dict]:
    """Read a ``.fo`` file; returns (model, header) with header keys ``version`` (0 for
    a thesis file), ``counts`` and ``skin`` where present. Every malformed, inconsistent
    or truncated line raises :class:`~furfit.CorruptFile` naming the line; a format
    newer than this furfit raises :class:`~furfit.UnsupportedVersion`."""
    text = read_text(path, what=".fo model")
    lines = text.split("\n")
    groups: dict[str, tuple[list[str], list[int]]] = {kind: ([], []) for kind in ("v", "t", "p", "#c", "#w", "#b", "#br", "#j", "#k", *_RIG_TEXT)}
    header: dict = {}
    for index, line in enumerate(lines):
        stripped = line.strip()
        if not stripped:
            continue
        keyword = stripped.split(None, 1)[0]
        if keyword in groups:
            groups[keyword][0].append(stripped)
            groups[keyword][1].append(index + 1)
        elif keyword == "#furfit":
            _header(path, stripped[len("#furfit"):].strip(), index + 1, header)
        elif not keyword.startswith("#"):
            hint = " (an .obj file? convert it with 'furfit prepare')" if keyword in ("f", "vn", "vt", "o", "g", "s", "mtllib", "usemtl") else ""
            raise _fail(path, index + 1, f"unknown line kind {keyword[:20]!r}{hint}")
    header.setdefault("version", 0)
    counts = {kind: len(groups[kind][0]) for kind in groups}
    if "counts" in header:
        expected = dict(zip(("v", "t", "p", "#w"), header["counts"]))
        for kind, label in (("v", "vertices"), ("t", "texture coordinates"), ("p", "polygons"), ("#w", "whiskers")):
            if counts[kind] != expected[kind]:
                raise CorruptFile(f"{path}: header promises {expected[kind]:,} {label} but the file has {counts[kind]:,} (truncated or edited?)")
    if counts["v"] == 0 or counts["t"] == 0 or counts["p"] == 0:
        raise CorruptFile(f"{path}: no model: {counts['v']} vertices, {counts['t']} texture coordinates, {counts['p']} polygons (truncated or not a .fo file?)")
    for kind, name in (("v", "mesh_vertices"), ("p", "mesh_faces")):
        check_limit(name, counts[kind], what=str(path))

    vertices = _numbers(path, *groups["v"], "v")
    fur_type = vertices[:, 7]
    v_numbers = groups["v"][1]
    wrong = (fur_type != np.round(fur_type)) | (fur_type < 0) | (fur_type > FUR_TYPES)
    if wrong.any():
        raise _fail(path, v_numbers[int(np.argmax(wrong))], f"fur_type must be an integer 0..{FUR_TYPES} (0 bald), got {fur_type[wrong][0]:g}")
    if (vertices[:, 6] < 0).any():
        raise _fail(path, v_numbers[int(np.argmax(vertices[:, 6] < 0))], "fur length must be >= 0")
    zero = (vertices[:, 3:6] ** 2).sum(axis=1) < 1e-24
    if zero.any():
        raise _fail(path, v_numbers[int(np.argmax(zero))], "the vertex normal is zero")
    tex = _numbers(path, *groups["t"], "t")
    polygons = _faces(path, *groups["p"])
    V, T = len(vertices), len(tex)
    for column, bound, label in ((slice(0, None, 2), V, "vertex"), (slice(1, None, 2), T, "texture coordinate")):
        refs = polygons[:, column]
        outside = ((refs < 1) | (refs > bound)).any(axis=1)
        if outside.any():
            row = int(np.argmax(outside))
            value = refs[row][(refs[row] < 1) | (refs[row] > bound)][0]
            raise _fail(path, groups["p"][1][row], f"{label} {value} does not exist (the file has {bound:,}; references are 1-based)")
    faces, face_tex = polygons[:, 0::2] - 1, polygons[:, 1::2] - 1
    repeated = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    if repeated.any():
        raise _fail(path, groups["p"][1][int(np.argmax(repeated))], "a polygon uses the same vertex twice")

    direction = mass = None
    extra = _numbers(path, *groups["#c"], "#c")
    if len(extra):
        if len(extra) != V:
            raise CorruptFile(f"{path}: {len(extra):,} '#c' (direction, mass) lines for {V:,} vertices; there must be one per vertex")
        zero = (extra[:, :3] ** 2).sum(axis=1) < 1e-24
        if zero.any():
            raise _fail(path, groups["#c"][1][int(np.argmax(zero))], "the hair direction is zero")
        if (extra[:, 3] < 0).any():
            raise _fail(path, groups["#c"][1][int(np.argmax(extra[:, 3] < 0))], "mass must be >= 0")
        direction, mass = extra[:, :3], extra[:, 3]
    whisker_rows = _numbers(path, *groups["#w"], "#w")
    whiskers = np.zeros(len(whisker_rows), WHISKER_DTYPE)
    if len(whisker_rows):
        index = whisker_rows[:, 0]
        wrong = (index != np.round(index)) | (index < 1) | (index > V) | (whisker_rows[:, 1] < 0)
        if wrong.any():
            raise _fail(path, groups["#w"][1][int(np.argmax(wrong))], f"a whisker needs a vertex 1..{V:,} and a length >= 0")
        whiskers["vertex"], whiskers["length"] = index - 1, whisker_rows[:, 1]

    skin_name = header.get("skin")
    try:
        skin_image = _read_skin(Path(path).parent / skin_name) if (skin_name and load_skin) else None
    except FurfitError as error:  # named from the .fo: the user opened that, not the image
        raise type(error)(f"{path}: its skin image {skin_name!r}: {error}", hint=error.hint) from None
    stray = [kind for kind in ("#b", "#bn", "#br", "#j", "#a", "#k") if groups[kind][0]]
    if stray and "rig" not in header:
        raise _fail(path, groups[stray[0]][1][0], f"a '{stray[0]}' rig line but no '#furfit rig' header line")
    rig = _read_rig(path, groups, header, V) if "rig" in header else None
    try:
        model = FurModel(
            positions=vertices[:, :3],
            normals=vertices[:, 3:6],
            length=vertices[:, 6],
            fur_type=fur_type.astype(np.int8),
            tex_coords=tex,
            faces=faces,
            face_tex=face_tex,
            direction=direction,
            mass=mass,
            whiskers=whiskers,
            skin_texture=skin_name,
            skin_image=skin_image,
            rig=rig,
        )
    except InvalidInput as error:  # every check above should make this unreachable
        raise CorruptFile(f"{path}: {error}") from None
    return model, header


def _read_rig(path, groups: dict, header: dict, V: int):
    """The :class:`~furfit.model.Rig` of the ``#b``/``#bn``/``#br``/``#j``/``#a``/``#k``
    lines, checked against the ``#furfit rig`` counts."""
    from ._skin import INTERPOLATIONS, PATHS, Animation, Channel, Rig

    J, A, K = header["rig"]
    expected = {"#b": J, "#bn": J, "#br": 1, "#j": V, "#a": A, "#k": K}
    for kind, count in expected.items():
        if len(groups[kind][0]) != count:
            raise CorruptFile(f"{path}: {len(groups[kind][0]):,} '{kind}' lines where the rig needs {count:,} (truncated or edited?)")
    bones = _numbers(path, *groups["#b"], "#b")
    names = [line.split(None, 1)[1].strip() if len(line.split()) == 2 else "" for line in groups["#bn"][0]]
    if "" in names:
        raise _fail(path, groups["#bn"][1][names.index("")], "'#bn' needs one joint name with no white space")
    weights = _numbers(path, *groups["#j"], "#j")
    keys = _numbers(path, *groups["#k"], "#k")
    animation_names = [line[len("#a"):].strip() for line in groups["#a"][0]]
    integer_columns = ((bones[:, :1], 0, J, "#b", "parent joint"), (weights[:, :4], 1, J, "#j", "joint"),
                       (keys[:, :1], 1, A, "#k", "animation"), (keys[:, 1:2], 1, J, "#k", "joint"),
                       (keys[:, 2:3], 0, len(PATHS) - 1, "#k", "path"), (keys[:, 3:4], 0, len(INTERPOLATIONS) - 1, "#k", "interpolation"))  # fmt: skip
    for column, low, high, kind, label in integer_columns:
        wrong = ((column != np.round(column)) | (column < low) | (column > high)).any(axis=1)
        if wrong.any():
            raise _fail(path, groups[kind][1][int(np.argmax(wrong))], f"'{kind}' {label} must be an integer {low}..{high}")
    order = np.lexsort((keys[:, 4], keys[:, 2], keys[:, 1], keys[:, 0])) if K else np.zeros(0, np.int64)
    channels: list[list] = [[] for _ in range(A)]
    if K:
        sorted_keys = keys[order]
        starts = np.flatnonzero(np.r_[True, (np.diff(sorted_keys[:, :3], axis=0) != 0).any(axis=1)])
        for start, stop in zip(starts, np.r_[starts[1:], K]):  # one Python step per channel, not per key
            rows = sorted_keys[start:stop]
            animation, joint, kind = int(rows[0, 0]) - 1, int(rows[0, 1]) - 1, PATHS[int(rows[0, 2])]
            if len(np.unique(rows[:, 3])) != 1:
                raise CorruptFile(f"{path}: animation {animation + 1}, joint {joint + 1}, {kind}: keys mix interpolations")
            try:
                channels[animation].append(Channel(joint, kind, rows[:, 4], rows[:, 5 : 9 if kind == "rotation" else 8], INTERPOLATIONS[int(rows[0, 3])]))
            except InvalidInput as error:
                raise CorruptFile(f"{path}: animation {animation + 1}: {error}") from None
    try:
        return Rig(
            joints=weights[:, :4].astype(np.int32) - 1,
            weights=weights[:, 4:],
            names=tuple(names),
            parents=bones[:, 0].astype(np.int32) - 1,
            rest=bones[:, 1:11],
            inverse_bind=bones[:, 11:].reshape(J, 4, 4),
            root=_numbers(path, *groups["#br"], "#br").reshape(4, 4),
            animations=tuple(Animation(name, tuple(found)) for name, found in zip(animation_names, channels)),
        )
    except InvalidInput as error:
        raise CorruptFile(f"{path}: the rig: {error}") from None


def _read_skin(path: Path) -> np.ndarray | None:
    """The skin image named by a .fo, as uint8 RGB, or ``None`` if the file is absent
    (the model still loads; a viewer falls back to a flat colour)."""
    if not path.exists():
        return None
    from .._images import load_image

    return np.round(load_image(path) * 255.0).astype(np.uint8)


def load_fo(path: str | os.PathLike) -> FurModel:
    """Read a ``.fo`` furry model (see :func:`read_fo`)."""
    return read_fo(path)[0]


def _rows(fmt: str, array: np.ndarray) -> str:
    """One formatted line per row (``%`` formatting, fast enough for millions of rows)."""
    if len(array) == 0:
        return ""
    return "\n".join(map(fmt.__mod__, map(tuple, array.tolist()))) + "\n"


def fo_text(model: FurModel, *, skin_texture: str | None = None) -> str:
    """The ``.fo`` text of ``model``; floats written with 9 significant digits, which
    round-trips float32 exactly."""
    V, T, F, W = model.vertex_count, len(model.tex_coords), model.face_count, len(model.whiskers)
    skin = skin_texture if skin_texture is not None else model.skin_texture
    out = io.StringIO()
    out.write(f"# .fo furry model (FurGLe obj, thesis ch. 4.3.1) written by furfit {__version__}\n")
    out.write(f"#furfit version {FO_VERSION}\n#furfit counts {V} {T} {F} {W}\n")
    if skin:
        out.write(f"#furfit skin {skin}\n")
    rig = model.rig
    if rig is not None:
        keys = _key_rows(rig)
        out.write(f"#furfit rig {rig.joint_count} {len(rig.animations)} {len(keys)}\n")
    vertex_rows = np.concatenate([model.positions, model.normals, model.length[:, None]], axis=1).astype(np.float64)
    vertex_rows = np.concatenate([vertex_rows, model.fur_type[:, None].astype(np.float64)], axis=1)
    out.write(_rows("v %.9g %.9g %.9g %.9g %.9g %.9g %.9g %d", vertex_rows))
    out.write(_rows("t %.9g %.9g %.9g %.9g", model.tex_coords.astype(np.float64)))
    refs = np.empty((F, 6), np.int64)
    refs[:, 0::2], refs[:, 1::2] = model.faces + 1, model.face_tex + 1
    out.write(_rows("p %d/%d %d/%d %d/%d", refs))
    extra = np.concatenate([model.direction, model.mass[:, None]], axis=1).astype(np.float64)
    out.write(_rows("#c %.9g %.9g %.9g %.9g", extra))
    whiskers = np.stack([model.whiskers["vertex"].astype(np.float64) + 1, model.whiskers["length"].astype(np.float64)], axis=1)
    out.write(_rows("#w %d %.9g", whiskers))
    if rig is not None:
        bones = np.concatenate([rig.parents[:, None] + 1.0, rig.rest, rig.inverse_bind.reshape(-1, 16)], axis=1).astype(np.float64)
        out.write(_rows("#b %d" + " %.9g" * 26, bones))
        out.write("".join(f"#bn {name}\n" for name in rig.names))
        out.write(_rows("#br" + " %.9g" * 16, rig.root.reshape(1, 16).astype(np.float64)))
        out.write(_rows("#j %d %d %d %d %.9g %.9g %.9g %.9g", np.concatenate([rig.joints + 1.0, rig.weights], axis=1).astype(np.float64)))
        out.write("".join(f"#a {animation.name}\n" for animation in rig.animations))
        out.write(_rows("#k %d %d %d %d %.9g %.9g %.9g %.9g %.9g", keys))
    return out.getvalue()


def _key_rows(rig) -> np.ndarray:
    """(K, 9) float64 ``#k`` rows: every key of every channel of every animation."""
    from ._skin import INTERPOLATIONS, PATHS

    blocks = []
    for a, animation in enumerate(rig.animations):
        for channel in animation.channels:
            values = np.zeros((len(channel.times), 4))
            values[:, : channel.values.shape[1]] = channel.values
            ids = np.array([a + 1, channel.joint + 1, PATHS.index(channel.path), INTERPOLATIONS.index(channel.interpolation)], np.float64)
            blocks.append(np.concatenate([np.broadcast_to(ids, (len(values), 4)), channel.times[:, None].astype(np.float64), values], axis=1))
    return np.concatenate(blocks) if blocks else np.zeros((0, 9))


def save_fo(model: FurModel, path: str | os.PathLike) -> Path:
    """Write ``model`` to ``path`` (a ``.fo``) atomically; returns the path.

    When the model has a ``skin_image``, it is written too, as the image named by
    ``skin_texture`` (default ``<stem>_skin.png``) beside the ``.fo``; the two files are
    committed together or not at all (``furfit._io.write_files_atomic``).
    """
    target = Path(path)
    files: dict[Path, bytes | str] = {}
    if not isinstance(model, FurModel):
        raise InvalidInput(f"save_fo needs a FurModel, got {type(model).__name__}")
    skin = model.skin_texture
    if model.skin_image is not None:
        skin = skin or f"{target.stem}_skin.png"
        skin_path = target.parent / skin
        if Path(skin).is_absolute() or ".." in Path(skin).parts:
            raise InvalidInput(f"skin_texture {skin!r} must be a file name relative to the .fo's folder")
        if not skin_path.parent.exists():
            raise InvalidInput(f"cannot write the skin image {skin_path}: folder {skin_path.parent} does not exist")
        from .._images import FORMATS, encode_image

        fmt = FORMATS.get(skin_path.suffix.lower(), "PNG")  # a loaded skin's own name, e.g. .bmp, keeps PNG bytes
        files[skin_path] = encode_image(model.skin_image, format=fmt, what=f"skin image {skin_path}")
    files[target] = fo_text(model, skin_texture=skin)
    write_files_atomic(files)
    return target


