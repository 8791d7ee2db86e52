"""Sub-shells against lying hair (issue 18): connected pieces of hair in a GL patch render
of 60 long straight hairs (a coat, 16 shells, fur length 40 texels) at four comb tilts,
with m = 1, 2, 4, 8 geometric shells per texture layer (``render_patch_gl(subshells=m)``).
Fewer pieces = more continuous strokes; one piece per hair is the ideal. Pixels count as
hair above half the render's 99th-percentile luminance.

    python bench/subshell_strokes.py
"""

import numpy as np, jax.numpy as jnp
from scipy import ndimage
from furfit.model import Coat, FurParams, GeneratorSettings, generate_typeset
from furfit.render import PatchView, render_patch_gl
coat = Coat(length_mean=0.9, length_spread=0.05, skin_cover=0.0, root_colour=(1.0, 1.0, 1.0), tip_colour=(1.0, 1.0, 1.0))
typeset = generate_typeset(2, FurParams(1.0, 0.4, 0.0), settings=GeneratorSettings(shells=16, size=128, max_hairs=60, coat=coat))
THRESH = 0.5
print("tilt  m=1  m=2  m=4  m=8   (connected pieces of hair in a 128x128 render; fewer = more continuous strokes)")
for tilt in (0.6, 1.0, 1.2, 1.4):
    row = []
    for m in (1, 2, 4, 8):
        view = PatchView(height=128, width=128, fur_length=40.0, comb_tilt=tilt, fur_colour=jnp.ones(3), skin_colour=jnp.zeros(3), light_direction=jnp.array([0.0, 0.0, 1.0]))
        image = render_patch_gl(typeset, view, subshells=m)
        lum = image.mean(axis=-1); row.append(ndimage.label(lum > THRESH * np.percentile(lum, 99))[1])
    print(f"{tilt:.1f}", *row)
