"""What do a run's walkers do? Per seed: true return, torso height and horizontal velocity.

GW² says how well a walker's trajectory matches the cheetah demo, not whether it walks: this
rolls out every seed's deterministic policy of each `--policy` run directory in our MJX
`walker_walk` (one episode from `--seed`'s start) beside the walker expert's demo, and reads
the walker's observation (`envs/walker.py`: 14 body orientations, then the torso height in m,
then qvel, whose second entry is the root's horizontal velocity in m/s): torso height, how
upright the torso is (cosine of its pitch), horizontal velocity, and the RMS speed of the six
leg joints (how hard the legs move, wherever the body goes). Standing is a torso
height of 1.2 m or more; walking is 1 m/s (the bar) in either direction.

    python experiments/walker_gait.py --policy experiments/policies/cheetah_walker-h200-16k-updates

Prints a table and writes JSON (default experiments/results/walker_gait.json).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import jax
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from envs.walker import Walker  # noqa: E402
from experiments.loop import run_policies  # noqa: E402
from gwil_jax import cli, demos  # noqa: E402
from gwil_jax.evaluate import mjx_episode  # noqa: E402

# Indices into walker_walk's observation. The torso's xx orientation is the cosine of its pitch
# (the walker is planar): 1 upright, 0 lying, -1 upside down. qvel is (rootz, rootx, rooty, then
# the six leg joints).
UPRIGHT, HEIGHT, X_VELOCITY, LEG_JOINT_VELOCITIES = 0, 14, Walker.x_velocity_dim, slice(18, 24)


def gait(obs: np.ndarray, total: float) -> dict:
    """Summary of one episode's observations (T, 24)."""
    height, vx = obs[:, HEIGHT], obs[:, X_VELOCITY]
    return {"true_return": total, "torso_height_mean_m": float(height.mean()),
            "torso_height_min_m": float(height.min()), "torso_upright_mean": float(obs[:, UPRIGHT].mean()),
            "x_velocity_mean_m_s": float(vx.mean()), "x_velocity_last_half_m_s": float(vx[len(vx) // 2:].mean()),
            "leg_joint_speed_rms_rad_s": float(np.sqrt(np.mean(obs[:, LEG_JOINT_VELOCITIES] ** 2)))}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", action="append", default=[], help="a gwil_jax.run directory (repeatable)")
    p.add_argument("--seed", type=int, default=0, help="the episode's start")
    p.add_argument("--out", type=cli.output_file, default=os.path.join("experiments", "results", "walker_gait.json"))
    args = p.parse_args(argv)
    d = demos.load(demos.shipped("walker_walk"))
    rows = {"walker expert demo": gait(d.obs, float(d.reward.sum()))}
    for run_dir in args.policy:
        _, acts = run_policies(p, run_dir, "walker_walk")
        for s, act in enumerate(acts):
            ep = mjx_episode(act, "walker_walk", jax.random.PRNGKey(args.seed))
            rows[f"{os.path.basename(os.path.normpath(run_dir))} seed {s}"] = gait(ep.obs, ep.total)
    print(f"{'walker':44s} {'return':>7s} {'torso m':>8s} {'min':>6s} {'upright':>8s} {'vx m/s':>8s} "
          f"{'2nd half':>9s} {'legs rad/s':>11s}")
    for name, r in rows.items():
        print(f"{name:44s} {r['true_return']:7.0f} {r['torso_height_mean_m']:8.2f} {r['torso_height_min_m']:6.2f} "
              f"{r['torso_upright_mean']:+8.2f} {r['x_velocity_mean_m_s']:+8.2f} {r['x_velocity_last_half_m_s']:+9.2f} "
              f"{r['leg_joint_speed_rms_rad_s']:11.2f}")
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump({"seed": args.seed, "rows": rows, "device": jax.devices()[0].device_kind}, f, indent=1)


if __name__ == "__main__":
    main()
