"""Does the GW objective prefer the behaviour we want? Rank agent-domain trajectories by GW².

GWIL can only be as good as its objective: if a trajectory that fails the agent's task is closer
to the expert demo, in GW², than the agent domain's own expert, SAC will find that one. This
rolls out candidate trajectories in the agent task and prints their GW² to the expert demo under
each trajectory measure and feature choice, with their true returns:

  - the agent domain's own expert demo (experiments/demos/<agent_env>.npz), if there is one,
    and its actions replayed for the first 50 / 80 / 95 % of its steps, then zero actions
    (progress part of the way: does GW² fall as a policy gets closer to the expert?);
  - where the agent task is a reflection of the expert's (the maze), the expert demo's own
    actions reflected, replayed from the shared fixed start: Theorem 1's isometric copy, GW² = 0;
    and that copy ended after 50 / 80 / 95 % of its steps (no rest after: the price of stopping
    short alone, which a path that follows the demo slower than it pays when the horizon ends it);
  - zero actions and uniform-random actions;
  - the deterministic policy of every seed of each `--policy` run directory.

    python experiments/gw_alignment.py --pair pendulum_cartpole \\
        --policy experiments/policies/pendulum_cartpole-h100-uniform

A variant is aligned when an expert's path (the agent domain's own, or the reflected demo) has the
lowest GW² of all candidates.
`--restarts N` asks whether a ranking is the solver's doing: it also solves each problem with
POT's exact conditional gradient from N + 2 starting plans (the independent plan a bᵀ, the
time-aligned plan — step i of one matched to the same fraction of the other — and N random
permutations of it) and reports the lowest GW² it finds (needs POT; minutes on a CPU).
`--solver entropic` ranks by the entropic GW of the paper code's config instead (ε = 5e-3).
`--agent-obs-dims 1,2,4` compares only those observation dimensions of the agent's episodes (for
cartpole the pole's: zz, xz, angular velocity, the pendulum's own three): does the objective align
once the cart is out of the picture?
`--expert-obs-dims 2,3` does the same on the demo's side (`GWILConfig.expert_obs_dims` and
`agent_obs_dims`, the main job's flags of those names): the maze's positions, without velocities.
`--coupled-dims 0,1` asks which of the demo's steps each candidate is matched with: for each
variant it also reports the correlation, over the demo's compared steps, between the demo's
observation dimension 0 and the coupling's average of the agent's dimension 1 (for the pendulum and
the cartpole, the pole's height zz: +1 where the coupling matches upright with upright, −1 where it
matches the demo's upright rest with a hanging pole, a mirror image of the demo).
`--start-anchor W` ranks by the main job's objective under its `--start-anchor W` instead: GW² plus
W × the anchor term (each step's distance from its own trajectory's first step, compared across the
matched steps), which charges a maze path that turns back towards its start.
Writes JSON (default experiments/results/gw_alignment_<pair>.json).
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import envs  # noqa: E402
from experiments.loop import seed_policies  # noqa: E402
from gwil_jax import cli, demos, run  # noqa: E402
from gwil_jax.evaluate import mjx_episode  # noqa: E402
from gwil_jax.gwil import MEASURES, GWILConfig, agent_side, expert_side, make_gwil  # noqa: E402


PARTS = (0.5, 0.8, 0.95)


def replay_then_rest(actions: np.ndarray, n: int):
    """A policy that plays the first `n` of `actions` (T, d_act), one per call, then zeros: from a
    fixed start (the maze) the expert's path cut short, the agent left to coast to rest."""
    calls = itertools.count()

    def act(obs):
        i = next(calls)
        return actions[i] if i < n else np.zeros_like(actions[0])

    return act


AGENT_EXPERT = "agent-domain expert demo"  # the candidate of the agent task's own shipped demo
MIRROR = "expert demo, reflected"


