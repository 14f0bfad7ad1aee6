"""Within a run, does the objective the agent is trained on track the true return?

`time_alignment.py` ranks finished policies by the fused objective; this asks the same of the
policies a run passes through. For each metrics log of the main job, every evaluation after the
untrained one gives, per seed, the deterministic policy's true return (`eval/true_return_per_seed`,
never used for training), its GW² to the demo (`eval/gw2_per_seed`) and its objective: the GW² plus
the weighted fused terms the run was trained with (`eval/time_term_per_seed`,
`eval/anchor_term_per_seed`, `eval/rest_term_per_seed`, `eval/pose_term_per_seed`). Spearman's rank
correlation of each with the true return over all (evaluation, seed) points says whether a lower
value went with a higher return (ρ < 0) as the run went on. Beside it: the median over seeds of the
true return at its best evaluation after the untrained one and at the last.

    python experiments/objective_tracking.py          # the pole-only pendulum_cartpole logs shipped
    python experiments/objective_tracking.py runs/pc/metrics.jsonl

Prints a table and writes JSON (default experiments/results/objective_tracking_pendulum_cartpole.json).
"""

from __future__ import annotations

import argparse
import glob
import os
import statistics
import sys

from scipy import stats

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from experiments.loop import read_logs, write_result  # noqa: E402
from gwil_jax import gwil, run  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
FUSED_TERMS = tuple(f"eval/{t}" for t in gwil.FUSED_TERMS)


def tracking(rows: list) -> dict:
    """What one run's metrics rows (dicts, in iteration order) say of its objective and its return.

    Correlations are (ρ, p-value) over the (evaluation, seed) points of every evaluation but the
    first; `spearman_objective` is None where a fused term was logged without its per-seed values,
    either is None where the values or the returns are all the same."""
    evals = [r for r in rows if {"eval/true_return_per_seed", "eval/gw2_per_seed"} <= r.keys()]
    if len(evals) < 3:
        raise ValueError(f"needs at least 3 evaluations with per-seed returns and GW², got {len(evals)}")
    medians = [(r["iteration"], statistics.median(r["eval/true_return_per_seed"])) for r in evals]
    trained = evals[1:]
    returns, gw2, objective = [], [], []
    has_terms = all(f"{t}_per_seed" in r for r in trained for t in FUSED_TERMS if t in r)
    for r in trained:
        returns.extend(r["eval/true_return_per_seed"])
        gw2.extend(r["eval/gw2_per_seed"])
        objective.extend(run.eval_objective(r))

    def spearman(values):  # None where either side is constant (every return 0, say): no ranks
        if len(set(values)) < 2 or len(set(returns)) < 2:
            return None
        rho, p = stats.spearmanr(values, returns)
        return [round(float(rho), 3), round(float(p), 4)]

    best = max(medians[1:], key=lambda m: m[1])
    return dict(iterations=rows[-1]["iteration"], seeds=len(evals[0]["eval/true_return_per_seed"]),
                points=len(returns), fused_terms=[t.split("/")[1] for t in FUSED_TERMS if t in trained[-1]],
                best_median_return=[best[0], round(best[1], 1)],
                last_median_return=[medians[-1][0], round(medians[-1][1], 1)],
                spearman_objective=spearman(objective) if has_terms else None, spearman_gw2=spearman(gw2))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("logs", nargs="*",
                   help="metrics.jsonl files (default: experiments/logs/gwil-pendulum_cartpole-cpu-pole-expertscale*)")
    p.add_argument("--out", default=os.path.join(HERE, "results", "objective_tracking_pendulum_cartpole.json"))
    args = p.parse_args(argv)
    default = os.path.join(HERE, "logs", "gwil-pendulum_cartpole-cpu-pole-expertscale*.jsonl")
    paths = args.logs or sorted(glob.glob(default))
    table = {}
    for name, rows in read_logs(p, paths).items():
        try:
            table[name] = tracking(rows)
        except ValueError as e:
            p.error(f"{name}: {e}")
    fmt = "{:<84} {:>5} {:>14} {:>14} {:>16} {:>16}"
    print(fmt.format("log", "iters", "best median", "last median", "ρ(objective)", "ρ(GW²)"))
    def rho(value):
        return "-" if value is None else f"{value[0]:+.2f} p={value[1]:.3f}"

    for name, d in table.items():
        print(fmt.format(name[:84], d["iterations"], "{1:.0f} (it {0})".format(*d["best_median_return"]),
                         "{1:.0f} (it {0})".format(*d["last_median_return"]), rho(d["spearman_objective"]),
                         rho(d["spearman_gw2"])))
    write_result(args.out, table)


if __name__ == "__main__":
    main()
