"""Would GW rank walking first if it could see how far each runner travels? cheetah → walker.

A steady speed is invisible to GW: the runners' observations hold their velocities but not their
x (dm_control leaves it out), and adding one constant to a feature of every step keeps every
pairwise distance. So a walker that pedals on its back can match the running cheetah better
than the walker expert does (experiments/README.md, "Cheetah → walker"). The main job's
`--travel-feature W` appends to both sides' features the distance travelled so far
(`envs.Task.travelled`: the running sum of the root's horizontal velocity × the control step),
× one weight for both, chosen so that the demo's travel spans W × its largest feature distance.
This solves GW exactly as the main job poses it (`make_gwil`: state-action features, every
`--subsample`th step, uniform mass, `--gw-starts` starting plans, distances divided by each
trajectory's own max or, `--distance-scale expert`, by the demo's) at each W of `--ratios` for
the candidates of `gw_alignment.py` (the walker expert's demo, zero and random actions, the
policies of `--policy` run directories), and prints where the walker expert ranks.

    python experiments/travel_feature.py --distance-scale expert \\
        --policy experiments/policies/cheetah_walker-h100-16min \\
        --policy experiments/policies/cheetah_walker-h200-16k-updates \\
        --policy experiments/policies/cheetah_walker-h100-16k-updates-30min

A ranking only. Writes JSON (default experiments/results/travel_feature_cheetah_walker.json).
"""

from __future__ import annotations

import argparse
import os
import sys

import jax
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import envs  # noqa: E402
from experiments.loop import write_result  # noqa: E402
from gw_alignment import AGENT_EXPERT, as_episode, candidates  # noqa: E402  (beside this script)
from gwil_jax import cli, demos  # noqa: E402
from gwil_jax.gwil import GWILConfig, expert_side, make_gwil  # noqa: E402

EXPERT_ENV, AGENT_ENV = "cheetah_run", "walker_walk"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--policy", action="append", default=[], help="a gwil_jax.run directory (repeatable)")
    p.add_argument("--ratios", type=lambda s: [float(v) for v in s.split(",")], default=[0.0, 0.5, 1.0, 1.5, 2.0, 3.0],
                   help="the demo's travel over its largest feature distance (0: no travel feature)")
    p.add_argument("--subsample", type=int, default=4, help="as the GPU preset")
    p.add_argument("--gw-starts", type=int, default=5, help="the main job's --gw-starts")
    p.add_argument("--distance-scale", choices=["own", "expert"], default="own")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=cli.output_file)
    args = p.parse_args(argv)
    if any(r < 0 or not np.isfinite(r) for r in args.ratios):
        p.error(f"--ratios must be finite and >= 0, got {args.ratios}")
    demo = demos.load(demos.shipped(EXPERT_ENV))
    cheetah, walker = envs.make(EXPERT_ENV), envs.make(AGENT_ENV)
    length = walker.episode_length
    trajs = candidates(AGENT_ENV, args.policy, args.seed, length, EXPERT_ENV, demo)
    travel = float(cheetah.travelled(demo.obs)[-1])
    table = {name: {"true_return": ret, "speed_m_s": float(np.mean(obs[:, walker.x_velocity_dim]))}
             for name, (obs, _, ret) in trajs.items()}
    ranks = {}
    for ratio in args.ratios:
        cfg = GWILConfig(expert_env=EXPERT_ENV, agent_env=AGENT_ENV, subsample=args.subsample, episode_length=length,
                         gw_starts=args.gw_starts, distance_scale=args.distance_scale, travel_feature=ratio)
        g = make_gwil(cfg, demo)
        gw_of = jax.jit(lambda ep, g=g: g.gw_rewards(ep)[1].cost[0])
        col = f"ratio {ratio:g}"
        for name, (obs, action, _) in trajs.items():
            table[name][col] = float(gw_of(as_episode(obs[:length], action[:length], length)))
        ranked = sorted(table, key=lambda n: table[n][col])
        runner_up = ranked[1] if ranked[0] == AGENT_EXPERT else ranked[0]
        side = expert_side(cfg, demo, cheetah)  # for its travel weight
        ranks[col] = {"weight_per_m": None if side.travel_weight is None else float(side.travel_weight),
                      "expert_rank": ranked.index(AGENT_EXPERT) + 1,
                      "expert_over_best_other": table[AGENT_EXPERT][col] / table[runner_up][col],
                      "best_other": runner_up}
    cols = list(ranks)
    print(f"GW² to the {EXPERT_ENV} demo (travels {travel:.1f} m) of {length}-step {AGENT_ENV} episodes with the "
          f"distance travelled appended (--travel-feature = ratio); every {args.subsample}th step, "
          f"{args.gw_starts} starts, distances scaled by the {args.distance_scale} max")
    print(f"{'candidate':44s} {'return':>7s} {'m/s':>6s} " + " ".join(f"{c:>10s}" for c in cols))
    for name, row in table.items():
        cells = " ".join(f"{row[c]:10.4f}" for c in cols)
        print(f"{name:44s} {row['true_return']:7.0f} {row['speed_m_s']:+6.2f} {cells}")
    print(f"{'walker expert: rank of ' + str(len(table)):44s} {'':7s} {'':6s} "
          + " ".join(f"{ranks[c]['expert_rank']:10d}" for c in cols))
    print(f"{'walker expert / best other':44s} {'':7s} {'':6s} "
          + " ".join(f"{ranks[c]['expert_over_best_other']:10.2f}" for c in cols))
    write_result(args.out or os.path.join("experiments", "results", "travel_feature_cheetah_walker.json"),
                 {"demo": EXPERT_ENV, "agent": AGENT_ENV, "demo_travel_m": travel, "subsample": args.subsample,
                  "gw_starts": args.gw_starts, "distance_scale": args.distance_scale, "policies": args.policy,
                  "table": table, "ranks": ranks, "device": jax.devices()[0].device_kind})


if __name__ == "__main__":
    main()