def candidates(agent_env: str, policy_dirs, seed: int, length: int, expert_env: str, expert_demo: demos.Demo):
    """name → (obs (T, d_obs), action (T, d_act), true return), episodes of at most `length` steps.
    `expert_demo` is `expert_env`'s demo, the one GW compares against."""
    env, expert = envs.make(agent_env), envs.make(expert_env)
    key = jax.random.PRNGKey(seed)
    out = {}
    own = demos.shipped(agent_env)
    scripted, must_retrace = {}, {}  # name → the demo's steps the replay must retrace
    if os.path.exists(own):
        d = demos.load(own)
        out[AGENT_EXPERT] = (d.obs, d.action, float(d.reward.sum()))
        for part in PARTS:
            name, n = f"expert's first {part:.0%}, then zero actions", int(part * len(d.action))
            scripted[name], must_retrace[name] = replay_then_rest(d.action, n), d.obs[:n]
    if hasattr(env, "reflection") and hasattr(expert, "reflection"):
        # Maps the expert's (x, y) to the agent's; the maze's actions and obs are (x, y) pairs.
        flip = np.asarray(env.reflection * expert.reflection)
        scripted[MIRROR] = replay_then_rest(expert_demo.action * flip, len(expert_demo.action))
        must_retrace[MIRROR] = expert_demo.obs * np.tile(flip, expert_demo.obs.shape[1] // 2)
    rng = np.random.default_rng(seed)
    scripted.update({"zero actions": lambda obs: np.zeros(env.action_size, np.float32),
                     "random actions": lambda obs: rng.uniform(-1, 1, env.action_size).astype(np.float32)})
    for run_dir in policy_dirs:
        for s, act in enumerate(seed_policies(run_dir)[1]):
            scripted[f"{os.path.basename(os.path.normpath(run_dir))} seed {s}"] = act
    rewards = {}
    for name, act in scripted.items():
        ep = mjx_episode(act, agent_env, key, length)
        out[name], rewards[name] = (ep.obs, ep.action, ep.total), ep.reward
    for name, demo_obs in must_retrace.items():
        if not np.allclose(out[name][0][:len(demo_obs)], demo_obs, atol=1e-3):  # another start: not its path
            print(f"{agent_env} does not retrace its demo from this start: no '{name}'", file=sys.stderr)
            del out[name]
    if MIRROR in out:
        obs, action, _ = out[MIRROR]
        for part in PARTS:
            n = int(part * len(obs))
            out[f"{MIRROR}, ended at {part:.0%}"] = (obs[:n], action[:n], float(rewards[MIRROR][:n].sum()))
    return out


def coupled_correlation(coupling, demo_values, agent_values) -> float:
    """Pearson correlation over the demo's steps between `demo_values` (n,) and the average of
    `agent_values` (m,) under each demo step's row of `coupling` (n, m)."""
    row_mass = coupling.sum(1)
    keep = row_mass > 0
    coupled = coupling[keep] @ agent_values / row_mass[keep]
    return float(np.corrcoef(demo_values[keep], coupled)[0, 1])


def as_episode(obs, action, length: int):
    """One trajectory as the batch of one episode that `GWIL.gw_rewards` takes, padded to `length`."""
    alive = np.arange(length) < len(obs)
    pad = lambda x: np.concatenate([x, np.zeros((length - len(x),) + x.shape[1:], x.dtype)])[None]  # noqa: E731
    return {"obs": jnp.asarray(pad(obs), jnp.float32), "action": jnp.asarray(pad(action), jnp.float32),
            "alive": jnp.asarray(alive[None], jnp.float32)}


def lowest_over_starts(C_e, a, C_a, b, restarts: int, rng) -> float:
    """The lowest GW² that POT's exact CG reaches from the independent plan, the time-aligned plan
    and `restarts` random permutations of it (every start has marginals a, b)."""
    import ot

    C_e, a, C_a, b = (np.asarray(x, np.float64) for x in (C_e, a, C_a, b))
    a, b = a / a.sum(), b / b.sum()
    position_e, position_a = np.cumsum(a) - a / 2, np.cumsum(b) - b / 2  # each step's time, as a fraction
    starts = [None, ot.emd_1d(position_e, position_a, a, b)]
    starts += [ot.emd_1d(position_e, rng.permutation(position_a), a, b) for _ in range(restarts)]
    return min(ot.gromov.gromov_wasserstein2(C_e, C_a, a, b, "square_loss", G0=g, max_iter=10_000,
                                             tol_rel=1e-9, tol_abs=1e-9) for g in starts)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--pair", default="pendulum_cartpole", choices=sorted(run.PAIRS))
    p.add_argument("--policy", action="append", default=[], help="a gwil_jax.run directory (repeatable)")
    p.add_argument("--subsample", type=int, default=4, help="as the GPU preset")
    p.add_argument("--distance-scale", choices=["own", "expert"], default="own")
    p.add_argument("--episode-length", type=int, help="agent episodes' horizon (default: the task's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--gw-starts", type=int, default=1, help="the main job's --gw-starts")
    p.add_argument("--restarts", type=int, default=0, help="also POT's CG from this many random starts + 2")
    p.add_argument("--solver", choices=["cg", "entropic"], default="cg",
                   help="the main job's --solver (the paper's code defaults to entropic, epsilon 5e-3)")
    p.add_argument("--gw-epsilon", type=float, help="the main job's --gw-epsilon (default: the solver's)")
    p.add_argument("--time-feature", type=float, default=0.0, help="the main job's --time-feature")
    p.add_argument("--start-anchor", type=float, default=0.0,
                   help="the main job's --start-anchor: each candidate's objective is then GW² plus the anchor term")
    p.add_argument("--agent-obs-dims", type=cli.index_tuple, help="agent observation dimensions to compare, "
                   "e.g. 1,2,4 (default: all)")
    p.add_argument("--expert-obs-dims", type=cli.index_tuple, help="demo observation dimensions to compare, "
                   "e.g. 2,3 (default: all)")
    p.add_argument("--coupled-dims", type=cli.index_tuple, help="E,A: also report the correlation between the "
                   "demo's observation dimension E and the agent's dimension A as the coupling matches them")
    p.add_argument("--out", type=cli.output_file)
    args = p.parse_args(argv)
    if args.restarts and args.start_anchor:
        p.error("--restarts solves GW² alone, without the --start-anchor term")
    if args.coupled_dims is not None and len(args.coupled_dims) != 2:
        p.error(f"--coupled-dims takes two dimensions, E,A; got {len(args.coupled_dims)}")
    expert_env, agent_env = run.PAIRS[args.pair]
    demo = demos.load(demos.shipped(expert_env))
    agent = envs.make(agent_env)
    if args.coupled_dims and not (0 <= args.coupled_dims[0] < demo.obs.shape[1]
                                  and 0 <= args.coupled_dims[1] < agent.observation_size):
        p.error(f"--coupled-dims {args.coupled_dims[0]},{args.coupled_dims[1]}: the demo has {demo.obs.shape[1]} "
                f"observation dimensions and {agent_env} {agent.observation_size}")
    if args.coupled_dims:  # the demo's steps that GW compares, as `expert_features` takes them
        demo_values = np.asarray(demo.obs)[::args.subsample, args.coupled_dims[0]]
    length = args.episode_length or agent.episode_length
    trajs = candidates(agent_env, args.policy, args.seed, length, expert_env, demo)
    variants = [(m, s) for m in MEASURES for s in (False, True)]
    table = {name: {"true_return": ret} for name, (_, _, ret) in trajs.items()}
    for measure, state_only in variants:
        # The GW problem exactly as the main job poses it (features, measure, distance scale).
        cfg = GWILConfig(expert_env=expert_env, agent_env=agent_env, subsample=args.subsample,
                         state_only=state_only, measure=measure, distance_scale=args.distance_scale,
                         episode_length=length, gw_starts=args.gw_starts, solver=args.solver,
                         gw_epsilon=args.gw_epsilon, time_feature=args.time_feature, start_anchor=args.start_anchor,
                         expert_obs_dims=args.expert_obs_dims, agent_obs_dims=args.agent_obs_dims)
        try:
            g = make_gwil(cfg, demo)
        except ValueError as e:  # an obs dimension the task lacks
            p.error(str(e))
        gw_of = jax.jit(lambda ep, g=g: g.gw_rewards(ep)[1])
        col = f"{measure}/{'state' if state_only else 'state-action'}"
        side = expert_side(cfg, demo, envs.make(expert_env)) if args.restarts else None
        for name, (obs, action, _) in trajs.items():
            ep = as_episode(obs[:length], action[:length], length)
            solved = gw_of(ep)
            table[name][col] = float(solved.cost[0])
            if args.coupled_dims:
                coupling = np.asarray(solved.coupling[0])
                agent_values = np.asarray(ep["obs"][0, ::args.subsample, args.coupled_dims[1]])
                table[name][f"{col} coupled corr"] = coupled_correlation(coupling, demo_values, agent_values)
            if args.restarts:
                C_a, b = (np.asarray(v[0]) for v in agent_side(cfg, agent, ep, side))
                keep = b > 0  # the steps before the episode's end
                table[name][f"{col} restarts"] = lowest_over_starts(
                    side.C_e, side.a, C_a[np.ix_(keep, keep)], b[keep], args.restarts, np.random.default_rng(args.seed))
    cols = [f"{m}/{'state' if s else 'state-action'}" for m, s in variants]
    objective = f"GW² + {args.start_anchor:g} × start anchor" if args.start_anchor else "GW²"
    print(f"{objective} ({args.solver} solver) to the {expert_env} demo ({len(demo.obs)} steps) of {length}-step "
          f"episodes, every {args.subsample}th step, distances scaled by the {args.distance_scale} max, "
          f"obs dims compared: expert {args.expert_obs_dims or 'all'}, agent {args.agent_obs_dims or 'all'}; "
          "lowest per column *")
    print(f"{'candidate':44s} {'return':>7s} " + " ".join(f"{c:>20s}" for c in cols))
    best = {c: min(table, key=lambda n: table[n][c]) for c in cols}
    for name, row in table.items():
        cells = " ".join(f"{row[c]:19.4f}{'*' if best[c] == name else ' '}" for c in cols)
        print(f"{name:44s} {row['true_return']:7.0f} {cells}")
    if args.restarts:
        print(f"POT's exact CG, lowest GW² over {args.restarts + 2} starting plans:")
        for name, row in table.items():
            print(f"{name:44s} {row['true_return']:7.0f} " + " ".join(f"{row[c + ' restarts']:19.4f} " for c in cols))
    if args.coupled_dims:
        print(f"correlation of the demo's obs dimension {args.coupled_dims[0]} with the coupled average of the "
              f"agent's dimension {args.coupled_dims[1]}:")
        for name, row in table.items():
            cells = " ".join(f"{row[c + ' coupled corr']:+19.2f} " for c in cols)
            print(f"{name:44s} {row['true_return']:7.0f} {cells}")
    aligned = {c: best[c] in (AGENT_EXPERT, MIRROR) for c in cols}
    print("aligned (an expert's path is closest): " + ", ".join(f"{c}: {v}" for c, v in aligned.items()))
    out = args.out or os.path.join("experiments", "results", f"gw_alignment_{args.pair}.json")
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    with open(out, "w") as f:
        json.dump({"pair": args.pair, "demo": expert_env, "subsample": args.subsample, "episode_length": length,
                   "distance_scale": args.distance_scale, "gw_starts": args.gw_starts, "restarts": args.restarts,
                   "solver": args.solver, "gw_epsilon": args.gw_epsilon, "agent_obs_dims": args.agent_obs_dims,
                   "expert_obs_dims": args.expert_obs_dims,
                   "time_feature": args.time_feature, "start_anchor": args.start_anchor,
                   "coupled_dims": args.coupled_dims,
                   "table": table, "aligned": aligned, "device": jax.devices()[0].device_kind}, f, indent=1)


if __name__ == "__main__":
    main()
