"""Which GW solve should the training loop run? The loop's own problems, solved several ways.

`benchmarks/gw_solvers.py` times the solvers on smooth random walks at T = 1000. The main job
solves other problems: the pair's demo, every `--subsample`-th step (T = 250 for the GPU preset),
against the agent's episodes. This builds those problems exactly as `GWIL.gw_rewards` does
(features, measure, distance scale) for episodes of random actions, of the shipped GWIL
policies and of the agent domain's own expert, and solves them with the loop's default (40
Frank-Wolfe steps of 50 Sinkhorn iterations, no coarsening), coarsened variants
(`gw.solve(coarsen=k)`, epsilon 1e-5, 60 iterations, polished: the GW bar's settings) and
smaller budgets of steps and Sinkhorn iterations. For each variant: the median GW² over POT's exact CG (first
`--pot-pairs` episodes, float64 on the CPU) and over the default (all episodes), how far its
pseudo-rewards are from the default's (relative L2, and their correlation), and its seconds per
batch on this machine (compile excluded). Times from a CPU are only a hint of a GPU's ratios:
`benchmarks/scaling.py --solver-iters 40,20` (or `--gw-coarsen 1,2`) measures the loop's split on
the GPU.

    python experiments/gw_loop_solver.py --pair pendulum_cartpole \\
        --policy experiments/policies/pendulum_cartpole-h100-ramp

Writes JSON (default experiments/results/gw_loop_solver_<pair>.json).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "benchmarks"))

from gwil_jax import cli, demos, run  # noqa: E402
from gwil_jax.gwil import GWILConfig, agent_side, expert_side, make_gwil  # noqa: E402

import gw_alignment  # noqa: E402  (its candidate trajectories: expert demo, policies)
import gw_solvers  # noqa: E402  (the GW benchmark's solver budgets)

# The GW bar's budget for coarsened solves, as benchmarks/scaling.py takes it.
COARSE = dict(gw_epsilon=gw_solvers.OURS["cg-coarse8"]["epsilon"],
              solver_iters=gw_solvers.OURS["cg-coarse8"]["max_iters"])
# name → GWILConfig fields of the GW solve; the first is the reference.
VARIANTS = {
    "default": dict(),  # coarsen 1, 40 Frank-Wolfe steps of 50 Sinkhorn iterations, epsilon 1e-4
    "coarsen 2": dict(gw_coarsen=2, **COARSE),
    "coarsen 4": dict(gw_coarsen=4, **COARSE),
    "coarsen 8": dict(gw_coarsen=8, **COARSE),
    "20 Frank-Wolfe steps": dict(solver_iters=20),
    "25 Sinkhorn iterations": dict(sinkhorn_iters=25),
    "20 steps of 25 Sinkhorn": dict(solver_iters=20, sinkhorn_iters=25),
}


def episodes(cfg: GWILConfig, demo, policy_dirs, batch: int, seed: int):
    """A batch of episode dicts as `gw_rewards` takes them: random actions, then the policies'
    and the agent domain's expert (each one episode), `batch` in all."""
    g = make_gwil(cfg, demo)
    trajs = gw_alignment.candidates(cfg.agent_env, policy_dirs, seed, cfg.episode_length, cfg.expert_env, demo)
    named = [n for n in trajs if "then zero actions" not in n
             and n not in ("zero actions", "random actions") and not n.startswith(gw_alignment.MIRROR)]
    fixed = [gw_alignment.as_episode(*trajs[n][:2], cfg.episode_length) for n in named]
    n_random = batch - len(fixed)
    if n_random < 1:
        raise ValueError(f"--batch {batch} leaves no room for random episodes beside {len(fixed)} named ones")
    actor = g.agent.init(jax.random.PRNGKey(seed)).actor
    rand = jax.jit(lambda k: g.rollout(actor, k, n_random, random=True))(jax.random.PRNGKey(seed + 1))
    keys = ("obs", "action", "alive")
    ep = {k: jnp.concatenate([rand[k]] + [f[k] for f in fixed]) for k in keys}
    return ep, ["random actions"] * n_random + named


