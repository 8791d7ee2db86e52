"""``write_fit``'s seconds in fresh ``furfit fit`` processes of two source trees, alternating
(issue 17): each run is ``bench/cli_timeline.py`` in its tree (its ``write_fit`` marks),
on one compile cache; then whether both trees wrote the same files.

    python bench/write_fit_alternating.py BEFORE_TREE AFTER_TREE --cache DIR [--crop 2] [--pairs 2] [--json]

The first run of each tree is a warm-up (it fills the cache with what that tree compiles)
and is reported apart; then ``--pairs`` before/after pairs, alternating.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path


def run(tree: Path, crop: Path, out: Path, cache: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), XDG_CACHE_HOME=str(cache))
    command = [sys.executable, "bench/cli_timeline.py", "--json", "--", "fit", str(crop), "-o", str(out), "--json"]
    done = subprocess.run(command, cwd=tree, env=env, capture_output=True, text=True, check=True)
    table = json.loads(done.stderr[done.stderr.rindex('{\n "marks"') :])
    marks = {what: seconds for seconds, what in table["marks"]}
    files = {p.name: hashlib.sha256(p.read_bytes()).hexdigest()[:16] for p in sorted(out.iterdir()) if p.is_file()}
    return {
        "write_fit_s": round(marks["write_fit done"] - marks["write_fit"], 3),
        "wall_s": max(marks.values()),
        "load_average": table["load_average"],
        "loss": json.loads(done.stdout)["loss"] if done.stdout.strip().startswith("{") else None,
        "files": files,
    }


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("before", type=Path)
    parser.add_argument("after", type=Path)
    parser.add_argument("--cache", type=Path, required=True)
    parser.add_argument("--crop", type=int, default=2)
    parser.add_argument("--pairs", type=int, default=2)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    sys.path[:0] = [str(args.after)]
    from furfit._cli._fit import cli_crops
    from furfit._images import save_png

    scratch = Path(tempfile.mkdtemp(prefix="write-fit-"))
    crop = scratch / f"crop{args.crop}.png"
    save_png(crop, cli_crops(args.crop + 1)[args.crop])
    trees = {"before": args.before.resolve(), "after": args.after.resolve()}
    runs = []
    order = ["before", "after"] + ["before", "after"] * args.pairs
    for k, name in enumerate(order):
        result = run(trees[name], crop, scratch / f"out{k}-{name}", args.cache)
        runs.append({"tree": name, "warm_up": k < 2, **result})
        print(f"{name:6s} {'warm-up ' if k < 2 else ''}write_fit {result['write_fit_s']:.2f} s, process {result['wall_s']:.1f} s, load {result['load_average']:.1f}", file=sys.stderr)
    same = all(r["files"] == runs[0]["files"] for r in runs)
    report = {"crop": args.crop, "runs": runs, "same_files_every_run": same}
    print(json.dumps(report, indent=1) if args.json else f"same files in every run: {same}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
