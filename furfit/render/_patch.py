"""The flat fur patch: the scene both the soft renderer and the GL renderer draw for
fitting (``furfit render --patch``), defined once here so that the two agree.

Conventions (texel units throughout):

* The skin is the plane z = 0; world x runs along the fur texture's u (texel column),
  world y along v (texel row). Texel (x, y) covers [x, x+1) × [y, y+1), its centre at
  (x + ½, y + ½); textures repeat (toroidal), sampled bilinearly (GL_LINEAR, GL_REPEAT).
* Shell l of S sits at layer fraction u_l = l / S (shell 0 on the skin, as in fig. 4.4's
  s_l), translated by the bend offset T·hf(u_l)·len + b·wf(u_l)·len (eqs. 3.14–3.16)
  where T is the combed hair direction and len the fur length in texels. A point p on
  shell l reads texel coordinate p_xy − offset_xy.
* The camera is orthographic, looking along −V with V the unit vector to the eye; pixel
  (row i, column j), row 0 at the top, is the ray through
  ((j + ½ − W/2)·right + (H/2 − i − ½)·up) / pixels_per_texel. Shells are composited
  innermost to outermost over the skin with SRC_ALPHA, ONE_MINUS_SRC_ALPHA.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._errors import InvalidInput
from ..model._bend import THESIS_BEND, BendCoefficients, bend_offset


def _unit_from_angles(polar, azimuth):
    return jnp.stack([jnp.sin(polar) * jnp.cos(azimuth), jnp.sin(polar) * jnp.sin(azimuth), jnp.cos(polar)])


def check_image_size(view) -> None:
    """``view.height`` and ``view.width`` must be integers in [1, 4096] pixels (every
    view of a rendered image checks this at construction)."""
    for name in ("height", "width"):
        value = getattr(view, name)
        if not isinstance(value, int) or not 1 <= value <= 4096:
            raise InvalidInput(f"{name} must be an integer in [1, 4096] pixels, got {value!r}")


class PatchView(eqx.Module):
    """Camera, comb, light and colour of a flat fur patch. Angles in radians.

    ``comb_tilt`` is the hair's angle from the skin normal (real fur lies over: about
    1 rad), ``comb_azimuth`` its direction in the skin plane from +x; ``view_elevation``
    is the eye's angle from the normal (0 = straight down, must be < 1.4),
    ``view_azimuth`` its direction. ``fur_length`` is the shell stack height in texels;
    ``pixels_per_texel`` the image scale. ``light_direction`` points to the light.
    """

    height: int = eqx.field(static=True, default=128)
    width: int = eqx.field(static=True, default=128)
    pixels_per_texel: Float[Array, ""] | float = 1.0
    fur_length: Float[Array, ""] | float = 40.0
    comb_tilt: Float[Array, ""] | float = 1.0
    comb_azimuth: Float[Array, ""] | float = 0.0
    view_elevation: Float[Array, ""] | float = 0.6
    view_azimuth: Float[Array, ""] | float = -1.5707963
    light_direction: Float[Array, "3"] = eqx.field(default_factory=lambda: jnp.array([0.577, 0.577, 0.577]))
    wind: Float[Array, "3"] = eqx.field(default_factory=lambda: jnp.zeros(3))
    fur_colour: Float[Array, "3"] = eqx.field(default_factory=lambda: jnp.array([0.85, 0.70, 0.55]))
    skin_colour: Float[Array, "3"] = eqx.field(default_factory=lambda: jnp.array([0.35, 0.25, 0.20]))
    exposure: Float[Array, ""] | float = 1.0

    def __check_init__(self):
        check_image_size(self)
        elevation = self.view_elevation
        if isinstance(elevation, (int, float)) and not 0.0 <= elevation < 1.4:
            raise InvalidInput(f"view_elevation must be in [0, 1.4) radians, got {elevation!r}")

    def eye_direction(self) -> Float[Array, "3"]:
        """V, the unit vector to the (orthographic) eye."""
        return _unit_from_angles(self.view_elevation, self.view_azimuth)

    def hair_direction(self) -> Float[Array, "3"]:
        """T, the combed hair direction."""
        return _unit_from_angles(self.comb_tilt, self.comb_azimuth)

    def camera_basis(self) -> tuple[Float[Array, "3"], Float[Array, "3"], Float[Array, "3"]]:
        """(right, up, V): screen right, screen up (towards the patch's far side), to-eye."""
        V = self.eye_direction()
        right = jnp.stack([jnp.sin(self.view_azimuth), -jnp.cos(self.view_azimuth), 0.0])
        up = jnp.cross(V, right)
        return right, up, V

    def shell_offsets(self, shells: int, coefficients: BendCoefficients = THESIS_BEND) -> Float[Array, "shells 3"]:
        """Translation of each shell (texels): the bend offset at u_l = l / shells."""
        u = jnp.arange(shells, dtype=jnp.float32) / shells
        T = jnp.broadcast_to(self.hair_direction(), (shells, 3))
        wind = jnp.broadcast_to(self.wind, (shells, 3))
        return bend_offset(T, wind, u, jnp.full((shells,), self.fur_length), coefficients)

    def image_plane_points(self) -> Float[Array, "h w 3"]:
        """The point on the image plane (through the origin, normal V) of each pixel's ray."""
        right, up, _ = self.camera_basis()
        cols = (jnp.arange(self.width) + 0.5 - self.width / 2.0) / self.pixels_per_texel
        rows = (self.height / 2.0 - jnp.arange(self.height) - 0.5) / self.pixels_per_texel
        return rows[:, None, None] * up + cols[None, :, None] * right

    def shell_texel_coordinates(self, offsets: Float[Array, "shells 3"]) -> Float[Array, "shells h w 2"]:
        """Where each pixel's ray meets each shell, in that shell's texel coordinates
        (continuous, not wrapped: texel (x, y) spans [x, x+1) × [y, y+1))."""
        points = self.image_plane_points()
        V = self.eye_direction()
        # Ray p(t) = P − t V meets the plane z = o_z at t = (P_z − o_z) / V_z.
        t = (points[None, ..., 2] - offsets[:, None, None, 2]) / V[2]
        hits = points[None] - t[..., None] * V
        return hits[..., :2] - offsets[:, None, None, :2]

    def view_projection(self, depth: float = 1000.0) -> np.ndarray:
        """4×4 float32 matrix (row-major, for ``M @ [x, y, z, 1]``) mapping world texel
        coordinates to GL clip space for this orthographic camera."""
        right, up, V = (np.asarray(v, dtype=np.float64) for v in self.camera_basis())
        half_w = self.width / (2.0 * float(self.pixels_per_texel))
        half_h = self.height / (2.0 * float(self.pixels_per_texel))
        view = np.eye(4)
        view[0, :3], view[1, :3], view[2, :3] = right, up, V
        projection = np.diag([1.0 / half_w, 1.0 / half_h, -1.0 / depth, 1.0])
        return (projection @ view).astype(np.float32)