def pot_costs(cfg: GWILConfig, demo, ep, count: int) -> np.ndarray:
    """POT's exact CG (float64) on the first `count` episodes' problems as `gw_rewards` poses them."""
    import ot

    import envs

    agent = envs.make(cfg.agent_env)
    side = expert_side(cfg, demo, envs.make(cfg.expert_env))  # as make_gwil poses it
    C_e, a = np.asarray(side.C_e, np.float64), np.asarray(side.a, np.float64)
    C_as, bs = agent_side(cfg, agent, {k: v[:count] for k, v in ep.items()}, side)
    costs = []
    for C_a, b in zip(np.asarray(C_as, np.float64), np.asarray(bs, np.float64)):
        keep = b > 0
        _, log = ot.gromov.gromov_wasserstein(C_e, C_a[np.ix_(keep, keep)], a / a.sum(), b[keep] / b[keep].sum(),
                                              "square_loss", log=True)
        costs.append(float(log["gw_dist"]))
    return np.array(costs)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--pair", default="pendulum_cartpole", choices=sorted(run.PAIRS))
    p.add_argument("--policy", action="append", default=[], help="a gwil_jax.run directory (repeatable)")
    p.add_argument("--preset", default="gpu", choices=sorted(run.PRESETS), help="whose subsample and features")
    p.add_argument("--batch", type=int, default=64, help="episodes per batch")
    p.add_argument("--pot-pairs", type=int, default=4)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--variants", default=",".join(VARIANTS), help=f"of: {', '.join(VARIANTS)}")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=cli.output_file)
    args = p.parse_args(argv)
    unknown = [v for v in args.variants.split(",") if v not in VARIANTS]
    if unknown:
        p.error(f"unknown variants {unknown}; expected some of {', '.join(VARIANTS)}")
    expert_env, agent_env = run.PAIRS[args.pair]
    demo = demos.load(demos.shipped(expert_env))
    base = run.config_from(run.parse(["--pair", args.pair, "--preset", args.preset]))
    ep, names = episodes(base, demo, args.policy, args.batch, args.seed)
    pot = pot_costs(base, demo, ep, min(args.pot_pairs, args.batch))

    rows, reference = [], None
    for name in args.variants.split(","):
        cfg = dataclasses.replace(base, **VARIANTS[name])
        fn = jax.jit(make_gwil(cfg, demo).gw_rewards)
        jax.block_until_ready(fn(ep))  # compile
        times = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            rewards, out = jax.block_until_ready(fn(ep))
            times.append(time.perf_counter() - start)
        rewards, cost = np.asarray(rewards), np.asarray(out.cost)
        if reference is None:
            reference = (rewards, cost)
        ref_r, ref_c = reference
        row = dict(variant=name, **VARIANTS[name], seconds=statistics.median(times),
                   ratio_to_pot=float(np.median(cost[: len(pot)] / pot)),
                   ratio_to_default=float(np.median(cost / ref_c)),
                   ratio_to_default_max=float(np.max(cost / ref_c)),
                   reward_rel_l2=float(np.linalg.norm(rewards - ref_r) / np.linalg.norm(ref_r)),
                   reward_corr=float(np.corrcoef(rewards.ravel(), ref_r.ravel())[0, 1]))
        rows.append(row)
        print(f"{name:22s} {row['seconds']:7.3f} s  GW²/POT {row['ratio_to_pot']:.5f}  GW²/default median "
              f"{row['ratio_to_default']:.5f} max {row['ratio_to_default_max']:.5f}  rewards: rel L2 "
              f"{row['reward_rel_l2']:.4f}, corr {row['reward_corr']:.5f}", flush=True)
    t = base.episode_length // base.subsample
    print(f"\n{args.pair}: {args.batch} episodes ({names.count('random actions')} of random actions, "
          f"{', '.join(n for n in names if n != 'random actions')}) × T={t} vs the {expert_env} demo; "
          f"measure {base.measure}, {'states' if base.state_only else 'state-action'}, "
          f"{base.distance_scale} scale; {jax.devices()[0].device_kind}")
    print("| variant | s / batch | GW² / POT CG | GW² / default (median, max) | rewards: rel. L2 to default | corr. |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['variant']} | {r['seconds']:.3f} | {r['ratio_to_pot']:.5f} | {r['ratio_to_default']:.5f}, "
              f"{r['ratio_to_default_max']:.5f} | {r['reward_rel_l2']:.4f} | {r['reward_corr']:.5f} |")
    out = args.out or os.path.join("experiments", "results", f"gw_loop_solver_{args.pair}.json")
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    with open(out, "w") as f:
        json.dump(dict(pair=args.pair, preset=args.preset, batch=args.batch, T=t, episodes=names,
                       pot_cg=pot.tolist(), device=jax.devices()[0].device_kind, rows=rows), f, indent=1)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
