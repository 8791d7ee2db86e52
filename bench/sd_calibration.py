"""The factor ``SD_CALIBRATION`` (furfit/fit/_uncertainty.py) from a ``furfit bench fit --json``
table: per fitted fur parameter, the reported sd's share of targets with |error| ≤ sd and
≤ 2 sd, and the factor on the Gauss–Newton sd that would put the one-sd share at 0.7 and
the two-sd share at 0.9 or more.

    furfit bench fit --targets 27 --views 1 --cramer-rao-seeds 2 --json > fit.json
    python bench/sd_calibration.py fit.json [--json] [--skip-rows 0,3]

``--skip-rows``: leave those rows out — for an out-of-sample check, the targets that were
among those the factors were set on.

The table's sds already carry the factor it ran with (``--factor``, default the current
``SD_CALIBRATION``) and are capped at the prior spread (range/√12, ``prior_sd``): capped
ones are left as they are. Curliness's sd is the regression's leave-one-out error, not a
Gauss–Newton sd; its factor (``--curliness-factor``, default the current one) is found the same way.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path[:0] = [str(Path(__file__).resolve().parent.parent)]

from furfit.fit._uncertainty import CURLINESS_SD_CALIBRATION, SD_CALIBRATION, SD_CALIBRATION_OTHER, prior_sd  # noqa: E402

FUR = ("density", "thickness", "curliness")
#: The one-sd share the factor aims at (issue 17: between 0.6 and 0.8).
AIM = 0.7


def coverage(errors: np.ndarray, sds: np.ndarray) -> dict:
    return {"within_1sd": float(np.mean(errors <= sds)), "within_2sd": float(np.mean(errors <= 2 * sds)), "median_sd": float(np.median(sds))}


def calibrate(table: dict, factor: float | None = None, curliness_factor: float = CURLINESS_SD_CALIBRATION) -> dict:
    """``factor``: the one the table ran with for every parameter (default: each one's current
    ``SD_CALIBRATION``)."""
    out = {"targets": len(table["rows"]), "factor_run": factor if factor is not None else {**SD_CALIBRATION, "others": SD_CALIBRATION_OTHER}, "curliness_factor_run": curliness_factor, "parameters": {}}
    for i, name in enumerate(FUR):
        pairs = [(abs(row["error"][i]), row["sd"][i]) for row in table["rows"] if row["sd"][i] is not None]
        if not pairs:
            continue
        errors, sds = (np.asarray(v, np.float64) for v in zip(*pairs))
        entry = {"mae": float(errors.mean()), "as_run": coverage(errors, sds)}
        run_factor = curliness_factor if name == "curliness" else factor if factor is not None else SD_CALIBRATION.get(name, SD_CALIBRATION_OTHER)
        cap = prior_sd(name)
        free = sds < cap * (1 - 1e-6)
        raw = np.where(free, sds / run_factor, sds)
        # The factor whose one-sd share is AIM (the AIM quantile of |error| / raw sd),
        # raised if need be until the two-sd share is 0.9 (heavy tails: the one-sd share
        # then lies above AIM).
        ratio = errors[free] / raw[free]
        wanted = float(max(np.quantile(ratio, AIM, method="higher"), np.quantile(ratio, 0.9, method="higher") / 2)) if ratio.size else None
        entry.update(capped=int((~free).sum()), factor_for_aim=wanted)
        if wanted is not None:
            entry["at_factor_for_aim"] = coverage(errors, np.where(free, np.minimum(raw * wanted, cap), sds))
        out["parameters"][name] = entry
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("table", type=Path, help="furfit bench fit --json output")
    parser.add_argument("--factor", type=float, default=None, help=f"the one factor the table ran with for every parameter (default: each one's current factor, {SD_CALIBRATION}, else {SD_CALIBRATION_OTHER})")
    parser.add_argument("--curliness-factor", type=float, default=CURLINESS_SD_CALIBRATION, help=f"the factor the table's curliness sd (the regression's leave-one-out error) ran with (default {CURLINESS_SD_CALIBRATION})")
    parser.add_argument("--skip-rows", type=lambda text: {int(i) for i in text.split(",") if i}, default=set(), metavar="I[,I]", help="row indices to leave out (targets the factors were set on)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    table = json.loads(args.table.read_text())
    table["rows"] = [row for i, row in enumerate(table["rows"]) if i not in args.skip_rows]
    result = calibrate(table, args.factor, args.curliness_factor)
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    print(f"{result['targets']} targets, run with factor {result['factor_run']}")
    for name, entry in result["parameters"].items():
        run = entry["as_run"]
        line = f"{name:10s} MAE {entry['mae']:.3f}; as run: median sd {run['median_sd']:.3f}, within 1 sd {run['within_1sd']:.2f}, 2 sd {run['within_2sd']:.2f}"
        if entry.get("factor_for_aim") is not None:
            at = entry["at_factor_for_aim"]
            line += f"; factor for {AIM} (and 2 sd >= 0.9): {entry['factor_for_aim']:.2f} (then 1 sd {at['within_1sd']:.2f}, 2 sd {at['within_2sd']:.2f}; {entry['capped']} capped)"
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
