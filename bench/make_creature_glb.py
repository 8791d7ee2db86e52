"""Regenerate data/creature.glb, the animated demo creature (issue 19): its mesh in the bind
pose, six joints and the clips breathe, ear_twitch and hop (furfit/model/_creature.py).

    python bench/make_creature_glb.py [OUT.glb]
"""

import sys
from pathlib import Path

from furfit.model._creature import write_creature_glb

if __name__ == "__main__":
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parents[1] / "data" / "creature.glb"
    write_creature_glb(target)
    print(f"wrote {target} ({target.stat().st_size:,} bytes)")
