"""``furfit bend``: the thesis's bend coefficients (eqs. 3.14/3.15) against the exact
summation curves (eqs. 2.13/2.14), a refit of them and a closer closed-form family."""

from __future__ import annotations

import argparse
from pathlib import Path

from .._errors import FitFailed, InvalidInput
from ._common import add_command, number, progress

#: ``--family`` choice -> (fit family, fit the control point Pc too); ``exact`` is not fitted.
BETTER_FAMILIES = {"poly": ("poly", False), "quadratic": ("quadratic", True), "exact": None}
#: Forces of the JSON ``grid`` (f = 0, 0.1, ..., 1).
GRID_POINTS = 11


def add_parser(subparsers) -> None:
    parser = add_command(
        subparsers,
        "bend",
        run,
        help="compare the thesis's bend curve with the exact summation and refit it",
        description=(
            "Errors of the thesis's end-point coefficients (eqs. 3.14/3.15, eq. 3.16's quadratic with Pc halfway), "
            "a least-squares refit of them and a closer family, against the summation curves of eqs. 2.13/2.14 "
            "for a unit hair with shell spacing 1/N, over f in [0, 1]."
        ),
    )
    parser.add_argument("--shells", type=number(1, 4096, int), default=16, metavar="N", help="number of shells N (default 16)")
    parser.add_argument("--index-base", type=int, choices=(0, 1), default=1, help="shell index i runs 0..N-1 or 1..N (default 1)")
    parser.add_argument("--fit", choices=("endpoint", "curve"), default="endpoint", help="refit objective: the tip only, or every shell (default endpoint)")
    parser.add_argument(
        "--family",
        choices=tuple(BETTER_FAMILIES),
        default="poly",
        help="the 'better' family: poly = parity polynomial in (u, f); quadratic = eq. 3.16 with its control point fitted too; "
        "exact = the summation in closed form (default poly; both fitted families fit every shell)",
    )
    parser.add_argument("--range", type=number(0.0, 2.0), nargs=2, default=(0.0, 1.0), metavar=("LO", "HI"), help="forces the fits use (default 0 1)")
    parser.add_argument("--samples", type=number(11, 10001, int), default=101, help="forces sampled for fits and errors (default 101)")
    parser.add_argument("--plot", type=Path, metavar="PNG", help="write curves for several f and error against f")
    parser.add_argument("--match-thesis", action="store_true", help="also rank (N, index base, f range, objective) by how well a refit reproduces eqs. 3.14/3.15 (slow)")


def _entry(bend, errors, fit=None) -> dict:
    entry = {"coefficients": bend.as_dict(), **errors.summary()}
    if fit is not None:
        entry["solver"] = {"result": fit.result_name, "steps": fit.steps, "loss": fit.loss}
    return entry


def _checked_fit(fit, what: str):
    if not fit.succeeded:
        raise FitFailed(f"{what}: optimistix stopped with {fit.result_name!r} after {fit.steps} steps (loss {fit.loss:g})")
    return fit


def run(args: argparse.Namespace) -> dict | None:
    """The comparison as a dict (``--json``), or printed as a table (returns ``None``)."""
    low, high = args.range
    if not high > low:
        raise InvalidInput(f"--range needs LO < HI, got {low:g} {high:g}")
    if args.plot is not None and not args.plot.parent.is_dir():
        raise InvalidInput(f"cannot write {args.plot}: folder {args.plot.parent} does not exist")

    import numpy as np

    from ..fit._bend_fit import bend_error_report, default_forces, fit_bend_coefficients, match_thesis
    from ..model._bend import THESIS_BEND, ExactBend
    from ..model._dynamics import summation_curve

    shells, base = args.shells, args.index_base
    fit_forces = np.linspace(low, high, args.samples)
    report_forces = default_forces(args.samples)

    def errors(bend):
        return bend_error_report(bend, shells=shells, index_base=base, forces=report_forces)

    refit = _checked_fit(
        fit_bend_coefficients(shells=shells, index_base=base, forces=fit_forces, objective=args.fit), "refit of eqs. 3.14/3.15"
    )
    choice = BETTER_FAMILIES[args.family]
    if choice is None:
        better_fit, better = None, ExactBend(shells=float(shells), index_base=float(base))
    else:
        family, control_point = choice
        better_fit = _checked_fit(
            fit_bend_coefficients(
                shells=shells, index_base=base, forces=fit_forces, objective="curve", family=family, control_point=control_point
            ),
            f"{args.family} fit",
        )
        better = better_fit.bend

    bends = {"thesis": THESIS_BEND, "refit": refit.bend, "better": better}
    reports = {name: errors(bend) for name, bend in bends.items()}
    grid = default_forces(GRID_POINTS)
    summation_wind, summation_hair = summation_curve(grid, shells, index_base=base)
    tips = {"summation": np.stack([summation_wind[:, -1], summation_hair[:, -1]], -1)}
    for name, bend in bends.items():
        tips[name] = np.stack([np.asarray(a) for a in bend.end_point(grid)], -1)

    result = {
        "shells": shells,
        "index_base": base,
        "fit": args.fit,
        "family": args.family,
        "fit_range": [float(low), float(high)],
        "samples": args.samples,
        "thesis": _entry(THESIS_BEND, reports["thesis"]),
        "refit": _entry(refit.bend, reports["refit"], refit),
        "better": {"family": args.family, **_entry(better, reports["better"], better_fit)},
        "grid": {"force": np.linspace(0.0, 1.0, GRID_POINTS).tolist(), **{name: np.asarray(t, dtype=float).tolist() for name, t in tips.items()}},
    }
    if args.match_thesis:
        matches = match_thesis(progress=lambda items: progress(items, total=len(items), desc="refits"))
        result["match_thesis"] = [m.as_dict() for m in matches[:10]]
    if args.plot is not None:
        _plot(args.plot, bends, reports, shells, base)
        result["plot"] = str(args.plot)
    if args.json:
        return result
    _print_table(result)
    return None


