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

`--alignment FILE …` ranks across runs instead, by the objective that a `gw_alignment.py` JSON
scores the seeds under (its `--column`, default the pair's `ramp/state`; not necessarily what each
was trained on): every seed that the file scores and a `maze_paths.py` row places, pooled over all
their runs. For each file: the Spearman ρ between the seeds' objective and their furthest progress,
how many score below the agent domain's own expert, where the seeds that reach the goal rank, and
how far the 10 lowest get. `gw_alignment.py --start-anchor W` gives the files that ask whether the
main job's start anchor ranks paths that turn back or stop short below those that arrive.

    python experiments/maze_objective_rank.py --alignment \
        experiments/results/gw_alignment_maze_reflected_start_anchor_{0,1,4}.json

Prints a table and writes JSON (default experiments/results/maze_objective_rank.json, with
`--alignment` …/maze_objective_rank_pooled.json).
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


AGENT_EXPERT = "agent-domain expert demo"  # gw_alignment.AGENT_EXPERT, its row of the agent task's own demo


def pooled_rank(table: dict, column: str, rows: dict) -> dict:
    """Every seed of `table` (a `gw_alignment.py` JSON's table: candidate → column → objective)
    that `rows` (`maze_paths.py` rows) places, pooled: how its objective in `column` ranks their
    furthest progress (1 = the lowest objective)."""
    seeds = [name for name in table if " seed " in name and name in rows]
    if not seeds or column not in table[seeds[0]]:
        raise ValueError(f"no seed with a maze_paths row and a {column!r} objective")
    objective = np.array([table[name][column] for name in seeds])
    progress = np.array([rows[name]["max_progress"] for name in seeds])
    goal = np.array([bool(rows[name]["goal"]) for name in seeds])
    ranks = stats.rankdata(objective, method="min").astype(int)
    own = table.get(AGENT_EXPERT, {}).get(column)
    return {"column": column, "seeds": len(seeds), "spearman": float(stats.spearmanr(objective, progress).statistic),
            "seeds_at_goal": int(goal.sum()), "goal_seed_ranks": sorted(ranks[goal].tolist()),
            "seeds_below_agent_expert": None if own is None else int(np.sum(objective < own)),
            "furthest_of_lowest_10": progress[np.argsort(objective, kind="stable")[:10]].tolist()}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("logs", nargs="*", help="maze metrics.jsonl logs named gwil-<run directory>.jsonl "
                                           "(default: every shipped maze_reflected log)")
    p.add_argument("--paths", nargs="*", help="maze_paths.py JSON files (default: all in experiments/results)")
    p.add_argument("--min-seeds", type=cli.positive_int, default=4, help="the fewest seeds a ranking needs")
    p.add_argument("--alignment", nargs="+", metavar="FILE",
                   help="gw_alignment.py JSON files: rank every seed they score, pooled across runs")
    p.add_argument("--column", default="ramp/state", help="with --alignment: the objective's column")
    p.add_argument("--out", type=cli.output_file)
    args = p.parse_args(argv)
    rows = path_rows(args.paths or sorted(glob.glob(os.path.join(EXPERIMENTS, "results", "maze_paths*.json"))))
    if args.alignment:
        if args.logs:
            p.error("--alignment ranks the seeds its files score, not logs")
        pooled = {}
        for path in args.alignment:
            try:
                with open(path) as f:
                    pooled[os.path.basename(path)] = pooled_rank(json.load(f)["table"], args.column, rows)
            except (OSError, ValueError, KeyError, TypeError) as e:
                p.error(f"{path}: {e}")
        print(f"{'gw_alignment result':58s} seeds  Spearman  below the own expert  goal seeds' ranks")
        for name, r in pooled.items():
            print(f"{name[:58]:58s} {r['seeds']:5d}  {r['spearman']:+8.2f}  {str(r['seeds_below_agent_expert']):>20s}  "
                  f"{r['goal_seed_ranks']}")
        write_result(args.out or os.path.join(EXPERIMENTS, "results", "maze_objective_rank_pooled.json"), pooled)
        return
    shipped = sorted(glob.glob(os.path.join(EXPERIMENTS, "logs", "gwil-maze_reflected-*.jsonl")))
    logs = read_logs(p, args.logs or shipped)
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
    write_result(args.out or os.path.join(EXPERIMENTS, "results", "maze_objective_rank.json"), result)


if __name__ == "__main__":
    main()
