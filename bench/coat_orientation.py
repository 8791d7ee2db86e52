"""Why the coat stage puts the darker colour at the hair tips on a crop (issue 18): what the
photo constrains of the root → tip colours, measured on the stage's chosen coat.

    python bench/coat_orientation.py [--photo chelsea-crown] [--seed 0] [--json OUT.json] [--png OUT.png]

The crop is fitted as ``furfit fit`` does (structure first, then :func:`fit_coat`); then,
on the chosen coat's type set, the colours are solved again under variants and each
render scored by the stage's own loss (the fit's statistics) and, for the record only,
the judge's ratio to the floor:

* ``free``: the stage's solve (:func:`~furfit.fit._coat.solve_colours`);
* ``tip_no_darker``: the same quantile objective with the tip and the band no darker than
  the root in every channel (``colour = M·x``, ``x ≥ 0``: a root, and what the tip and the
  band add to it; no hue bounds);
* ``flat_light``: the free solve on bases drawn with ambient 1 and the direct terms a
  quarter — whether the root colour only undoes the depth shading (eq. 3.4's 1 − d floor);
* ``comb``: the free solve with the comb re-screened (tilts × azimuths, no new type set) —
  whether lying hair, seen along its length rather than end-on, changes the order.

Also the share of the render's light that is root-coloured (bottom layer, undercoat and
the guard hairs' lower parts). Only tuning and bundled crops (never a held-out one).
``--png``: the photo, then the free, tip-no-darker and flat-light renders and the lowest-loss
comb with the tip no darker than the root, each enlarged 3×, side by side.
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import json
import os
import sys
from pathlib import Path

import numpy as np

sys.path[:0] = [str(Path(__file__).resolve().parent.parent), str(Path(__file__).resolve().parent)]

#: colour_k = Σ_j M[k, j]·x_j over (root, tip, band, skin): a root and what the tip and band add.
NO_DARKER = np.array([[1, 0, 0, 0], [1, 1, 0, 0], [1, 0, 1, 0], [0, 0, 0, 1.0]])
TILTS = (0.22, 0.7, 1.2)
AZIMUTHS = tuple(np.arange(8) * np.pi / 4)


class _Scene:
    """A fit drawn with another comb or other lighting weights (everything else the fit's)."""

    def __init__(self, result, *, comb=None, weights=None):
        self._result, self._comb, self._weights = result, comb, weights

    def __getattr__(self, name):
        return getattr(self._result, name)

    def view(self, *args, **kwargs):
        view = self._result.view(*args, **kwargs)
        return view if self._comb is None else dataclasses.replace(view, comb_tilt=np.float32(self._comb[0]), comb_azimuth=np.float32(self._comb[1]))

    @property
    def weights(self):
        return self._result.weights if self._weights is None else self._weights


def solve_no_darker(bases, photo) -> np.ndarray:
    """(4, 3): as :func:`solve_colours` (luminance from several starts, then each channel
    from its shape), with the tip and the band no darker than the root in any channel."""
    from furfit.fit import _coat

    basis = np.asarray(bases, np.float64)[..., 0].reshape(len(bases), -1)
    basis = NO_DARKER.T @ basis[:, :: -(-basis.shape[1] // _coat.MAX_PIXELS)]
    used = np.flatnonzero(basis.max(axis=1) > 1e-6)
    basis = basis[used]
    pixels = np.asarray(photo, np.float64).reshape(-1, 3)
    luminance = pixels @ np.asarray(_coat._LUMA)
    scale = luminance.mean() / max(basis[0].mean(), 1e-6)
    starts = [np.eye(len(used))[0] * scale] + [np.eye(len(used))[0] * scale + 0.05 * np.eye(len(used))[k] for k in range(1, len(used))]
    x = min((_coat._solve_channel(basis, luminance, s) for s in starts), key=lambda fit: fit[1])[0]
    colours = np.zeros((4, 3))
    for c in range(3):
        xc = np.zeros(4)
        xc[used] = _coat._solve_channel(basis, pixels[:, c], x * pixels[:, c].mean() / max(luminance.mean(), 1e-6))[0]
        colours[:, c] = NO_DARKER @ xc
    return colours


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--photo", default="chelsea-crown")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", default=None)
    parser.add_argument("--png", default=None)
    args = parser.parse_args()

    import jax

    from coat_tuning import TUNING
    from furfit._io import write_text_atomic
    from furfit.fit import _coat, _judge, fit_photo
    from furfit.model._generator import DrawMemo
    from furfit.render import create_context

    crops = {entry.name: entry for entry in TUNING + tuple(p for p in _judge.PHOTOS if not p.held_out)}
    if args.photo not in crops:
        raise SystemExit(f"--photo must be a tuning or bundled crop ({', '.join(crops)}), got {args.photo!r}")
    entry = crops[args.photo]
    source = _judge.source_photo(entry.source)
    crop, neighbour = _judge.cut(source, entry.box), _judge.cut(source, entry.neighbour)
    floor = _judge.texture_distance(crop, neighbour)
    structural = fit_photo(crop, key=jax.random.key(args.seed), coat=False)
    ctx = create_context()
    coated = _coat.fit_coat(structural, crop, seed=jax.random.key(args.seed), ctx=ctx)
    chosen = coated.coat_fit["chosen"]
    photo = _coat.without_shading(crop)
    luma = np.asarray(_coat._LUMA)
    typesets, memo, seconds = {}, DrawMemo(), {}

    def bases(scene):
        return _coat._bases(scene, chosen, seed=jax.random.key(args.seed), ctx=ctx, typesets=typesets, seconds=seconds, memo=memo)

    renders = {}

    def row(label, base, colours):
        render = renders[label] = np.clip(np.einsum("khwc,kc->hwc", base, colours), 0.0, 1.0)
        out = {"variant": label, "loss": _coat._loss(structural, render), "judge_ratio": _judge.texture_distance(crop, render) / floor}
        out |= {name: colours[k].tolist() for k, name in enumerate(("root_colour", "tip_colour", "band_colour"))}
        out["tip_over_root_luminance"] = float(colours[1] @ luma / max(colours[0] @ luma, 1e-9))
        print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in out.items() if not k.endswith("colour")}), flush=True)
        return out

    own = bases(structural)
    grey = own[..., 0]
    rows = [row("free", own, _coat.solve_colours(own, photo)), row("tip_no_darker", own, solve_no_darker(own, photo))]
    w = structural.weights
    flat = dataclasses.replace(w, ambient=np.float32(1.0), diffuse=w.diffuse * 0.25, lambert=w.lambert * 0.25, specular=w.specular * 0.25)
    lit = bases(_Scene(structural, weights=flat))
    rows.append(row("flat_light", lit, _coat.solve_colours(lit, photo)))
    for tilt in TILTS:
        for azimuth in AZIMUTHS:
            combed = bases(_Scene(structural, comb=(tilt, azimuth)))
            rows.append(row(f"comb {tilt:.2f} {azimuth:.2f}", combed, _coat.solve_colours(combed, photo)))
    out = {
        "photo": args.photo, "seed": args.seed, "floor": floor, "chosen": chosen, "fit_comb": [float(structural.values["comb_tilt"]), float(structural.values["comb_azimuth"])],
        "root_share_of_hair_light": float(grey[0].sum() / max(grey[:3].sum(), 1e-9)),
        "pixels_mostly_root": float((grey[0] > 0.5 * grey[:3].sum(axis=0)).mean()),
        "rows": rows, "load": os.getloadavg(),
    }  # fmt: skip
    print(json.dumps({k: out[k] for k in ("fit_comb", "root_share_of_hair_light", "pixels_mostly_root")}))
    if args.json:
        write_text_atomic(Path(args.json), json.dumps(out, indent=1))
    if args.png:
        from PIL import Image

        from furfit._io import write_bytes_atomic

        level = min((r for r in rows if r["variant"].startswith("comb") and r["tip_over_root_luminance"] >= 1.0), key=lambda r: r["loss"], default=rows[0])
        panels = [crop] + [renders[name] for name in ("free", "tip_no_darker", "flat_light", level["variant"])]
        strip = np.concatenate([np.kron(np.clip(p, 0.0, 1.0), np.ones((3, 3, 1))) for p in panels], axis=1)
        buffer = io.BytesIO()
        Image.fromarray((strip * 255.0 + 0.5).astype(np.uint8)).save(buffer, format="PNG")
        write_bytes_atomic(Path(args.png), buffer.getvalue())
        print("panels: photo, free, tip_no_darker, flat_light,", level["variant"])


if __name__ == "__main__":
    main()
