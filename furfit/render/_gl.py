"""The ModernGL fur pipeline's shared parts and the GL render of a flat fur patch.

The GLSL 3.30 programs live in ``glsl/*.glsl``; each includes ``glsl/shading.glsl`` (the
line-for-line mirror of :mod:`furfit.render._shading`), so no shader writes its own
lighting formula. One fur program (``fur.vert``/``fur.frag``) draws the shells and fins of
a model and the shells of the flat patch; ``skin.*`` draws the base mesh.
"""

from __future__ import annotations

import functools
import re
import weakref
from pathlib import Path

import numpy as np

from .._errors import InvalidInput
from ..model._bend import THESIS_BEND, BendCoefficients
from ._patch import PatchView
from ._shading import LightingWeights

GLSL_DIR = Path(__file__).with_name("glsl")
_INCLUDE = re.compile(r'^#include\s+"([^"]+)"\s*$', re.MULTILINE)

#: One vertex of the fur program (shells and fins; see ``glsl/fur.vert`` for each field).
FUR_VERTEX = np.dtype(
    [
        ("position", "f4", 3),
        ("direction", "f4", 3),
        ("tangent_u", "f4", 3),
        ("tangent_v", "f4", 3),
        ("fur_uv", "f4", 2),
        ("colour_uv", "f4", 2),
        ("length", "f4"),
        ("type", "f4"),
        ("kind", "f4"),
        ("vertex", "i4"),
    ]
)
FUR_FORMAT = ("3f 3f 3f 3f 2f 2f 1f 1f 1f 1i", "in_position", "in_direction", "in_tangent_u", "in_tangent_v",
              "in_fur_uv", "in_colour_uv", "in_length", "in_type", "in_kind", "in_vertex")  # fmt: skip
#: Values of ``FUR_VERTEX['kind']``.
SHELL_VERTEX, FIN_TOP, FIN_BOTTOM = 0.0, 1.0, 2.0

#: One vertex of the skin program.
SKIN_VERTEX = np.dtype([("position", "f4", 3), ("normal", "f4", 3), ("fur_uv", "f4", 2), ("colour_uv", "f4", 2), ("type", "f4")])
SKIN_FORMAT = ("3f 3f 2f 2f 1f", "in_position", "in_normal", "in_fur_uv", "in_colour_uv", "in_type")

#: Clip-space depth nudge of the fur towards the eye (shell 0 lies on the skin).
FUR_DEPTH_BIAS = 2e-5
#: Forces are stored in a texture this many texels wide (``fur.vert`` fetches by index).
FORCE_TEXTURE_WIDTH = 1024


def glsl_source(name: str, defines: tuple[str, ...] = ()) -> str:
    """The text of ``glsl/<name>`` with each ``#include "file"`` line replaced by that file,
    and a ``#define NAME`` line after the ``#version`` line for each of ``defines``."""
    path = GLSL_DIR / name
    text = _INCLUDE.sub(lambda match: glsl_source(match.group(1)), path.read_text(encoding="utf-8"))
    if defines:
        version, _, rest = text.partition("\n")
        text = "\n".join([version, *(f"#define {d}" for d in defines), rest])
    return text


_PROGRAMS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def program(ctx, vertex: str, fragment: str, defines: tuple[str, ...] = ()):
    """The program linked from ``glsl/<vertex>`` and ``glsl/<fragment>`` (both compiled with
    ``defines``), cached per context."""
    cache = _PROGRAMS.setdefault(ctx, {})
    key = (vertex, fragment, tuple(defines))
    if key not in cache:
        cache[key] = ctx.program(vertex_shader=glsl_source(vertex, defines), fragment_shader=glsl_source(fragment, defines))
    return cache[key]


def make_current(ctx) -> None:
    """Make ``ctx`` this thread's current GL context.

    ModernGL sends every call to whichever context is current, not to the one it is called
    on: once a second context exists (:func:`default_context`, or another command's), the
    first one's calls land in the second, where its program and buffer names mean other
    objects or nothing. So every entry point that makes, draws or frees GL objects calls
    this first (about 1 µs). ``with ctx:`` is no substitute: glcontext's exit leaves no
    context current rather than the previous one.
    """
    ctx.__enter__()


