"""A furry sphere drawn by the soft-shell renderer: object-level shading (the light falling
off over the curved surface) for fitting the lighting weights.

The model, kept simple on purpose — at every pixel the sphere is locally the flat patch of
:mod:`furfit.render._patch`:

* Orthographic camera looking along −z (V = (0, 0, 1), screen x = world x, screen up =
  world y); the sphere's centre is at the origin, its radius ``radius`` pixels.
* Shell l (u = l/S) is the sphere of radius R + u·len·cos(tilt): the normal part of the
  shell offset T·u·len of a hair combed ``comb_tilt`` from the normal (no wind, so eq.
  3.16's hf = u). Only front hits are drawn (back faces culled).
* Fur texture coordinates: longitude φ and latitude θ about the screen's y axis, (φ·R, θ·R)
  texels on the skin (square texels on the equator, no seam on the visible side); like the
  patch, shell l reads the texel at its point minus the tangential offset u·len·sin(tilt)
  along the comb direction. The texture is the type set's tile, repeated.
* The tangent frame at a point is (east, north, normal); the combed hair direction is
  T = cos(tilt)·n + sin(tilt)·(cos(azimuth)·east + sin(azimuth)·north); the per-pixel hair
  direction, the fur light and the skin light are those of the patch
  (``hair_tangent``, ``fur_light``, ``skin_light``); compositing as the GL shells do.

What it leaves out, against a GL render of a furry sphere mesh: fins at the silhouette
(the fur rim here is only the shells' front hits), the cube mapping of the mesh's fur
coordinates (eqs. 4.2–4.4; here longitude–latitude), and the bend under wind. It is meant
for the *shading* of the fur over the sphere, not for its rim.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._errors import InvalidInput
from ._patch import check_image_size
from ._shading import LightingWeights, decode_normal, fur_light, hair_tangent, normalize, skin_light
from ._soft import SoftMaps, composite, sample_wrapped


class SphereView(eqx.Module):
    """Camera, light, comb and colours of a furry sphere (angles in radians, lengths in
    texels unless said). ``light_direction`` is in camera coordinates (x right, y up, z to
    the eye); ``comb_azimuth`` is measured in the tangent plane from east towards north
    (−π/2: hair combed down); ``background`` fills the pixels no fur or skin covers."""

    height: int = eqx.field(static=True, default=128)
    width: int = eqx.field(static=True, default=128)
    radius: Float[Array, ""] | float = 48.0  # pixels
    pixels_per_texel: Float[Array, ""] | float = 1.0
    fur_length: Float[Array, ""] | float = 12.0
    comb_tilt: Float[Array, ""] | float = 1.0
    comb_azimuth: Float[Array, ""] | float = -math.pi / 2
    light_direction: Float[Array, "3"] = eqx.field(default_factory=lambda: jnp.array([0.577, 0.577, 0.577]))
    fur_colour: Float[Array, "3"] = eqx.field(default_factory=lambda: jnp.array([0.85, 0.70, 0.55]))
    skin_colour: Float[Array, "3"] = eqx.field(default_factory=lambda: jnp.array([0.35, 0.25, 0.20]))
    background: Float[Array, "3"] = eqx.field(default_factory=lambda: jnp.zeros(3))
    exposure: Float[Array, ""] | float = 1.0

    def __check_init__(self):
        check_image_size(self)
        if isinstance(self.radius, (int, float)) and not self.radius > 0:
            raise InvalidInput(f"radius must be a positive number of pixels, got {self.radius!r}")


def _frame(n):
    """(east, north) tangents at unit normals ``n`` (..., 3), poles along world y."""
    east = normalize(jnp.stack([n[..., 2], jnp.zeros_like(n[..., 0]), -n[..., 0]], axis=-1))  # y × n
    return east, jnp.cross(n, east)


def render_sphere_soft(
    maps: SoftMaps,
    view: SphereView = SphereView(),
    *,
    weights: LightingWeights = LightingWeights(),
    density: Float[Array, ""] | float | None = None,
) -> Float[Array, "h w 3"]:
    """The furry sphere of ``view`` drawn from ``maps`` (see the module docstring); eq.
    3.4's ``density`` defaults to ``maps.density``. Returns (H, W, 3) in [0, 1]."""
    S = maps.alpha.shape[0]
    drawn = maps.drawn_shells
    density = maps.density if density is None else density
    dtype = maps.alpha.dtype
    ppt = view.pixels_per_texel
    cols = (jnp.arange(view.width, dtype=dtype) + 0.5 - view.width / 2.0) / ppt
    rows = (view.height / 2.0 - jnp.arange(view.height, dtype=dtype) - 0.5) / ppt
    x, y = jnp.meshgrid(cols, rows)  # (h, w) texels
    base = view.radius / ppt
    u = jnp.arange(drawn, dtype=dtype) / S
    along = u * view.fur_length  # hf(u) = u without wind
    shell_radius = base + along * jnp.cos(view.comb_tilt)  # (drawn,)

    def hit(radius):
        """Front hit of the ray at (x, y) with the sphere of ``radius``: (mask, unit normal)."""
        z2 = radius[..., None, None] ** 2 - x**2 - y**2
        inside = z2 > 0
        z = jnp.sqrt(jnp.where(inside, z2, 1.0))
        q = jnp.stack(jnp.broadcast_arrays(x, y, jnp.where(inside, z, 0.0)), axis=-1)
        n = q / radius[..., None, None, None]
        return inside, jnp.where(inside[..., None], n, jnp.array([0.0, 0.0, 1.0], dtype))

    inside, n = hit(shell_radius)  # (drawn, h, w), (drawn, h, w, 3)
    east, north = _frame(n)
    # Longitude about y (0 facing the camera) and latitude; atan2's argument is never (0, 0)
    # off the poles, and the poles lie on the rim where inside is false or its weight ~0.
    longitude = jnp.arctan2(n[..., 0], jnp.where(jnp.abs(n[..., 2]) + jnp.abs(n[..., 0]) > 1e-6, n[..., 2], 1.0))
    latitude = jnp.arcsin(jnp.clip(n[..., 1], -1.0, 1.0))
    comb = jnp.stack([jnp.cos(view.comb_azimuth), jnp.sin(view.comb_azimuth)])
    shift = (along * jnp.sin(view.comb_tilt))[:, None, None, None] * comb
    coords = jnp.stack([longitude, latitude], axis=-1) * base - shift

    stack = jnp.concatenate([maps.alpha[:drawn, ..., None], maps.variance[:drawn, ..., None], maps.normals[:drawn]], axis=-1)
    texels = sample_wrapped(stack, coords)
    alpha = texels[..., 0] * inside
    variance = texels[..., 1]
    direction = jnp.cos(view.comb_tilt) * n + jnp.sin(view.comb_tilt) * (comb[0] * east + comb[1] * north)
    T_pixel = hair_tangent(decode_normal(texels[..., 2:5]), east, north, direction)
    L = normalize(jnp.asarray(view.light_direction))
    V = jnp.array([0.0, 0.0, 1.0], dtype)
    light = fur_light(T_pixel, L, V, u[:, None, None], density, weights)
    fur = jnp.asarray(view.fur_colour) * light * (variance * view.exposure)[..., None]

    skin_hit, skin_normal = inside[0], n[0]  # shell 0 is the skin sphere
    skin = jnp.asarray(view.skin_colour) * skin_light(skin_normal, L, alpha[0], weights) * view.exposure
    start = jnp.where(skin_hit[..., None], skin, jnp.asarray(view.background, dtype))

    return composite(start, alpha, fur)
