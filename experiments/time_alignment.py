"""Would a linear term, time alignment or a start anchor, rank the agent domain's expert first? Fused GW.

GW cannot tell a trajectory from its isometric images. For pendulum → cartpole two of them are
reachable from the hanging start: flipping the pole's height (cos θ → −cos θ) together with
reversing time (t → T − t) maps the demo's swing-up, then upright rest, onto a hanging rest, then a
swing-up at the end, and both maps keep every distance, the time feature's too
(`--time-feature`). Both episodes, though, start at t = 0 in their task's initial state. A linear
term that charges the coupling for matching steps at different times, M_ij = (t_i / T_E − t_j /
T_A)², breaks both symmetries: fused GW (Vayer et al. 2019), minimising
(1 − α) <M, θ> + α GW²(θ) (α = 1: plain GW). This solves it with POT's
`fused_gromov_wasserstein` for each candidate of `gw_alignment.py` (the agent domain's own expert,
zero and random actions, the policies of `--policy` run directories) and prints the GW² of the
plan it finds (the distortion that GWIL's pseudo-rewards sum to), on every `--subsample`th step,
uniform masses, each trajectory's distances divided by its own max (or, `--distance-scale expert`,
by the demo's).

    python experiments/time_alignment.py --policy experiments/policies/pendulum_cartpole-h100-uniform \\
        --policy experiments/policies/pendulum_cartpole-h100-ramp

`--term start` swaps the time cost for a start anchor, M_ij = (D_E(i, 0) − D_A(j, 0))²: each step's
distance from its own trajectory's first step (in the units of its distance matrix), compared
across the domains. Both episodes start in their task's initial state, so it charges the
coupling for matching the demo's upright rest, far from its hanging start, with a hanging rest
near the agent's, and for the time-reversed swing; an isometric copy from the same start still
pays 0, as Theorem 1 asks. Unlike the time term it leaves the pace free.

`--agent-only-dims 0` appends the cartpole's cart x (× `--agent-only-weight`) to the agent's
features, with no counterpart in the demo, as the main job's flags do: a cart held still adds
nothing to the agent's distances, one that drifts distorts them. With `--term start
--agent-only-scope anchor` they enter the anchor's distances from the start alone (the main job's
`--agent-only-scope anchor`): GW's distances stay the pole's, and a cart parked far out pays in the
anchor for every step it stays there. `--agent-only-scope rest` (the main job's) keeps them out of
both and adds R_ij = (the agent step j's distance from its first step along them)² on the demo's
rest steps i (those within `--rest-tolerance` of its last one), 0 elsewhere, at weight 1 beside
GW²: in POT's terms M + α / (1 − α) R, so every α must be below 1. `--rest-pose F` (the main
job's) adds F |x_e(i) − x_a(j)|² / (the demo's largest feature distance)² on the demo's rest steps
to R: the pose the demo rests in, which GW cannot tell from a mirror image (`--feature-scale
demo_std` only, where the features correspond one to one).

`--feature-scale demo_std` first divides each feature dimension of both sides by the demo's std
along it (the main job's `--feature-scale`): the pendulum's angular velocity then no longer drowns
out its pose.

A ranking only (the main job has the two terms as `--time-alignment W` and `--start-anchor W`,
W = (1 − α) / α). Writes JSON (default experiments/results/time_alignment_<pair>.json, with
`--term start` …/start_anchor_<pair>.json).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Optional, Tuple

import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import envs  # noqa: E402
from gw_alignment import AGENT_EXPERT, candidates  # noqa: E402  (beside this script)
from gwil_jax import cli, demos, gw, run  # noqa: E402
from gwil_jax.gwil import (AGENT_ONLY_SCOPES, FEATURE_SCALES, agent_only_coords, check_obs_dims,  # noqa: E402
                           compared_obs, demo_at_rest, demo_dimension_scale, feature_spread, feature_width,
                           with_agent_only)


def linear_cost(C_e: np.ndarray, C_a: np.ndarray, term: str,
                from_start: Optional[np.ndarray] = None) -> np.ndarray:
    """(n, m) cost of matching expert step i with agent step j, from the distance matrices C_e
    (n, n) and C_a (m, m) of two trajectories: "time", (t_i / n − t_j / m)² with t the step's
    midpoint; "start", (C_e[i, 0] − d_j)², each step's distance from its trajectory's start, d_j
    = `from_start` (m,) where given (the agent-only dimensions of the anchor alone), else C_a[j, 0]."""
    n, m = len(C_e), len(C_a)
    if term == "time":
        u_e, u_a = (np.arange(n) + 0.5) / n, (np.arange(m) + 0.5) / m
    else:
        u_e, u_a = C_e[:, 0], (C_a[:, 0] if from_start is None else from_start)
    return (u_e[:, None] - u_a[None]) ** 2


def fused_gw2(C_e: np.ndarray, C_a: np.ndarray, alpha: float, term: str = "time",
              from_start: Optional[np.ndarray] = None, rest: Optional[np.ndarray] = None) -> Tuple[float, float]:
    """GW² of the fused-GW plan θ between uniform measures on C_e (n, n) and C_a (m, m), with the
    `linear_cost` M of `term` (and `from_start`) weighted 1 − alpha (alpha = 1: plain GW), and <M, θ>.
    `rest` (n, m), where given, is a cost weighted alpha as GW² is (alpha < 1), and joins M."""
    import ot

    n, m = len(C_e), len(C_a)
    p, q = ot.unif(n), ot.unif(m)
    M = linear_cost(C_e, C_a, term, from_start)
    if rest is not None:
        M = M + alpha / (1.0 - alpha) * rest
    if alpha == 1.0:
        plan = ot.gromov.gromov_wasserstein(C_e, C_a, p, q, "square_loss")
    else:
        plan = ot.gromov.fused_gromov_wasserstein(M, C_e, C_a, p, q, "square_loss", alpha=alpha)
    gw2 = ot.gromov.gwloss(*ot.gromov.init_matrix(C_e, C_a, plan.sum(1), plan.sum(0), "square_loss"), plan)
    return float(gw2), float(np.sum(M * plan))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--pair", default="pendulum_cartpole", choices=sorted(run.PAIRS))
    p.add_argument("--policy", action="append", default=[], help="a gwil_jax.run directory (repeatable)")
    p.add_argument("--alphas", default="1,0.9,0.5,0.2", help="weights of GW² against the time term, comma-separated")
    p.add_argument("--subsample", type=int, default=8)
    p.add_argument("--state-action", action="store_true", help="compare state-action pairs (default: states)")
    p.add_argument("--agent-obs-dims", type=cli.index_tuple, help="agent observation dimensions to compare")
    p.add_argument("--expert-obs-dims", type=cli.index_tuple, help="demo observation dimensions to compare")
    p.add_argument("--distance-scale", choices=["own", "expert"], default="own",
                   help="divide each trajectory's distances by its own max (the paper) or by the demo's")
    p.add_argument("--feature-scale", choices=list(FEATURE_SCALES), default="none",
                   help="divide each feature dimension of both sides by the demo's std along it (demo_std), "
                        "as the main job's --feature-scale does")
    p.add_argument("--agent-only-dims", type=cli.index_tuple, default=(),
                   help="agent observation dimensions appended to its features with no demo counterpart, as the "
                        "main job's --agent-only-dims (the cartpole's cart x: 0)")
    p.add_argument("--agent-only-weight", type=float, default=1.0, help="what --agent-only-dims are multiplied by")
    p.add_argument("--agent-only-scope", choices=AGENT_ONLY_SCOPES, default="gw",
                   help="where --agent-only-dims enter: GW's distances (and so the anchor's), the start "
                        "anchor's distances from the start alone, or a term on the demo's rest alone, as the "
                        "main job's --agent-only-scope")
    p.add_argument("--rest-tolerance", type=float, default=0.05,
                   help="under --agent-only-scope rest, the demo's rest: its steps within this of its last one")
    p.add_argument("--rest-pose", type=float, default=0.0,
                   help="weight of the main job's --rest-pose term (needs --feature-scale demo_std, --alphas below 1)")
    p.add_argument("--term", choices=["time", "start"], default="time",
                   help="the linear cost: time alignment, or each step's distance from its start compared")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=cli.output_file)
    args = p.parse_args(argv)
    if args.agent_only_scope == "anchor" and not (args.term == "start" and args.agent_only_dims):
        p.error("--agent-only-scope anchor puts --agent-only-dims into the start anchor alone: it needs "
                "--term start and --agent-only-dims")
    try:
        alphas = [float(a) for a in args.alphas.split(",")]
    except ValueError:
        p.error(f"--alphas takes comma-separated numbers in (0, 1], got {args.alphas!r}")
    if not all(0 < a <= 1 for a in alphas):
        p.error(f"--alphas must lie in (0, 1], got {alphas}")
    if args.agent_only_scope == "rest" and not (args.agent_only_dims and max(alphas) < 1):
        p.error("--agent-only-scope rest needs --agent-only-dims and --alphas below 1 (its term is weighted as GW² is)")
    if args.rest_pose and not (args.rest_pose > 0 and args.feature_scale == "demo_std" and max(alphas) < 1):
        p.error("--rest-pose takes a weight > 0 and needs --feature-scale demo_std and --alphas below 1")
    expert_env, agent_env = run.PAIRS[args.pair]
    demo = demos.load(demos.shipped(expert_env))
    expert, agent = envs.make(expert_env), envs.make(agent_env)

    def features(task, obs, action, dims, what):
        """Every `subsample`-th step's features as the main job builds them (`compared_obs`)."""
        obs = compared_obs(jnp.asarray(obs), dims, task, what)
        return task.features(obs, jnp.asarray(action), not args.state_action)[:: args.subsample]

    try:
        check_obs_dims(args.agent_obs_dims, agent, "--agent-obs-dims")  # before the rollouts
        check_obs_dims(args.agent_only_dims or None, agent, "--agent-only-dims")
        x_e = features(expert, demo.obs, demo.action, args.expert_obs_dims, "--expert-obs-dims")
    except ValueError as e:  # an obs dimension the task lacks
        p.error(str(e))
    dim_scale = demo_dimension_scale(x_e) if args.feature_scale == "demo_std" else 1.0  # the sides' widths may differ
    x_e = x_e / dim_scale
    d_a = feature_width(agent, args.agent_obs_dims, not args.state_action)
    if args.feature_scale == "demo_std" and d_a != x_e.shape[1]:
        p.error(f"--feature-scale demo_std pairs the agent's {d_a} feature dimensions with the demo's "
                f"{x_e.shape[1]} one by one: choose matching --agent-obs-dims/--expert-obs-dims")
    demo_max = feature_spread(x_e)
    C_e = np.asarray(gw.pairwise_distances(x_e), np.float64)
    trajs = candidates(agent_env, args.policy, args.seed, agent.episode_length, expert_env, demo)
    scale = demo_max if args.distance_scale == "expert" else None
    at_rest = np.asarray(demo_at_rest(jnp.asarray(C_e), args.rest_tolerance))  # the demo's rest steps
    demo_pose = jnp.asarray(x_e) / demo_max  # the demo's features in the rest-pose term's units
    table = {}
    for name, (obs, action, ret) in trajs.items():
        x_a = features(agent, obs, action, args.agent_obs_dims, "--agent-obs-dims") / dim_scale
        x_only = with_agent_only(x_a, jnp.asarray(obs), args.agent_only_dims, args.agent_only_weight, args.subsample)
        from_start = rest = None
        unit = demo_max if scale is not None else feature_spread(x_a)  # C_a's, before any agent-only dims
        if args.rest_pose:  # the shared features' squared distance from the demo's rest steps they are matched to
            rest = args.rest_pose * at_rest[:, None] * np.asarray(
                gw.feature_cost(demo_pose, x_a / demo_max, jnp.ones(len(x_e)), jnp.ones(len(x_a))),
                np.float64)
        if args.agent_only_scope == "rest":  # GW on x_a; the offsets along the agent-only dims at the demo's rest
            only = agent_only_coords(jnp.asarray(obs), args.agent_only_dims, args.agent_only_weight, args.subsample)
            offset = np.asarray(jnp.linalg.norm(only - only[0], axis=-1) / unit, np.float64)
            rest = at_rest[:, None] * offset[None] ** 2 + (0.0 if rest is None else rest)
        elif args.agent_only_scope == "anchor":  # GW on x_a; the anchor's distances from the start on x_only
            from_start = np.asarray(jnp.linalg.norm(x_only - x_only[0], axis=-1) / unit, np.float64)
        else:
            x_a = x_only
        C_a = np.asarray(gw.pairwise_distances(x_a, scale=scale), np.float64)
        table[name] = {"true_return": float(ret)}
        for a in alphas:  # GW² of the plan, and the fused objective it minimises
            gw2, linear = fused_gw2(C_e, C_a, a, args.term, from_start, rest)
            table[name][f"alpha={a}"], table[name][f"alpha={a} objective"] = gw2, a * gw2 + (1 - a) * linear
    cols = [f"alpha={a}" for a in alphas]
    best = {c: min(table, key=lambda n: table[n][c]) for c in cols}
    print(f"GW² of the fused-GW plan ({args.term} term) to the {expert_env} demo, every {args.subsample}th step, "
          f"{'state-action' if args.state_action else 'state'} features, dims compared: demo "
          f"{args.expert_obs_dims or 'all'}, agent {args.agent_obs_dims or 'all'}, distances scaled by the "
          f"{args.distance_scale} max; lowest per column *")
    print(f"{'candidate':48s} {'return':>7s} " + " ".join(f"{c:>11s}" for c in cols))
    for name, row in table.items():
        print(f"{name:48s} {row['true_return']:7.0f} "
              + " ".join(f"{row[c]:10.4f}{'*' if best[c] == name else ' '}" for c in cols))
    if AGENT_EXPERT in table:  # the expert's margin: the runner-up's value over the expert's (> 1: ranked first)
        margins = {c: min(v[c] for n, v in table.items() if n != AGENT_EXPERT) / table[AGENT_EXPERT][c]
                   for c in cols + [f"{c} objective" for c in cols]}
        for what, suffix in (("GW²", ""), ("fused objective", " objective")):
            print(f"runner-up / expert, {what}: " + ", ".join(f"{c}: {margins[c + suffix]:.2f}" for c in cols))
    else:
        margins = None
    stem = "time_alignment" if args.term == "time" else "start_anchor"
    out = args.out or os.path.join("experiments", "results", f"{stem}_{args.pair}.json")
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    with open(out, "w") as f:
        json.dump({"pair": args.pair, "subsample": args.subsample, "state_action": args.state_action,
                   "expert_obs_dims": args.expert_obs_dims, "agent_obs_dims": args.agent_obs_dims,
                   "distance_scale": args.distance_scale, "feature_scale": args.feature_scale, "term": args.term,
                   "agent_only_dims": list(args.agent_only_dims), "agent_only_weight": args.agent_only_weight,
                   "agent_only_scope": args.agent_only_scope, "rest_tolerance": args.rest_tolerance,
                   "rest_pose": args.rest_pose,
                   "alphas": alphas, "table": table,
                   "runner_up_over_expert": margins}, f, indent=1)


if __name__ == "__main__":
    main()