_DEFAULT_CONTEXT = None


def default_context():
    """One headless context per process, created on first use (raises ``NoGLContext``)."""
    global _DEFAULT_CONTEXT
    from ._context import create_context, refuse_if_disabled

    refuse_if_disabled()  # the switch holds for a context made before it was set too
    if _DEFAULT_CONTEXT is None:
        _DEFAULT_CONTEXT = create_context()
    return _DEFAULT_CONTEXT


_LAYOUT_TOKEN = re.compile(r"^(\d*)([fiu])$")


def vertex_content(prog, buffer, layout: str, *names: str) -> tuple:
    """``(buffer, layout, *names)`` for ``ctx.vertex_array`` with the attributes ``prog``
    does not use (the linker drops them, e.g. the tangents of the per-vertex-lit fur)
    turned into padding. ModernGL's ``skip_errors`` is no substitute: it binds a missing
    name to location −1 (the program's ``gl_InstanceID`` entry), a GL_INVALID_VALUE.
    ``layout`` is 4-byte tokens (``3f``, ``1i``) with an optional ``/i`` or ``/v`` at the end."""
    body, slash, divisor = layout.partition("/")
    tokens = body.split()
    if len(tokens) != len(names):
        raise ValueError(f"layout {layout!r} has {len(tokens)} attributes, {len(names)} names given")
    kept_tokens, kept_names = [], []
    for token, name in zip(tokens, names):
        match = _LAYOUT_TOKEN.match(token)
        if match is None:
            raise ValueError(f"layout token {token!r} is not a count of 4-byte values")
        if name in prog:
            kept_tokens.append(token)
            kept_names.append(name)
        else:
            kept_tokens.append(f"{4 * int(match.group(1) or 1)}x")
    return (buffer, " ".join(kept_tokens) + slash + divisor, *kept_names)


def set_uniform(prog, name: str, value) -> None:
    """Set uniform ``name`` if the linker kept it (unused uniforms are optimised away)."""
    member = prog.get(name, None)  # a dict look-up: ``name in prog`` walks every member
    if member is not None:
        array = np.asarray(value)
        if array.shape == (4, 4):  # row-major M @ x to GL's column-major
            member.write(np.ascontiguousarray(array.T, dtype="f4").tobytes())
        elif array.ndim == 0:
            member.value = array.item()
        else:
            member.value = tuple(float(x) for x in array.ravel())


def weight_uniforms(weights: LightingWeights) -> dict[str, float]:
    """The ``LightingWeights`` struct uniform of ``shading.glsl``, {uniform name: value}
    (read once: an equinox field costs tens of µs a read)."""
    fields = ("ambient", "diffuse", "lambert", "specular", "exponent", "shell_shadow_offset", "fin_shadow_offset", "pore_darkening", "occlusion")
    return {f"weights.{field}": float(getattr(weights, field)) for field in fields}


def set_weights(prog, weights: LightingWeights) -> None:
    """The ``LightingWeights`` struct uniform of ``shading.glsl``."""
    for name, value in weight_uniforms(weights).items():
        set_uniform(prog, name, value)


def _check_maps(name: str, array, ndim: int) -> np.ndarray:
    array = np.asarray(array)
    if array.dtype != np.uint8 or array.ndim != ndim or array.shape[-1] != 3 or 0 in array.shape:
        raise InvalidInput(f"type set {name} must be a uint8 array of {ndim} axes ending in 3 channels, got {array.dtype} {array.shape}")
    return array


def _stretch_fin(fin: np.ndarray, height: int, width: int) -> np.ndarray:
    """The (FH, FW, 3) fin map resampled (nearest) to (height, width) so that it can be the
    last layer of the shell texture array; fin v = height along the hair in [0, 1]."""
    rows = (np.arange(height) + 0.5) * fin.shape[0] // height
    cols = (np.arange(width) + 0.5) * fin.shape[1] // width
    return fin[rows.astype(int)[:, None], cols.astype(int)[None, :]]