def _print_table(result: dict) -> None:
    """The human form of ``result``: one row of errors per family (``--json`` has it all)."""
    print(f"N = {result['shells']}, i from {result['index_base']}, refit objective {result['fit']}, "
          f"errors over {result['samples']} forces in [0, 1] (unit hair)")
    print(f"{'':28}{'max end':>10}{'RMS end':>10}{'max curve':>11}{'max length':>11}")
    for name in ("thesis", "refit", "better"):
        entry = result[name]
        label = f"better ({entry['family']})" if name == "better" else name
        print(f"{label:28}" + "".join(f"{entry[key]:>{w}.3g}" for key, w in (
            ("max_endpoint_error", 10), ("rms_endpoint_error", 10), ("max_curve_error", 11), ("max_length_error", 11))))
    print("refit a, b, c, d = " + ", ".join(f"{v:.6f}" for v in result["refit"]["coefficients"].values()))
    for match in result.get("match_thesis", [])[:5]:
        print(f"thesis match: N = {match['shells']}, i from {match['index_base']}, f in {match['force_range']}, "
              f"{match['objective']}: tips within {match['distance']:.4f}, coefficients within {match['coefficient_error']:.4f}")
    if "plot" in result:
        print(f"plot: {result['plot']}")


def _plot(path: Path, bends: dict, reports: dict, shells: int, base: int) -> None:
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from .._io import write_bytes_atomic
    from ..fit._bend_fit import bend_curves
    from ..model._dynamics import summation_curve

    figure, (curves, errors) = plt.subplots(1, 2, figsize=(11, 5))
    forces = np.array([0.25, 0.5, 0.75, 1.0], dtype=np.float32)
    wind, hair = (np.asarray(a) for a in summation_curve(forces, shells, index_base=base))
    styles = {"thesis": ("tab:red", "--"), "refit": ("tab:blue", "-"), "better": ("tab:green", ":")}
    for row, force in enumerate(forces):
        curves.plot(wind[row], hair[row], "ko", markersize=3, label="summation" if row == 0 else None)
        for name, bend in bends.items():
            colour, line = styles[name]
            w, h = (np.asarray(a)[row] for a in bend_curves(bend, forces, shells))
            curves.plot(w, h, color=colour, linestyle=line, label=name if row == 0 else None)
        curves.annotate(f"f={force:g}", (wind[row, -1], hair[row, -1]), textcoords="offset points", xytext=(4, 4), fontsize=8)
    curves.set(xlabel="along the wind", ylabel="along the hair", title=f"unit hair, N = {shells}, i from {base}", aspect="equal")
    curves.legend(loc="lower left", fontsize=8)
    for name, report in reports.items():
        colour, line = styles[name]
        errors.semilogy(report.forces, np.maximum(report.endpoint, 1e-9), color=colour, linestyle=line, label=f"{name} end point")
        errors.semilogy(report.forces, np.maximum(report.curve, 1e-9), color=colour, linestyle=line, alpha=0.4, label=f"{name} along the hair")
    errors.set(xlabel="force f", ylabel="distance to the summation", title="error against f")
    errors.legend(fontsize=8)
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=100)
    plt.close(figure)
    write_bytes_atomic(path, buffer.getvalue())
