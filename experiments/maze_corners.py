"""Where do the maze's seeds that miss the goal stop? Often at one of the U's two corners.

Reads `maze_paths.py`'s results (default: every `experiments/results/maze_paths*.json`), keeps
each seed once (a seed ranked in several files carries the same numbers in each: one policy rolled
out one way), and for those whose deterministic path misses the goal counts how far along the
corridor they got (`envs.maze.corridor_progress`: furthest and final) in bins of 0.05, and how
many lie within `--window` of a corner: the ends of the corridor's bottom crossing, at progress
0.351 and 0.649 (`envs.maze.WAYPOINTS`). The two windows cover 4 × window of the unit range, what
a uniform spread of stopping points would put in them.

    python experiments/maze_corners.py

Prints a table and writes JSON (default experiments/results/maze_corners.json).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from envs import maze  # noqa: E402
from gwil_jax import cli  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RESULTS = os.path.join(ROOT, "experiments", "results")


def corners() -> np.ndarray:
    """(2,) corridor progress at the U's two inner waypoints."""
    lengths = np.linalg.norm(np.diff(maze.WAYPOINTS, axis=0), axis=1)
    return (np.cumsum(lengths) / lengths.sum())[:-1]


def seeds_of(paths) -> dict:
    """(max progress, final progress, final position) → (row name, goal reached) of every seed in
    `maze_paths.py` result files `paths`, the experts' demo rows left out."""
    seeds = {}
    for path in paths:
        with open(path) as f:
            rows = json.load(f).get("rows", {})
        for name, row in rows.items():
            if "expert" in name or "max_progress" not in row:
                continue
            key = (round(row["max_progress"], 5), round(row["final_progress"], 5),
                   tuple(np.round(row.get("final_position", (0.0, 0.0)), 4)))
            seeds.setdefault(key, (name, bool(row["goal"])))
    return seeds


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("paths", nargs="*", help="maze_paths.py JSON files (default: all in experiments/results)")
    parser.add_argument("--window", type=cli.positive_float, default=0.03, help="distance from a corner, in progress")
    parser.add_argument("--out", type=cli.output_file, default=os.path.join(RESULTS, "maze_corners.json"))
    args = parser.parse_args(argv)
    paths = args.paths or sorted(glob.glob(os.path.join(RESULTS, "maze_paths*.json")))
    seeds = seeds_of(paths)
    missed = [key for key, (_, goal) in seeds.items() if not goal]
    if not missed:
        parser.error(f"no seed that misses the goal in {len(paths)} file(s)")
    furthest, final = (np.array([key[i] for key in missed]) for i in (0, 1))
    at = corners()
    bins = np.arange(0.0, 1.0001, 0.05)
    near = {what: [int(np.sum(np.abs(x - c) < args.window)) for c in at]
            for what, x in (("furthest", furthest), ("final", final))}
    print(f"{len(seeds)} seeds in {len(paths)} files, {len(missed)} miss the goal; corners at "
          f"{', '.join(f'{c:.3f}' for c in at)}")
    print("\n| progress bin | furthest | final |\n|---|---|---|")
    for lo, n_far, n_fin in zip(bins[:-1], np.histogram(furthest, bins)[0], np.histogram(final, bins)[0]):
        print(f"| {lo:.2f}–{lo + 0.05:.2f} | {n_far} | {n_fin} |")
    share = 2 * 2 * args.window
    for what, counts in near.items():
        print(f"{what} within {args.window} of a corner: {counts} ({sum(counts) / len(missed):.0%} of the seeds; "
              f"the windows are {share:.0%} of the range)")
    with open(args.out, "w") as f:
        json.dump({"files": [os.path.relpath(p, ROOT) for p in paths], "seeds": len(seeds), "missed": len(missed),
                   "corners": at.tolist(), "window": args.window, "near_corners": near,
                   "bins": bins.tolist(), "furthest_histogram": np.histogram(furthest, bins)[0].tolist(),
                   "final_histogram": np.histogram(final, bins)[0].tolist()}, f, indent=1)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