def _layers_in_use(shells: np.ndarray, fin: np.ndarray) -> tuple[int, int]:
    """(shell layers, fin layers): shells 0 … n−1 hold every shell texel with alpha > 0;
    sub-fins are drawn with layers 1 … m−1 (layer l spans heights [(l − 1)/S, l/S]; layer 0's
    has no height) up to the fin map's highest hair row plus one row of bilinear spread.
    Either is 0 when its map has no hair."""
    count, fin_rows = shells.shape[0], fin.shape[0]
    filled = np.flatnonzero(shells[..., 2].reshape(count, -1).any(axis=1))
    rows = np.flatnonzero(fin[..., 2].any(axis=1))
    shell_layers = int(filled[-1]) + 1 if len(filled) else 0
    fin_layers = min(int(np.ceil(count * (rows[-1] + 2) / fin_rows)) + 1, count) if len(rows) else 0
    return shell_layers, fin_layers


def roots_texture(ctx, root_alphas: list[np.ndarray]):
    """The skin's pore mask: the lowest shell's alpha of fur types 1, 2, 3 in R, G, B of one
    RGBA8 texture (bilinear, repeating), so the skin reads all types in one fetch; maps of
    other sizes are resampled (nearest) to the first's."""
    import moderngl

    height, width = root_alphas[0].shape
    data = np.zeros((height, width, 4), np.uint8)
    for channel, alpha in enumerate(root_alphas[:3]):
        rows = (np.arange(height) * alpha.shape[0]) // height
        cols = (np.arange(width) * alpha.shape[1]) // width
        data[..., channel] = alpha[rows[:, None], cols[None, :]]
    texture = ctx.texture((width, height), 4, data.tobytes())
    texture.repeat_x = texture.repeat_y = True
    texture.filter = (moderngl.LINEAR, moderngl.LINEAR)
    return texture


def check_bend(bend) -> None:
    """The shaders take eqs. 3.14/3.15's four coefficients as one vec4 uniform."""
    if not isinstance(bend, BendCoefficients):
        raise InvalidInput(f"the GL shaders bend by eq. 3.16 with BendCoefficients (a, b, c, d); got {type(bend).__name__}")


def typeset_density(typeset) -> float:
    """The type set's fur density (eq. 3.4's d): ``manifest['density']``."""
    manifest = getattr(typeset, "manifest", None) or {}
    if "density" not in manifest:
        raise InvalidInput("type set manifest has no 'density'")
    return float(manifest["density"])


