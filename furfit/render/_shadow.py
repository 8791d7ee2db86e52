"""The key light's shadow map for the model renderer (issue 19): the skin and the fur's
shells (with eq. 3.5's alpha test, so hairs cast and gaps do not) drawn into a depth
texture from the light, orthographic over the model; the skin, the fur (per vertex) and a
floor under the model look it up (``glsl/shadow.glsl``, a 2×2 percentage-closer filter)."""

from __future__ import annotations

import numpy as np

#: Shadow map size in texels (square).
SHADOW_MAP_SIZE = 1024
#: Receivers are moved this many shadow texels towards the light (no self-shadow acne).
SHADOW_BIAS_TEXELS = 3.0
#: The light's box reaches this many model radii along the light (the floor's far side).
SHADOW_DEPTH_RADII = 4.0


def light_view_projection(light, center, radius: float) -> np.ndarray:
    """(4, 4) float32 row-major world -> the light's clip space: orthographic along the
    direction from ``center`` to ``light`` ((x, y, z, w): w = 1 a position, 0 a direction),
    ±1.05 ``radius`` across and ±:data:`SHADOW_DEPTH_RADII` radii deep."""
    light = np.asarray(light, np.float64)
    center = np.asarray(center, np.float64)
    towards = light[:3] - center if light[3] > 0.5 else light[:3]
    back = towards / max(np.linalg.norm(towards), 1e-12)
    helper = np.array([0.0, 1.0, 0.0]) if abs(back[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    right = np.cross(helper, back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    view = np.eye(4)
    view[:3, :3] = np.stack([right, up, back])
    view[:3, 3] = -view[:3, :3] @ center
    half, depth = 1.05 * radius, SHADOW_DEPTH_RADII * radius
    projection = np.diag([1.0 / half, 1.0 / half, -1.0 / depth, 1.0])
    return (projection @ view).astype(np.float32)


class ShadowMap:
    """A depth texture (compare mode <=, bilinear) and its framebuffer."""

    def __init__(self, ctx, size: int = SHADOW_MAP_SIZE):
        import moderngl

        self.size = int(size)
        self.texture = ctx.depth_texture((self.size, self.size))
        self.texture.compare_func = "<="
        self.texture.filter = (moderngl.LINEAR, moderngl.LINEAR)
        self.texture.repeat_x = self.texture.repeat_y = False
        self.fbo = ctx.framebuffer(depth_attachment=self.texture)

    def bias(self) -> float:
        """The receivers' depth bias: :data:`SHADOW_BIAS_TEXELS` texels in depth units."""
        return SHADOW_BIAS_TEXELS * (2.1 / self.size) / (2.0 * SHADOW_DEPTH_RADII)

    def release(self) -> None:
        self.fbo.release()
        self.texture.release()
