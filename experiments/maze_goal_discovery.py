"""When does a maze run first reach the goal: in a training episode, or in an evaluation?

The maze's episodes end only in the goal disc, so a logged iteration whose mean training-episode
length (`episode_length`: over its episodes and seeds) falls below the horizon had at least one
stochastic-policy episode reach the goal; so had one whose training true return (`true_return`:
the task's sparse reward, 1 on the step the goal is reached) is above 0, which also counts an
episode that reached it on the horizon's last step, where its length is the horizon's; an
evaluation whose `eval/terminated` is above 0 had a deterministic episode reach it. The horizon is
iteration 1's episode length (its random actions never reach the goal, 0.44 from the start round a
U), or a row's own `horizon` where it has one (`maze_horizon_curriculum.py`'s logs change it
between phases). For each log this prints the iteration of the first of each, how many iterations
had a training episode at the goal, the share of evaluations with one there (`eval_goal_share`),
how many of the run's seeds reached it in any evaluation (`seeds_at_goal` of `seeds`, from
`eval/terminated_per_seed`), and, in logs that have `episode_length_per_seed` (stop 58 on), how
many reached it in a training episode (`seeds_at_training_goal`). That bounds what a reward for
reaching the goal can do (the task's own sparse one, `--external-reward-weight`): a seed whose
episodes never get there is paid the same with it as without. Then the seeds' totals over the logs
given:

    python experiments/maze_goal_discovery.py                      # every maze log shipped
    python experiments/maze_goal_discovery.py runs/maze/metrics.jsonl

Prints a table and writes JSON (default experiments/results/maze_goal_discovery.json).
"""

from __future__ import annotations

import argparse
import glob
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from experiments.loop import read_logs, write_result  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))


def discovery(rows: list) -> dict:
    """What one run's metrics rows (dicts, in iteration order) say about reaching the goal."""
    horizon = rows[0]["episode_length"]

    def reached(length, true_return, row):  # ended before the horizon, or paid the goal's reward
        return length < row.get("horizon", horizon) - 1e-4 or true_return > 0

    train = [r["iteration"] for r in rows if reached(r["episode_length"], r.get("true_return", 0.0), r)]
    evals = [r for r in rows if "eval/terminated" in r]
    goal_evals = [r["iteration"] for r in evals if r["eval/terminated"] > 0]
    per_seed = [r["eval/terminated_per_seed"] for r in evals if "eval/terminated_per_seed" in r]
    train_per_seed = [[reached(length, ret, r) for length, ret in
                       zip(r["episode_length_per_seed"],
                           r.get("true_return_per_seed") or [0.0] * len(r["episode_length_per_seed"]))]
                      for r in rows if "episode_length_per_seed" in r]
    return dict(iterations=rows[-1]["iteration"], horizon=horizon,
                first_training_goal=train[0] if train else None, training_goal_iterations=len(train),
                first_eval_goal=goal_evals[0] if goal_evals else None,
                eval_goal_share=len(goal_evals) / max(len(evals), 1), evaluations=len(evals),
                seeds=len(per_seed[0]) if per_seed else None,
                seeds_at_goal=sum(any(share > 0 for share in seed) for seed in zip(*per_seed)) if per_seed else None,
                seeds_at_training_goal=sum(map(any, zip(*train_per_seed))) if train_per_seed else None)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("logs", nargs="*", help="metrics.jsonl files (default: experiments/logs/gwil-maze_reflected-*)")
    p.add_argument("--out", default=os.path.join(HERE, "results", "maze_goal_discovery.json"))
    args = p.parse_args(argv)
    paths = args.logs or sorted(glob.glob(os.path.join(HERE, "logs", "gwil-maze_reflected-*.jsonl")))
    table = {}
    for name, rows in read_logs(p, paths).items():
        if not all("episode_length" in r for r in rows):
            p.error(f"{name} has rows without episode_length (not a gwil_jax.run metrics log)")
        table[name] = discovery(rows)
    fmt = "{:<58} {:>6} {:>12} {:>8} {:>11} {:>13} {:>13} {:>14}"
    print(fmt.format("log", "iters", "first train", "train n", "first eval", "evals w/ goal", "seeds at goal",
                     "seeds in train"))
    for name, d in table.items():
        print(fmt.format(name[:58], d["iterations"], str(d["first_training_goal"] or "-"),
                         d["training_goal_iterations"], str(d["first_eval_goal"] or "-"),
                         f"{d['eval_goal_share']:.0%}", f"{d['seeds_at_goal']} of {d['seeds']}"
                         if d["seeds"] is not None else "-",
                         "-" if d["seeds_at_training_goal"] is None else str(d["seeds_at_training_goal"])))
    counted = [d for d in table.values() if d["seeds"] is not None]
    print(f"seeds at the goal in an evaluation: {sum(d['seeds_at_goal'] for d in counted)} of "
          f"{sum(d['seeds'] for d in counted)}, over {len(counted)} of {len(table)} logs")
    trained = [d for d in counted if d["seeds_at_training_goal"] is not None]
    if trained:
        print(f"seeds at the goal in a training episode: {sum(d['seeds_at_training_goal'] for d in trained)} of "
              f"{sum(d['seeds'] for d in trained)}, over {len(trained)} of {len(table)} logs "
              "(those with per-seed training rows)")
    write_result(args.out, table)


if __name__ == "__main__":
    main()