class TypeSetTextures:
    """A type set on the GPU: ``shells`` and ``normals``, RGBA8 texture arrays of S + 1
    layers (the S shell maps, then the fin map resampled to the shell size), bilinear
    (GL_LINEAR) and repeating (GL_REPEAT), as the patch convention fixes.

    ``typeset`` is a :class:`furfit.model.TypeSet` or any object with its ``shells (S, H, W, 3)``,
    ``normals (S, H, W, 3)``, ``fin (FH, FW, 3)``, ``fin_normals (FH, FW, 3)`` uint8 arrays and
    ``manifest['density']``.

    ``shell_layers`` and ``fin_layers`` say which layers a frame must draw (shells
    0 … shell_layers − 1, sub-fins 1 … fin_layers − 1): above the highest shell (and the fin
    map's highest row) with any alpha every layer is empty, and drawing it would change no
    pixel (FurMak's hairs reach at most half the stack, table 4.1); ``layers`` is the
    larger, the instance count of a type's draw. ``root_alpha`` (H, W) is shell 0's alpha,
    the skin's pores. ``colours``: a coat's colour layers (and the fin's) as a third such
    array, or None for a thesis type set (the shaders then use the variance).
    """

    #: Texture units of the three arrays (``bind``); the model renderer keeps 1, 2, 4 for
    #: its colour map, forces and pores.
    SHELL_UNIT, NORMAL_UNIT, COLOUR_UNIT = 0, 3, 6  # 5 is the shadow map (_gl_model)

    def __init__(self, ctx, typeset, *, mipmaps: bool = False):
        self.ctx = ctx
        shells = _check_maps("shells", typeset.shells, 4)
        normals = _check_maps("normals", typeset.normals, 4)
        if normals.shape != shells.shape:
            raise InvalidInput(f"type set normals {normals.shape} do not match shells {shells.shape}")
        fin = _check_maps("fin", typeset.fin, 3)
        fin_normals = _check_maps("fin_normals", typeset.fin_normals, 3)
        if fin_normals.shape != fin.shape:
            raise InvalidInput(f"type set fin_normals {fin_normals.shape} do not match fin {fin.shape}")
        self.shell_count, height, width, _ = shells.shape
        self.size = (width, height)
        self.density = typeset_density(typeset)
        self.shell_layers, self.fin_layers = _layers_in_use(shells, fin)
        self.layers = max(self.shell_layers, self.fin_layers)
        self.root_alpha = shells[0, ..., 2]
        self._shells = shells  # for _hair_table, built on the first face_layers (a patch render never asks)
        make_current(ctx)
        self.shells = self._array(ctx, shells, fin, mipmaps)
        self.normals = self._array(ctx, normals, fin_normals, mipmaps)
        colours = getattr(typeset, "colours", None)
        self.colours = None
        if colours is not None:
            colours = _check_maps("colours", colours, 4)
            fin_colours = _check_maps("fin_colours", getattr(typeset, "fin_colours", None), 3)
            if colours.shape != shells.shape or fin_colours.shape != fin.shape:
                raise InvalidInput(f"type set colours {colours.shape} / fin_colours {fin_colours.shape} do not match shells {shells.shape} / fin {fin.shape}")
            self.colours = self._array(ctx, colours, fin_colours, mipmaps)

    @property
    def defines(self) -> tuple[str, ...]:
        """The fur program's defines for this type set: ``HAIR_COLOURS`` for a coat's colour layers."""
        return ("HAIR_COLOURS",) if self.colours is not None else ()

    def bind(self, prog) -> None:
        """Bind the arrays to their units and set the fur program's samplers (a thesis type
        set leaves the colour unit unbound: its program, without :attr:`defines`, never reads it)."""
        self.shells.use(self.SHELL_UNIT)
        self.normals.use(self.NORMAL_UNIT)
        set_uniform(prog, "shell_maps", self.SHELL_UNIT)
        set_uniform(prog, "normal_maps", self.NORMAL_UNIT)
        if self.colours is not None:
            self.colours.use(self.COLOUR_UNIT)
            set_uniform(prog, "colour_layers", self.COLOUR_UNIT)

    def face_layers(self, fur_uv: np.ndarray) -> np.ndarray:
        """Per triangle, how many shell layers it must draw: one more than the highest layer
        with a hair texel in its fur-uv bounding box (widened by a texel for the bilinear
        filter), 0 where none has; ``fur_uv (F, 3, 2)`` in repeats -> ``(F,)`` int. Layers
        above it would only rasterise fragments that the alpha test discards."""
        size = np.asarray(self.size, np.float64)
        texels = np.asarray(fur_uv, np.float64) * size
        low = np.floor(texels.min(axis=1)).astype(np.int64) - 1
        extent = np.minimum(np.ceil(texels.max(axis=1)).astype(np.int64) + 1 - low, self.size)
        x0, y0 = low[:, 0] % self.size[0], low[:, 1] % self.size[1]
        x1, y1 = x0 + extent[:, 0], y0 + extent[:, 1]
        table = self._hair_table
        hairs = table[:, y1, x1] - table[:, y0, x1] - table[:, y1, x0] + table[:, y0, x0]  # (layers, F)
        has = hairs > 0
        return np.where(has.any(axis=0), len(has) - np.argmax(has[::-1], axis=0), 0)

    @functools.cached_property
    def _hair_table(self) -> np.ndarray:
        """Per shell layer in use, the summed-area table of "a texel has hair" over the map
        tiled 2 x 2, so that any wrapped box of texels is counted in four lookups."""
        width, height = self.size
        hair = np.tile(self._shells[: self.shell_layers, ..., 2] > 0, (1, 2, 2)).astype(np.int32)
        table = np.zeros((self.shell_layers, 2 * height + 1, 2 * width + 1), np.int32)
        table[:, 1:, 1:] = hair.cumsum(axis=1).cumsum(axis=2)
        return table

    @staticmethod
    def _array(ctx, layers: np.ndarray, fin: np.ndarray, mipmaps: bool):
        import moderngl

        count, height, width, _ = layers.shape
        data = np.full((count + 1, height, width, 4), 255, np.uint8)
        data[:count, ..., :3] = layers
        data[count, ..., :3] = _stretch_fin(fin, height, width)
        texture = ctx.texture_array((width, height, count + 1), 4, data.tobytes())
        texture.repeat_x = texture.repeat_y = True
        if mipmaps:
            texture.build_mipmaps()
            texture.filter = (moderngl.LINEAR_MIPMAP_NEAREST, moderngl.LINEAR)
        else:
            texture.filter = (moderngl.LINEAR, moderngl.LINEAR)
        return texture

    def release(self) -> None:
        make_current(self.ctx)
        self.shells.release()
        self.normals.release()
        if self.colours is not None:
            self.colours.release()


