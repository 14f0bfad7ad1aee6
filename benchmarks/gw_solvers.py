"""Batched GW solvers: gwil_jax (`cg`, a fast `cg` budget, `entropic`) vs OTT-JAX vs POT.

For every episode length T and batch size B: seconds per batch (median of repeats, compile
excluded), solves/s, and the GW² of each solver's coupling over POT's exact CG on the same
pairs (POT runs on the CPU for the first `--pot-pairs` pairs of each T; it takes seconds each).

    python benchmarks/gw_solvers.py                       # full grid (meant for a GPU)
    python benchmarks/gw_solvers.py --T 100 --B 1,8 --pot-pairs 2 --repeats 1   # CPU smoke

Prints a table and writes JSON (default benchmarks/results/gw_solvers.json).
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from gwil_jax import cli, gw

# Our solver budgets and linear steps: the default, its log-domain and bfloat16-kernel variants,
# and a cheaper budget that trades GW² for time.
OURS = {
    "cg": dict(method="cg"),
    "cg-log": dict(method="cg", sinkhorn="log"),  # the log-domain Sinkhorn (the default until stop 3)
    "cg-bf16": dict(method="cg", kernel_dtype=jnp.bfloat16),
    "cg-fast": dict(method="cg", max_iters=20, sinkhorn_iters=25),
    "entropic": dict(method="entropic"),
    # Solved on every 8th step, then spread along each block's diagonal (`gw.solve(coarsen=)`);
    # every `cg` row ends with the polishing step but the last.
    "cg-coarse8": dict(method="cg", coarsen=8, epsilon=1e-5, max_iters=60),
    "cg-coarse8-bf16": dict(method="cg", coarsen=8, epsilon=1e-5, max_iters=60, kernel_dtype=jnp.bfloat16),
    "cg-coarse8-unpolished": dict(method="cg", coarsen=8, epsilon=1e-5, max_iters=60, polish=False),
}


def trajectory_pairs(rng, batch, steps, first=None):
    """Smooth random walks: expert 4-d (pendulum-like), agent 6-d (cartpole-like). `first`
    keeps only the first pairs of the draw (the same pairs, without the others' distances)."""

    def walk(dim):
        velocity = np.cumsum(rng.normal(size=(batch, steps, dim)), axis=1) * 0.1
        return np.cumsum(velocity + 0.3 * rng.normal(size=(batch, steps, dim)), axis=1)[:first]

    dist = jax.jit(jax.vmap(gw.pairwise_distances))
    return dist(jnp.asarray(walk(4), jnp.float32)), dist(jnp.asarray(walk(6), jnp.float32))


def timed(fn, *args, repeats):
    out = jax.block_until_ready(fn(*args))  # compile + warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - start)
    return statistics.median(times), out


def ott_solver(epsilon):
    from ott.geometry import geometry
    from ott.problems.quadratic import quadratic_problem
    from ott.solvers.linear import sinkhorn
    from ott.solvers.quadratic import gromov_wasserstein

    solver = gromov_wasserstein.GromovWasserstein(sinkhorn.Sinkhorn(), epsilon=epsilon)

    def one(Ce, Ca):
        prob = quadratic_problem.QuadraticProblem(geometry.Geometry(cost_matrix=Ce), geometry.Geometry(cost_matrix=Ca))
        plan = solver(prob).matrix
        return gw.gw_cost(Ce, Ca, plan)

    return jax.jit(jax.vmap(one))


def pot_cg(Ce, Ca):
    import ot

    Ce, Ca = np.asarray(Ce, np.float64), np.asarray(Ca, np.float64)
    p, q = ot.unif(len(Ce)), ot.unif(len(Ca))
    start = time.perf_counter()
    _, log = ot.gromov.gromov_wasserstein(Ce, Ca, p, q, "square_loss", log=True)
    return log["gw_dist"], time.perf_counter() - start


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--T", type=cli.positive_ints, default="250,500,1000", help="episode lengths, comma-separated")
    parser.add_argument("--B", type=cli.positive_ints, default="1,16,64,256", help="batch sizes, comma-separated")
    parser.add_argument("--pot-pairs", type=cli.positive_int, default=3, help="pairs per T solved by POT CG")
    parser.add_argument("--repeats", type=cli.positive_int, default=3)
    parser.add_argument("--solvers", default=",".join(OURS), help=f"ours to run, of {', '.join(OURS)}")
    parser.add_argument("--no-ott", action="store_true", help="skip OTT-JAX")
    parser.add_argument("--ott-epsilon", type=cli.positive_float, default=5e-3)
    parser.add_argument("--out", type=cli.output_file, default="benchmarks/results/gw_solvers.json")
    args = parser.parse_args(argv)
    lengths, batches = args.T, args.B
    unknown = set(args.solvers.split(",")) - set(OURS)
    if unknown:
        parser.error(f"unknown solvers {sorted(unknown)}; expected some of {', '.join(OURS)}")
    ours = {name: OURS[name] for name in args.solvers.split(",")}

    device = jax.devices()[0]
    print(f"device: {device.device_kind} ({jax.default_backend()}), jax {jax.__version__}")
    rows = []
    for steps in lengths:
        rng = np.random.default_rng(steps)
        Ce_all, Ca_all = trajectory_pairs(rng, max(batches), steps)
        k = min(args.pot_pairs, max(batches))
        pot = [pot_cg(Ce_all[i], Ca_all[i]) for i in range(k)]
        pot_cost = np.array([c for c, _ in pot])
        rows.append(dict(T=steps, B=1, solver="pot-cg (cpu)", seconds=statistics.median([t for _, t in pot]),
                         ratio_to_pot=1.0))
        for batch in batches:
            Ce, Ca = Ce_all[:batch], Ca_all[:batch]
            solvers = {name: jax.jit(jax.vmap(functools.partial(gw.solve, **kw))) for name, kw in ours.items()}
            for name, fn in solvers.items():
                sec, out = timed(fn, Ce, Ca, repeats=args.repeats)
                cost = np.asarray(out.cost)
                n = min(k, batch)
                rows.append(dict(T=steps, B=batch, solver=name, seconds=sec,
                                 ratio_to_pot=float(np.median(cost[:n] / pot_cost[:n])),
                                 marginal_error=float(jnp.max(out.marginal_error))))
            if not args.no_ott:
                sec, cost = timed(ott_solver(args.ott_epsilon), Ce, Ca, repeats=max(1, args.repeats - 1))
                n = min(k, batch)
                rows.append(dict(T=steps, B=batch, solver=f"ott-jax (eps={args.ott_epsilon:g})", seconds=sec,
                                 ratio_to_pot=float(np.median(np.asarray(cost)[:n] / pot_cost[:n]))))
            for row in rows:
                row.setdefault("solves_per_s", row["B"] / row["seconds"])
            last = [r for r in rows if r["T"] == steps and r["B"] == batch]
            for r in last:
                print(f"T={r['T']:5d} B={r['B']:4d} {r['solver']:22s} {r['seconds']*1e3:10.1f} ms "
                      f"{r['solves_per_s']:9.1f} solves/s  GW²/POT {r['ratio_to_pot']:.3f}", flush=True)

    header = "| T | B | solver | ms / batch | solves/s | median GW² / POT CG |"
    print("\n" + header + "\n|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['T']} | {r['B']} | {r['solver']} | {r['seconds']*1e3:.1f} | {r['solves_per_s']:.1f} | {r['ratio_to_pot']:.3f} |")
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(dict(device=device.device_kind, backend=jax.default_backend(), jax=jax.__version__,
                       host=platform.node(), pot_pairs=args.pot_pairs, rows=rows), f, indent=1)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
