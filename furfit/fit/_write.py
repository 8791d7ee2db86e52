"""Writing a fit's folder (``furfit fit`` and ``furfit batch`` share it): ``fitted.json``,
``fitted.fts``, ``render.png``, ``compare.png`` and ``loss.png`` (docs/fitted-bundle.md)."""

from __future__ import annotations

import io
import json
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from .._images import labelled_panels, save_png
from .._io import write_bytes_atomic, write_text_atomic
from ..model import generate_typeset, save_typeset
from ._renders import fitted_subshells, gl_render, loss_slices, soft_render


def write_fit(folder: Path, result, photo, *, seed: int, ctx=None, source=None, crop_box=None) -> dict:
    """Write ``fitted.json``, ``fitted.fts``, ``render.png``, ``compare.png`` and
    ``loss.png`` of ``result`` (a :class:`~furfit.fit.FitResult` for ``photo``, the crop
    it was fitted to) into ``folder``; returns the JSON summary."""
    typeset = generate_typeset(seed, result.params, settings=result.settings)
    save_typeset(typeset, folder / "fitted.fts")
    gl = gl_render(typeset, result, ctx=ctx)
    soft = soft_render(result)
    save_png(folder / "render.png", gl)
    save_png(folder / "compare.png", labelled_panels([photo, gl, soft], COMPARE_LABELS))
    write_bytes_atomic(folder / "loss.png", loss_figure(result))
    summary = result.as_dict()
    summary.update(photo=None if source is None else str(source), crop=None if crop_box is None else list(crop_box), typeset_seed=seed)
    if fitted_subshells(result) != 1:  # the bundle's drawing (docs/fitted-bundle.md); absent means 1
        summary["subshells"] = fitted_subshells(result)
    write_text_atomic(folder / "fitted.json", json.dumps(summary, indent=2, default=lambda v: np.asarray(v).tolist()))
    return summary


#: The panels of compare.png, left to right.
COMPARE_LABELS = ("photo", "fitted GL", "fitted soft")


def loss_figure(result) -> bytes:
    """PNG bytes: the loss along each fur parameter the solver fitted (1-D slices through
    the fit, the fit's hair pools and correction held), the curliness regression's
    leave-one-out predictions of its samples when curliness was regressed,
    and the residual RMS per group."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    slices = loss_slices(result)
    regression = (result.curl_regression or [None])[-1]
    groups = result.as_dict()["residual_rms_by_group"]
    panels = len(slices) + (regression is not None) + 1
    fig, axes = plt.subplots(1, panels, figsize=(3.2 * panels, 2.8), dpi=100, squeeze=False)
    axes = axes[0]
    for ax, (name, (values, losses)) in zip(axes, slices.items()):
        ax.plot(values, losses, "o-", ms=3)
        ax.axvline(result.values[name], color="k", lw=0.8, ls="--")
        ax.set_xlabel(name)
        ax.set_ylabel("loss (mean r²)")
    if regression is not None:
        ax = axes[len(slices)]
        ax.plot(regression["values"], regression["loo"], "o", ms=3, label="samples (leave-one-out)")
        ax.plot([0, 1], [0, 1], color="0.6", lw=0.8)
        ax.axhline(result.values["curliness"], color="k", lw=0.8, ls="--", label="photo")
        ax.set_xlabel("sample curliness")
        ax.set_ylabel("regressed curliness")
        ax.set_title(f"curliness {result.values['curliness']:.2f} ± {regression['sd']:.2f}", fontsize=8)
        ax.legend(fontsize=7)
    ax = axes[-1]
    ax.barh(list(groups), list(groups.values()))
    ax.set_xlabel("residual RMS")
    ax.set_title(f"loss {result.loss:.3g}, {result.result}", fontsize=8)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png")
    plt.close(fig)
    return buffer.getvalue()


def folder_names(paths: Sequence[str | os.PathLike]) -> list[str]:
    """One output folder name per photo of a multi-photo fit: its file stem, numbered
    from the second photo of the same stem on (``a``, ``a-2``, ``a-3``)."""
    names, seen = [], {}
    for path in map(Path, paths):
        stem = path.stem or "photo"
        seen[stem] = seen.get(stem, 0) + 1
        names.append(stem if seen[stem] == 1 else f"{stem}-{seen[stem]}")
    return names