def solid_texture(ctx, rgb=(1.0, 1.0, 1.0)):
    """A 1×1 RGB8 texture of one colour (a plain colour or skin map)."""
    texel = np.clip(np.round(np.asarray(rgb, dtype=np.float64) * 255.0), 0, 255).astype(np.uint8)
    return ctx.texture((1, 1), 3, texel.tobytes())


def force_texture(ctx, forces: np.ndarray, texture=None, shell_fade: np.ndarray | None = None):
    """Write per-vertex forces ``(V, 3)`` into an RGBA32F texture ``fur.vert`` fetches by vertex
    index (texel (i % 1024, i // 1024)); alpha: ``shell_fade (V,)`` in [0, 1], the model
    renderer's fade of the shells above the skin where a vertex is seen edge-on (1 where
    not given). Reuses ``texture`` when its size fits."""
    forces = np.asarray(forces, dtype=np.float32).reshape(-1, 3)
    width = min(FORCE_TEXTURE_WIDTH, max(len(forces), 1))
    height = -(-max(len(forces), 1) // width)
    data = np.ones((height * width, 4), np.float32)
    data[: len(forces), :3] = forces
    if shell_fade is not None:
        data[: len(forces), 3] = shell_fade
    if texture is None or texture.size != (width, height):
        if texture is not None:
            texture.release()
        texture = ctx.texture((width, height), 4, dtype="f4")
        texture.filter = (0x2600, 0x2600)  # GL_NEAREST: fetched exactly, never filtered
    texture.write(data.tobytes())
    return texture


def read_rgb(fbo, *, components: int = 4, dtype: str = "f4") -> np.ndarray:
    """The framebuffer's colour as (H, W, 3) float32 in [0, 1], row 0 at the top."""
    width, height = fbo.size
    raw = np.frombuffer(fbo.read(components=components, dtype=dtype), dtype=np.float32 if dtype == "f4" else np.uint8)
    image = raw.reshape(height, width, components)[::-1, :, :3]
    if dtype != "f4":
        image = image.astype(np.float32) / 255.0
    return np.clip(image, 0.0, 1.0).astype(np.float32, copy=False)


def _patch_extent(view: PatchView, offsets: np.ndarray) -> tuple[float, float, float, float]:
    """Bounds (x0, y0, x1, y1) in base texel coordinates that every shell must cover so that
    each pixel's ray meets it (the four corner rays on each shell plane, plus a margin)."""
    right, up, V = (np.asarray(v, dtype=np.float64) for v in view.camera_basis())
    ppt = float(view.pixels_per_texel)
    half_w, half_h = view.width / (2.0 * ppt), view.height / (2.0 * ppt)
    corners = np.array([sx * half_w * right + sy * half_h * up for sx in (-1, 1) for sy in (-1, 1)])
    planes = np.concatenate([[0.0], offsets[:, 2]])
    shifts = np.concatenate([np.zeros((1, 2)), offsets[:, :2]])
    t = (corners[None, :, 2] - planes[:, None]) / V[2]
    hits = corners[None, :, :2] - t[..., None] * V[:2] - shifts[:, None, :]
    low, high = hits.reshape(-1, 2).min(axis=0) - 2.0, hits.reshape(-1, 2).max(axis=0) + 2.0
    return float(low[0]), float(low[1]), float(high[0]), float(high[1])


def _patch_meshes(view: PatchView, size: tuple[int, int], offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The skin quad and the (undisplaced) shell quad of the patch: two CCW triangles."""
    x0, y0, x1, y1 = _patch_extent(view, offsets)
    corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float32)
    uv = corners / np.asarray(size, dtype=np.float32)  # texel (x, y) -> fur uv; row y = texel v
    skin = np.zeros(4, SKIN_VERTEX)
    skin["position"][:, :2] = corners
    skin["normal"] = (0.0, 0.0, 1.0)
    skin["fur_uv"] = uv
    skin["type"] = 1.0
    fur = np.zeros(4, FUR_VERTEX)
    fur["position"][:, :2] = corners
    fur["direction"] = np.asarray(view.hair_direction(), dtype=np.float32)
    fur["tangent_u"] = (1.0, 0.0, 0.0)
    fur["tangent_v"] = (0.0, 1.0, 0.0)
    fur["fur_uv"] = uv
    fur["length"] = float(view.fur_length)
    fur["type"] = 1.0
    fur["kind"] = SHELL_VERTEX
    return skin, fur


_QUAD = np.array([0, 1, 2, 0, 2, 3], dtype=np.int32)


def render_patch_gl(
    typeset,
    view: PatchView,
    *,
    weights: LightingWeights = LightingWeights(),
    bend: BendCoefficients = THESIS_BEND,
    ctx=None,
    subshells: int = 1,
) -> np.ndarray:
    """A flat fur patch drawn by the GL pipeline (the image the fitter compares with photos).

    Exactly what is drawn (``PatchView``'s conventions, texel units, z up from the skin):

    * The framebuffer is RGBA32F, ``view.height × view.width``, no MSAA, cleared to black;
      it is composited in float (no 8-bit rounding) and clipped to [0, 1] only when read;
      row 0 of the result is the top row (glReadPixels flipped).
    * Camera ``view.view_projection()`` (orthographic). V = ``view.eye_direction()`` and
      L = ``view.light_direction`` normalised (a directional light, colour 1), T =
      ``view.hair_direction()``, wind = ``view.wind``, fur length ``view.fur_length``.
    * Textures: the S shell maps (and normal maps) as texture-array layers, RGBA8,
      GL_LINEAR (bilinear, no mip-maps) and GL_REPEAT; texel (x, y) is column x, row y,
      centre (x + ½, y + ½).
    * First the skin plane z = 0, opaque: ``skin_colour · skin_light(N=(0,0,1), L,
      root_alpha, weights) · exposure`` with root_alpha the bilinear alpha (channel 2) of
      shell 0 at the point.
    * Then shells l = 0 … S−1 innermost to outermost (those above the last with any alpha
      are skipped: they change no pixel), one instanced draw of the fur program lit per
      pixel (``PER_PIXEL``; the model renderer's default lights per vertex), blending
      SRC_ALPHA / ONE_MINUS_SRC_ALPHA, depth writes off. Shell l is the plane at
      u = l/S translated by ``view.shell_offsets(S, bend)[l]`` (the GLSL ``bend_offset``);
      a point p on it reads texel coordinate p_xy − offset_xy. Per pixel, with
      (variance, dominance, alpha) the bilinear shell texel and n = ``decode_normal``
      of the bilinear normal texel:
      T_pixel = ``hair_tangent(n, (1,0,0), (0,1,0), bent_hair_direction(T, b, u, Wx, Hx))``
      where (b, f) = ``local_bend(wind, T)`` and (Wx, Hx) = ``bend.end_point(f)``;
      colour = ``fur_colour · fur_light(T_pixel, L, V, h=u, density, weights) · variance ·
      exposure`` with ``density`` = ``typeset.manifest['density']``; alpha = the shell
      alpha where eq. 3.5 lets the texel exist (u ≤ ``existence_threshold(1, dominance)``,
      always true on a patch, e = 1), else the fragment is discarded (identical to
      blending with alpha 0).
    * No fins: a flat patch has no silhouette edges (eq. 3.1).
    * Beyond the thesis: a coat's colour layers (``typeset.colours``) take the variance's
      place in the colour; ``subshells`` m > 1 draws m geometric shells per texture layer
      (sub-shell k at u = k/(S·m), reading layer ⌊k/m⌋), as ``render_patch_soft``.

    Returns (H, W, 3) float32 in [0, 1]. ``ctx`` defaults to one shared headless context.
    """
    import moderngl

    check_bend(bend)
    from ._soft import check_subshells

    subshells = check_subshells(subshells)
    ctx = default_context() if ctx is None else ctx
    make_current(ctx)
    textures = TypeSetTextures(ctx, typeset)
    S = textures.shell_count
    offsets = np.asarray(view.shell_offsets(S, bend), dtype=np.float64)
    skin_vertices, fur_vertices = _patch_meshes(view, textures.size, offsets)
    L = np.asarray(view.light_direction, dtype=np.float64)
    L = L / max(np.linalg.norm(L), 1e-12)
    eye = np.append(np.asarray(view.eye_direction(), dtype=np.float64), 0.0)
    light = np.append(L, 0.0)
    matrix = view.view_projection()

    size = (view.width, view.height)
    previous = ctx.fbo or ctx.detect_framebuffer(0)  # re-bound before ours is released
    resources = []

    def keep(resource):
        resources.append(resource)
        return resource

    try:
        fbo = keep(ctx.framebuffer([keep(ctx.texture(size, 4, dtype="f4"))], keep(ctx.depth_renderbuffer(size))))
        white = keep(solid_texture(ctx))
        roots = keep(roots_texture(ctx, [textures.root_alpha]))
        forces = keep(force_texture(ctx, np.asarray(view.wind, dtype=np.float32)[None]))
        indices = keep(ctx.buffer(_QUAD.tobytes()))
        skin_prog = program(ctx, "skin.vert", "skin.frag")
        fur_prog = program(ctx, "fur.vert", "fur.frag", ("PER_PIXEL", *textures.defines))
        skin_vao = keep(ctx.vertex_array(skin_prog, [vertex_content(skin_prog, keep(ctx.buffer(skin_vertices.tobytes())), *SKIN_FORMAT)], indices))
        fur_vao = keep(ctx.vertex_array(fur_prog, [vertex_content(fur_prog, keep(ctx.buffer(fur_vertices.tobytes())), *FUR_FORMAT)], indices))

        fbo.use()
        ctx.viewport = (0, 0, *size)
        fbo.clear(0.0, 0.0, 0.0, 1.0, depth=1.0)
        ctx.disable(moderngl.CULL_FACE | moderngl.BLEND)
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.depth_func = "<="

        white.use(1)
        forces.use(2)
        roots.use(4)
        for prog in (skin_prog, fur_prog):
            set_uniform(prog, "view_projection", matrix)
            set_uniform(prog, "light", light)
            set_uniform(prog, "light_colour", (1.0, 1.0, 1.0))
            set_uniform(prog, "exposure", float(view.exposure))
            set_weights(prog, weights)
        set_uniform(skin_prog, "roots", 4)
        set_uniform(skin_prog, "skin_map", 1)
        set_uniform(skin_prog, "skin_colour", np.asarray(view.skin_colour))
        skin_vao.render(moderngl.TRIANGLES)

        textures.bind(fur_prog)
        set_uniform(fur_prog, "colour_map", 1)
        set_uniform(fur_prog, "forces", 2)
        set_uniform(fur_prog, "subshells", subshells)
        set_uniform(fur_prog, "eye", eye)
        set_uniform(fur_prog, "bend", np.asarray(bend.as_tuple()))
        set_uniform(fur_prog, "shells", S)
        set_uniform(fur_prog, "fur_type", 1.0)
        set_uniform(fur_prog, "depth_bias", FUR_DEPTH_BIAS)
        set_uniform(fur_prog, "fur_colour", np.asarray(view.fur_colour))
        set_uniform(fur_prog, "density", textures.density)
        ctx.enable(moderngl.BLEND)
        ctx.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
        fbo.depth_mask = False  # the framebuffer's: ModernGL's Context has no depth_mask
        set_uniform(fur_prog, "shell_layers", textures.shell_layers)
        set_uniform(fur_prog, "fin_layers", 0)
        set_uniform(fur_prog, "edge_fade", 0)
        for name in ("first_layer", "fin_span"):  # the program is shared with the model renderer
            set_uniform(fur_prog, name, 0)
        if textures.shell_layers:
            fur_vao.render(moderngl.TRIANGLES, instances=textures.shell_layers * subshells)
        ctx.disable(moderngl.BLEND)
        return read_rgb(fbo)
    finally:
        previous.use()
        textures.release()
        for resource in reversed(resources):
            resource.release()
