"""Does a longer cart slide beat the cartpole expert in GW² to the pendulum demo?

The ramp-measure GWIL agents (H100, stop 8) leave the pole hanging and slide the cart, then
rest (experiments/README.md, "What the GPU runs taught us"). With each trajectory's distances
divided by its own max, the slide already scores below the expert; with the demo's max
(`--distance-scale expert`) it scores a little above. This stretches each learned slide's cart
position and velocity by a factor k (same timing, pole and actions unchanged: features only, not
a simulated episode) and prints GW² under the ramp measure for both scales, beside the expert's:
does a bigger slide close the gap? The cart's rail ends at |x| = 1.8 m.

    python experiments/cart_slide_probe.py --policy experiments/policies/pendulum_cartpole-h100-ramp

Writes JSON (default experiments/results/cart_slide_probe.json).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import jax
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from gw_alignment import as_episode  # noqa: E402

from experiments.loop import run_policies  # noqa: E402
from gwil_jax import cli, demos  # noqa: E402
from gwil_jax.evaluate import mjx_episode  # noqa: E402
from gwil_jax.gwil import GWILConfig, make_gwil  # noqa: E402

CART_X, CART_V = 0, 3  # cartpole obs: (x, cos, sin, x_dot, theta_dot)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", required=True, help="a pendulum_cartpole gwil_jax.run directory")
    p.add_argument("--stretch", default="0.5,1,1.5,2,3", help="factors k for the cart's position and velocity")
    p.add_argument("--out", type=cli.output_file,
                   default=os.path.join("experiments", "results", "cart_slide_probe.json"))
    args = p.parse_args(argv)
    demo = demos.load(demos.shipped("pendulum_swingup"))
    expert = demos.load(demos.shipped("cartpole_swingup"))
    length = 1000
    gw2 = {}
    for scale in ("own", "expert"):
        cfg = GWILConfig(expert_env="pendulum_swingup", agent_env="cartpole_swingup", subsample=4, measure="ramp",
                         distance_scale=scale, episode_length=length)
        gw2[scale] = jax.jit(lambda ep, g=make_gwil(cfg, demo): g.gw_rewards(ep)[1].cost[0])
    score = lambda obs, action: {s: float(f(as_episode(obs, action, length))) for s, f in gw2.items()}  # noqa: E731
    table = {"cartpole expert demo": score(expert.obs, expert.action)}
    _, acts = run_policies(p, args.policy, "cartpole_swingup")
    for seed, act in enumerate(acts):
        ep = mjx_episode(act, "cartpole_swingup", jax.random.PRNGKey(0), length)
        for k in (float(x) for x in args.stretch.split(",")):
            obs = ep.obs.copy()
            obs[:, [CART_X, CART_V]] *= k
            table[f"seed {seed}, slide x{k:g} (max |x| {np.abs(obs[:, CART_X]).max():.2f} m)"] = score(obs, ep.action)
    print("GW² to the pendulum demo, ramp measure, state-action, every 4th step; distances / own max, / demo's max")
    for name, row in table.items():
        print(f"{name:44s} {row['own']:8.4f} {row['expert']:8.4f}")
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump({"policy": args.policy, "table": table}, f, indent=1)


if __name__ == "__main__":
    main()
