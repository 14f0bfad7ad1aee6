"""Where does a cartpole policy lose its true return?

cartpole_swingup pays each step upright × centered × small_control × small_velocity
(`envs/cartpole.py`, dm_control's reward): the pole's height (in [0, 1]), the cart's distance
from the rail's centre ([0.5, 1]), the force ([0.8, 1]) and the pole's angular velocity ([0.5,
1]). GW on the pole's dimensions (`--agent-obs-dims 1,2,4`) sees the pole and, on state-action
pairs, the force, but not the cart's position, so a policy can imitate the pole and still lose
return to a cart that drifts. For every seed of each run directory this plays one deterministic
MJX episode and reports its return, and what it would earn were each factor 1 in turn (the others
as they were): the return each factor costs. Beside them: the first step within 18° of upright,
the fraction of steps there, and the mean |cart position| (m) and |action| (in [−1, 1]) in them.

    python experiments/reward_terms.py --policy experiments/policies/pendulum_cartpole-cpu-pole-demo-std

Prints a table and writes JSON (default experiments/results/reward_terms_cartpole.json).
"""

from __future__ import annotations

import argparse
import os
import sys

import jax
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from experiments.loop import run_policies, write_result  # noqa: E402
from gwil_jax import cli  # noqa: E402
from gwil_jax.evaluate import Episode, mjx_episode  # noqa: E402

TASK = "cartpole_swingup"
FACTORS = ("upright", "centered", "small_control", "small_velocity")
UPRIGHT_COSINE = 0.95  # within 18° of upright, as experiments/demo_ceiling.py counts it
COS, CART_X = 1, 0  # cartpole_swingup's observation: cart x, cos, sin (of the pole angle), ẋ, θ̇


def breakdown(ep: Episode) -> dict:
    """One cartpole episode's return, the return lost to each reward factor (the return with that
    factor alone set to 1, minus the return), and, over the states its steps acted in (`ep.obs`),
    the first one within 18° of upright, the fraction there, and the mean |cart x| (m) and
    |force| (`ep.action`) in them."""
    product = np.prod([ep.terms[f] for f in FACTORS], axis=0)
    np.testing.assert_allclose(product, ep.reward, rtol=1e-5, atol=1e-6)  # the factors are the reward
    lost = {f: float(np.sum(product / np.maximum(ep.terms[f], 1e-12)) - ep.total) for f in FACTORS}
    up = ep.obs[:, COS] >= UPRIGHT_COSINE
    return {
        "return": ep.total,
        "lost_to": lost,
        "first_upright_step": int(np.argmax(up)) if up.any() else None,
        "upright_fraction": float(up.mean()),
        "mean_abs_cart_x_upright_m": float(np.abs(ep.obs[up, CART_X]).mean()) if up.any() else None,
        "mean_abs_force_upright": float(np.abs(ep.action[up, 0]).mean()) if up.any() else None,
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", action="append", required=True,
                   help="a run directory of a cartpole task (repeatable); played on cartpole_swingup")
    p.add_argument("--seed", type=int, default=0, help="the episode's reset key")
    p.add_argument("--out", type=cli.output_file, default="experiments/results/reward_terms_cartpole.json")
    args = p.parse_args(argv)
    rows = {}
    for run_dir in args.policy:
        _, acts = run_policies(p, run_dir)
        if (acts[0].observation_size, acts[0].action_size) != (5, 1):  # a cartpole, of any of its tasks
            p.error(f"{run_dir} acts in {acts[0].env_name}, whose spaces are not {TASK}'s")
        for s, act in enumerate(acts):
            ep = mjx_episode(act, TASK, jax.random.PRNGKey(args.seed), action_repeat=act.action_repeat)
            rows[f"{os.path.basename(os.path.normpath(run_dir))} seed {s}"] = breakdown(ep)
    print(f"{'policy':52s} {'return':>7s} " + " ".join(f"{'-' + f:>15s}" for f in FACTORS)
          + f" {'first up':>9s} {'up %':>6s} {'|x| m':>6s} {'|u|':>5s}")
    for name, r in rows.items():
        fmt = lambda v, spec: format(v, spec) if v is not None else "-"  # noqa: E731
        print(f"{name:52s} {r['return']:7.1f} " + " ".join(f"{r['lost_to'][f]:15.1f}" for f in FACTORS)
              + f" {fmt(r['first_upright_step'], '9d')} {100 * r['upright_fraction']:6.1f}"
              f" {fmt(r['mean_abs_cart_x_upright_m'], '6.2f')} {fmt(r['mean_abs_force_upright'], '5.2f')}")
    result = {"task": TASK, "reset_seed": args.seed, "factors": list(FACTORS), "upright_cosine": UPRIGHT_COSINE,
              "policies": rows}
    write_result(args.out, result)
    return result


if __name__ == "__main__":
    main()
