"""What would exact imitation of the pendulum demo earn on cartpole_swingup, and can a cartpole do it?

GW² is 0 for a cartpole whose pole traces the pendulum demo's path step for step, so that is
what GWIL rewards most. This script puts the demo's pole on the cartpole step for step (hinge
angle from the demo's zz and xz, angular velocity from the demo's), holds the cart still at the
centre, applies no force, and sums cartpole_swingup's own reward (`envs/cartpole.py`). The
result is an upper bound on the true return of any such imitation, because a real cartpole must
move the cart and push on it to move its pole, and that lowers the reward's `centered` and
`small_control` terms.

The pendulum's control step is 0.02 s and the cartpole's 0.01 s. So step for step, the pole turns
twice as fast in rad/s as the demo's (the default `--velocity-factor`, the ratio of the two
steps). A factor of 1 keeps the demo's rad/s.

The table also shows the demo mirrored in zz (zz → −zz), which is the other copy at GW² 0
(experiments/README.md, "The objective matches the demo upside down"). Reversed in time, the
mirror starts hanging, as the cartpole does, and the uniform-measure agents found paths like it.
Beside them is the cartpole expert's own demo, with its true return.

Can a cartpole follow the demo step for step at all? Where its pole is horizontal, the cart's
force cannot turn it (the force acts on the pole through cos θ), so gravity alone sets the
pole's angular acceleration there. The script compares that with the angular acceleration the
demo's path needs at the steps where its pole is within 6° of horizontal: the demo's own
(finite differences of its angular velocity) times the velocity factor squared. It computes the
cartpole's range with MuJoCo's forward dynamics at full force either way, the cart at rest.

    python experiments/demo_ceiling.py

Writes JSON (default experiments/results/demo_ceiling_pendulum_cartpole.json).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import envs  # noqa: E402
from gwil_jax import cli, demos  # noqa: E402

UPRIGHT_COSINE = 0.95  # "up" for the table's first-step column: within 18° of upright
HORIZONTAL_COSINE = 0.1  # |zz| below it: the pole within 6° of horizontal


def pole_returns(task, angle: np.ndarray, angular_velocity: np.ndarray) -> dict:
    """The sums over steps of cartpole_swingup's reward terms, for a pole at `angle` (T,) rad
    (0: upright) turning at `angular_velocity` (T,) rad/s, with the cart at rest at the centre
    and zero force."""
    def terms(theta, omega):
        data = task.pipeline_init(jnp.stack([0.0, theta]), jnp.stack([0.0, omega]))
        return task.reward_terms(data, jnp.zeros(task.sys.nu), task.initial_info())[1]

    sums = jax.jit(jax.vmap(terms))(jnp.asarray(angle, jnp.float32), jnp.asarray(angular_velocity, jnp.float32))
    return {k: float(v.sum()) for k, v in sums.items()}


def pole_acceleration_range(task, angle: np.ndarray, angular_velocity: np.ndarray) -> np.ndarray:
    """(T, 2) the lowest and highest angular acceleration, rad/s², that the cartpole's force can
    give its pole at `angle` (T,) rad turning at `angular_velocity` (T,) rad/s, cart at rest at
    the centre: MuJoCo's forward dynamics at full force each way."""
    model, data = task.mj_model, mujoco.MjData(task.mj_model)
    out = np.empty((len(angle), 2))
    for t, (theta, omega) in enumerate(zip(angle, angular_velocity)):
        for k, force in enumerate((-1.0, 1.0)):
            data.qpos[:], data.qvel[:], data.ctrl[:] = (0.0, theta), (0.0, omega), force
            mujoco.mj_forward(model, data)
            out[t, k] = data.qacc[1]
    return np.sort(out, axis=1)


def first_up(zz: np.ndarray) -> int:
    """The first step with the pole within the table's upright bound; −1 if none."""
    up = np.flatnonzero(zz > UPRIGHT_COSINE)
    return int(up[0]) if up.size else -1


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--velocity-factor", type=cli.positive_float,
                   help="the cartpole pole's rad/s per the demo's (default: the pendulum's control step over "
                        "the cartpole's, 2: step for step)")
    p.add_argument("--out", type=cli.output_file,
                   default=os.path.join("experiments", "results", "demo_ceiling_pendulum_cartpole.json"))
    args = p.parse_args(argv)
    demo = demos.load(demos.shipped("pendulum_swingup"))
    expert = demos.load(demos.shipped("cartpole_swingup"))
    task, pendulum = envs.make("cartpole_swingup"), envs.make("pendulum_swingup")
    demo_dt = float(pendulum.dt)  # s per demo step
    factor = args.velocity_factor or demo_dt / float(task.dt)
    zz, omega = demo.obs[:, 0], demo.obs[:, 2] * factor
    angle = pendulum.qpos_from_obs(demo.obs)[:, 0]  # the hinge angle, as the cartpole's (0: upright)
    mirrored = pendulum.qpos_from_obs(demo.obs * np.array([-1.0, 1.0, 1.0]))[:, 0]
    table = {
        "pendulum demo, step for step": {**pole_returns(task, angle, omega), "first_up": first_up(zz)},
        "pendulum demo mirrored in zz": {**pole_returns(task, mirrored, omega), "first_up": first_up(-zz)},
        # Cartpole obs: (x, zz, xz, x_dot, theta_dot); its demo's reward is the true one, cart and force included.
        "cartpole expert's demo": {"smooth": float(expert.reward.sum()), "first_up": first_up(expert.obs[:, 1])},
    }
    # The demo's angular acceleration from step t to t + 1 at `factor` times its pace: a step lasts
    # demo_dt / factor and turns the pole `factor` times faster.
    horizontal = np.flatnonzero(np.abs(zz[:-1]) < HORIZONTAL_COSINE)
    needed = factor**2 * np.diff(demo.obs[:, 2])[horizontal] / demo_dt
    reachable = pole_acceleration_range(task, angle[horizontal], omega[horizontal])
    outside = (needed < reachable[:, 0]) | (needed > reachable[:, 1])
    print(f"cartpole_swingup return over {len(zz)} steps: the demo's pole on a still, centred cart, with no force "
          f"(pole rad/s × {factor:g})")
    print(f"{'':32s} {'return':>7s} {'Σ upright':>10s} {'first up':>9s}")
    for name, row in table.items():
        print(f"{name:32s} {row['smooth']:7.1f} {row.get('upright', float('nan')):10.1f} {row['first_up']:9d}")
    print(f"where the demo's pole is within 6° of horizontal ({len(horizontal)} steps), its path needs an angular "
          f"acceleration of {np.abs(needed).min():.1f}-{np.abs(needed).max():.1f} rad/s² and the cartpole's force "
          f"gives its pole {np.abs(reachable).min():.1f}-{np.abs(reachable).max():.1f} (in magnitude): out of reach at "
          f"{int(outside.sum())} of {len(horizontal)} steps")
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    text = json.dumps({
        "velocity_factor": factor, "upright_cosine": UPRIGHT_COSINE, "episode_steps": len(zz), "table": table,
        "horizontal": {"cosine_below": HORIZONTAL_COSINE, "steps": horizontal.tolist(),
                       "needed_rad_s2": needed.tolist(), "reachable_rad_s2": reachable.tolist(),
                       "out_of_reach": int(outside.sum())},
    }, indent=1)
    with open(args.out, "w") as f:
        f.write(text)


if __name__ == "__main__":
    main()
