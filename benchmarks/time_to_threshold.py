"""Time to a true-return threshold: when did each run's evaluations first reach it?

The scaling benchmark times iterations; this reads what training runs logged (`gwil_jax.run`'s
`metrics.jsonl`, or a shipped copy in `experiments/logs/`) and reports, per run, the first
evaluation at which the seeds' mean (or median) of a metric reached a threshold and, per seed,
the first at which that seed's did: wall-clock seconds (compiles included, counted across
resumes, as the bars count them), env steps of all seeds together and the iteration. A run
directory also gives its config (episodes, episode length, seeds, solver) for the table.

    python benchmarks/time_to_threshold.py experiments/logs/gwil-pendulum_cartpole-h*.jsonl \\
        --median --threshold 700                            # the cartpole's bar: the median of 5 seeds
    python benchmarks/time_to_threshold.py experiments/logs/gwil-maze_reflected-h100-4seeds*.jsonl \\
        --metric eval/terminated --threshold 0.9            # the maze's bar: goal in 90 % of episodes
    python benchmarks/time_to_threshold.py experiments/logs/gwil-cheetah_walker-*.jsonl \\
        --metric eval/speed --absolute --threshold 1        # the walker's: 1 m/s either way

Prints a table and writes JSON (default benchmarks/results/time_to_threshold.json).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
from typing import Optional

from gwil_jax import cli

HERE = os.path.dirname(os.path.abspath(__file__))

CONFIG_FIELDS = ("agent_env", "num_envs", "episode_length", "seeds", "solver", "measure")


def first_reaching(rows: list, values, threshold: float) -> Optional[dict]:
    """The first row whose value (`values(row)`, None where the row has none) is >= threshold:
    its iteration, env steps, seconds and value; None if no row reaches it."""
    for row in rows:
        value = values(row)
        if value is not None and value >= threshold:
            return dict(iteration=row["iteration"], env_steps=row["env_steps"], seconds=row["seconds"], value=value)
    return None


def time_to_threshold(rows: list, metric: str, threshold: float, absolute: bool = False,
                      statistic: str = "mean") -> dict:
    """What one run's log rows (dicts in iteration order) say about reaching `threshold` in
    `metric`, an evaluation's mean over seeds, with its per-seed values in `<metric>_per_seed`
    (both as `gwil_jax.run` logs them). `statistic` "median" takes the seeds' median (of the
    per-seed values) instead of their mean; the result names it (`<statistic>_reached`). `absolute`
    compares |value| (a speed either way), the statistic then being that of the seeds' |values|,
    so that seeds going opposite ways do not cancel."""
    if statistic not in ("mean", "median"):
        raise ValueError(f"statistic must be 'mean' or 'median', not {statistic!r}")
    evals = [r for r in rows if metric in r]
    if not evals:
        raise ValueError(f"no row logs {metric!r}")
    key = f"{metric}_per_seed"
    seeds = max((len(r[key]) for r in evals if key in r), default=0)

    def of_seeds(row):
        if key in row and (absolute or statistic == "median"):
            values = [abs(v) if absolute else v for v in row[key]]
            return statistics.median(values) if statistic == "median" else statistics.fmean(values)
        if statistic == "median":
            raise ValueError(f"an evaluation (iteration {row['iteration']}) logs no {key!r} to take a median of")
        return abs(row[metric]) if absolute else row[metric]

    def of_seed(s):
        return lambda row: (abs(row[key][s]) if absolute else row[key][s]) if key in row else None

    best = max(evals, key=of_seeds)
    seed_reached = [first_reaching(evals, of_seed(s), threshold) for s in range(seeds)]
    return dict(evaluations=len(evals), last_iteration=rows[-1]["iteration"], last_seconds=rows[-1]["seconds"],
                last_env_steps=rows[-1]["env_steps"],
                best=dict(iteration=best["iteration"], seconds=best["seconds"], value=of_seeds(best)),
                **{f"{statistic}_reached": first_reaching(evals, of_seeds, threshold)}, seeds=seeds,
                seed_reached=seed_reached,
                seeds_reaching=sum(hit is not None for hit in seed_reached))


def _read(path: str) -> tuple:
    """(log rows, config dict or {}) of a run directory or a metrics.jsonl file."""
    log, config = path, {}
    if os.path.isdir(path):
        log, config_path = os.path.join(path, cli.LOG_FILE), os.path.join(path, "config.json")
        if os.path.isfile(config_path):
            config = cli.read_config(config_path)
    if not os.path.isfile(log):
        raise cli.UsageError(f"no log at {log}: pass run directories or their metrics.jsonl")
    rows, _ = cli.read_log(log)  # a last line cut off by a kill is skipped; any other non-row refused
    if not rows:
        raise cli.UsageError(f"{log} holds no rows")
    return rows, {k: config[k] for k in CONFIG_FIELDS if k in config}


def _when(hit: Optional[dict]) -> str:
    return "not reached" if hit is None else f"{hit['seconds']:.0f} s, {hit['env_steps'] / 1e6:.2f} M steps"


def _main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="run directories or metrics.jsonl files")
    p.add_argument("--metric", default="eval/true_return", help="a logged evaluation metric (mean over seeds)")
    p.add_argument("--threshold", type=float, required=True)
    p.add_argument("--absolute", action="store_true", help="compare |value| (eval/speed: either direction)")
    p.add_argument("--median", action="store_true", help="the seeds' median instead of their mean (the cartpole's bar)")
    p.add_argument("--out", type=cli.output_file, default=os.path.join(HERE, "results", "time_to_threshold.json"))
    args = p.parse_args(argv)
    if not math.isfinite(args.threshold):
        raise cli.UsageError(f"--threshold must be finite, got {args.threshold}")
    statistic = "median" if args.median else "mean"
    results = []
    for path in args.runs:
        rows, config = _read(path)
        try:
            results.append(dict(run=path, config=config,
                                **time_to_threshold(rows, args.metric, args.threshold, args.absolute, statistic)))
        except ValueError as e:
            raise cli.UsageError(f"{path}: {e}") from None
    what = f"|{args.metric}|" if args.absolute else args.metric
    print(f"first evaluation with {what} >= {args.threshold:g} ({statistic} over seeds; seeds: each its own)\n")
    print(f"| run | config | evaluations | best {statistic} (s) | {statistic} reached | seeds reaching | first seed |")
    print("|---|---|---|---|---|---|---|")
    for r in results:
        config = ", ".join(f"{k}={v}" for k, v in r["config"].items()) or "-"
        firsts = [hit for hit in r["seed_reached"] if hit is not None]
        first_seed = min(firsts, key=lambda hit: hit["seconds"]) if firsts else None
        print(f"| {r['run']} | {config} | {r['evaluations']} | {r['best']['value']:.3g} ({r['best']['seconds']:.0f}) | "
              f"{_when(r[statistic + '_reached'])} | {r['seeds_reaching']} of {r['seeds']} | {_when(first_seed)} |")
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out + ".tmp", "w") as f:
        json.dump(dict(metric=args.metric, threshold=args.threshold, absolute=args.absolute, statistic=statistic,
                       runs=results), f, indent=1)
    os.replace(args.out + ".tmp", args.out)
    print(f"\nwrote {args.out}")


main = cli.main(_main)

if __name__ == "__main__":
    main()
