"""How far is `gw.solve(coarsen=8)` from POT's exact CG, and what closes the gap?

On the GW benchmark's own pairs (`benchmarks/gw_solvers.py`'s smooth random walks, T = 1000,
the first pairs of its B = 256 draw), starting from the unpolished `coarsen=8` plan, runs
Frank-Wolfe steps of the square loss with an *exact* linear step — scipy's assignment solver, on
the CPU — over all agent steps, and over a band of ~24 agent steps per expert step (the coarse
plan's best block and its two neighbours), beside the solver's own polishing step (one step
towards the vertex that sorting the plan's matches gives). Prints GW² / POT CG and writes JSON
(default experiments/results/gw_refinement.json). The exact steps run on the host, one pair at
a time: a yardstick for the device-side polish, not a solver.

    python experiments/gw_refinement.py --pairs 3 --steps 3
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import jax.numpy as jnp
import numpy as np
from jax import lax
from scipy.optimize import linear_sum_assignment

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))
import gw_solvers  # noqa: E402  (the benchmark's pairs and POT call)

from gwil_jax import cli, gw  # noqa: E402

COARSE = gw_solvers.OURS["cg-coarse8"]


def benchmark_pairs(count, steps=1000, draw=256):
    """The first `count` pairs of the benchmark's draw of `draw` pairs at T = `steps`."""
    return gw_solvers.trajectory_pairs(np.random.default_rng(steps), draw, steps, first=count)


def band_mask(coarse_plan, k, n):
    """(n, n) bool: expert step i may go to the agent steps of its coarse row's best block ± 1."""
    n_c, m_c = coarse_plan.shape
    best = np.argmax(np.asarray(coarse_plan), axis=1)
    band_c = np.zeros((n_c, m_c), bool)
    for d in (-1, 0, 1):
        band_c[np.arange(n_c), np.clip(best + d, 0, m_c - 1)] = True
    return np.repeat(np.repeat(band_c, k, 0), k, 1)[:n, :n]


def frank_wolfe_exact(C_e, C_a, plan, steps, allowed=None):
    """GW² after each of `steps` Frank-Wolfe steps whose linear step is an exact assignment
    (uniform masses, n = m), restricted to `allowed` when given; exact line search."""
    n = C_e.shape[0]
    mass = jnp.full((n,), 1.0 / n)
    const = gw._const_term(C_e, C_a, mass, mass)
    product = lambda T: gw._sandwich(C_e, T, C_a, lax.Precision.HIGHEST)  # noqa: E731
    costs = []
    for _ in range(steps):
        CTC = product(plan)
        grad = np.asarray(2.0 * (const - 2.0 * CTC), np.float64)
        rows, cols = linear_sum_assignment(grad if allowed is None else np.where(allowed, grad, 1e6))
        P = jnp.zeros((n, n)).at[rows, cols].set(1.0 / n)
        alpha, _, _ = gw._line_search(const, CTC, P - plan, product(P) - CTC)
        plan = plan + alpha * (P - plan)
        costs.append(float(gw.gw_cost(C_e, C_a, plan)))
    return costs


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--pairs", type=int, default=3)
    p.add_argument("--steps", type=int, default=3, help="Frank-Wolfe steps with the exact linear step")
    p.add_argument("--out", type=cli.output_file, default="experiments/results/gw_refinement.json")
    args = p.parse_args(argv)
    if args.pairs < 1 or args.steps < 1:
        p.error("--pairs and --steps must be at least 1")
    Ce, Ca = benchmark_pairs(args.pairs)
    k = COARSE["coarsen"]
    rows = []
    for i in range(args.pairs):
        pot, _ = gw_solvers.pot_cg(Ce[i], Ca[i])
        out = gw.solve(Ce[i], Ca[i], **COARSE, polish=False)
        polished = gw.solve(Ce[i], Ca[i], **COARSE)
        # The coarse plan itself (the solve before spreading), for the band.
        mass = jnp.full((Ce.shape[1],), 1.0 / Ce.shape[1])
        (Ce_c, a_c, _, _), (Ca_c, b_c, _, _) = gw._blocks(Ce[i], mass, k), gw._blocks(Ca[i], mass, k)
        coarse = gw.solve(Ce_c, Ca_c, a=a_c, b=b_c, polish=False,
                          **{key: v for key, v in COARSE.items() if key != "coarsen"})
        full = frank_wolfe_exact(Ce[i], Ca[i], out.coupling, args.steps)
        band = frank_wolfe_exact(Ce[i], Ca[i], out.coupling, args.steps, band_mask(coarse.coupling, k, Ce.shape[1]))
        row = dict(pair=i, pot_cg=pot, coarse8_unpolished=float(out.cost) / pot, coarse8=float(polished.cost) / pot,
                   exact_full=[c / pot for c in full], exact_band=[c / pot for c in band])
        rows.append(row)
        print(f"pair {i}: coarsen=8 {row['coarse8_unpolished']:.5f} × POT, polished {row['coarse8']:.5f}; "
              f"after exact steps from the unpolished plan, all agent steps: "
              f"{', '.join(f'{r:.5f}' for r in row['exact_full'])}; band: "
              f"{', '.join(f'{r:.5f}' for r in row['exact_band'])}", flush=True)
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(dict(solver=COARSE, rows=rows), f, indent=1)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
