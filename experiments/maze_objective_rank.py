"""Within one maze run, does a seed's GW² rank how far its path gets?

For every maze log (default: every shipped `experiments/logs/gwil-maze_reflected-*.jsonl`) whose
run has at least `--min-seeds` seeds and a `maze_paths.py` row for each seed of its final policy
(rows named `<run directory> seed <s>`, the run directory named as the log less `gwil-`; default:
every `experiments/results/maze_paths*.json`), this takes each seed's GW² at the run's last
evaluation (`eval/gw2_per_seed`, the final policy's, so the last evaluation must be at the last
iteration) beside how far along the corridor its deterministic path gets (`max_progress`), and
reports the Spearman rank correlation between the two (negative: lower GW², further), where the
seed of lowest GW² (`seed_by_objective`, chosen without the true reward) ranks by progress, and
whether it reaches the goal. Runs without such rows are listed as skipped, with why.

    python experiments/maze_objective_rank.py

Prints a table and writes JSON (default experiments/results/maze_objective_rank.json).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys

import numpy as np
from scipy import stats

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from experiments.loop import read_logs, write_result  # noqa: E402
from gwil_jax import cli  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXPERIMENTS = os.path.join(ROOT, "experiments")


def path_rows(paths) -> dict:
    """Row name → `maze_paths.py` row over the result files `paths` (a name in several files
    carries the same numbers in each)."""
    rows = {}
    for path in paths:
        with open(path) as f:
            rows.update(json.load(f).get("rows", {}))
    return rows


def rank(log_name: str, metrics: list, rows: dict, min_seeds: int) -> dict:
    """The ranking of the run whose log `log_name` (gwil-<run directory>.jsonl) holds the metrics
    rows `metrics`, by the `maze_paths.py` rows `rows`; or {"skipped": why}."""
    run = os.path.basename(log_name)[len("gwil-"):-len(".jsonl")]
    evals = [r for r in metrics if "eval/gw2_per_seed" in r]
    if not evals:
        return {"skipped": "no per-seed evaluation GW²"}
    if evals[-1]["iteration"] != metrics[-1]["iteration"]:
        return {"skipped": f"last evaluation at iteration {evals[-1]['iteration']}, "
                           f"the final policy's is {metrics[-1]['iteration']}"}
    gw2 = np.asarray(evals[-1]["eval/gw2_per_seed"])
    if gw2.size < min_seeds:
        return {"skipped": f"{gw2.size} seed(s)"}
    names = [f"{run} seed {s}" for s in range(gw2.size)]
    if not all(name in rows for name in names):
        return {"skipped": "no maze_paths rows for its seeds"}
    progress = np.asarray([rows[name]["max_progress"] for name in names])
    best = int(np.argmin(gw2))
    return {"seeds": int(gw2.size), "iteration": metrics[-1]["iteration"],
            "spearman": float(stats.spearmanr(gw2, progress).statistic),
            "seed_by_objective": best, "its_progress": float(progress[best]),
            "its_progress_rank": int(np.sum(progress > progress[best])) + 1,
            "it_reaches_goal": bool(rows[names[best]]["goal"]),
            "seeds_at_goal": int(sum(rows[name]["goal"] for name in names))}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("logs", nargs="*", help="maze metrics.jsonl logs named gwil-<run directory>.jsonl "
                                           "(default: every shipped maze_reflected log)")
    p.add_argument("--paths", nargs="*", help="maze_paths.py JSON files (default: all in experiments/results)")
    p.add_argument("--min-seeds", type=cli.positive_int, default=4, help="the fewest seeds a ranking needs")
    p.add_argument("--out", type=cli.output_file,
                   default=os.path.join(EXPERIMENTS, "results", "maze_objective_rank.json"))
    args = p.parse_args(argv)
    shipped = sorted(glob.glob(os.path.join(EXPERIMENTS, "logs", "gwil-maze_reflected-*.jsonl")))
    logs = read_logs(p, args.logs or shipped)
    rows = path_rows(args.paths or sorted(glob.glob(os.path.join(EXPERIMENTS, "results", "maze_paths*.json"))))
    result = {name: rank(name, metrics, rows, args.min_seeds) for name, metrics in logs.items()}
    ranked = {name: r for name, r in result.items() if "skipped" not in r}
    if not ranked:
        p.error(f"none of the {len(logs)} log(s) could be ranked")
    print(f"{'run':58s} seeds  Spearman  lowest-GW² seed  its progress (rank)  goal  seeds at goal")
    for name, r in ranked.items():
        print(f"{name[:58]:58s} {r['seeds']:5d}  {r['spearman']:+8.2f}  {r['seed_by_objective']:15d}  "
              f"{r['its_progress']:8.2f} ({r['its_progress_rank']:2d} of {r['seeds']:2d})  "
              f"{'yes' if r['it_reaches_goal'] else 'no':>4s}  {r['seeds_at_goal']:13d}")
    rho = [r["spearman"] for r in ranked.values()]
    top = sum(r["its_progress_rank"] == 1 for r in ranked.values())
    print(f"{len(ranked)} runs ranked ({len(result) - len(ranked)} skipped): Spearman median {np.median(rho):+.2f} "
          f"({min(rho):+.2f} to {max(rho):+.2f}); the lowest-GW² seed goes furthest in {top}, "
          f"reaches the goal in {sum(r['it_reaches_goal'] for r in ranked.values())}")
    write_result(args.out, result)


if __name__ == "__main__":
    main()
