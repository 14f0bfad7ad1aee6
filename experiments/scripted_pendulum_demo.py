"""Record a pendulum_swingup demonstration from a scripted controller (a stand-in expert).

Until a SAC expert is trained on a GPU (`python -m gwil_jax.train_expert --env pendulum_swingup`,
which overwrites the file), this writes experiments/demos/pendulum_swingup.npz from a classic
controller in our MJX task: energy-shaping swing-up (push along the velocity while the energy
is below the upright energy), then PD balance once the pole is within ~18° of upright.
The best of `--seeds` initial states (by true return) is kept; metadata says all of this.

    python experiments/scripted_pendulum_demo.py
"""

from __future__ import annotations

import argparse
from importlib import metadata

import jax
import jax.numpy as jnp
import numpy as np

import envs
from gwil_jax import demos

MASS, LENGTH, GRAVITY = 1.0, 0.5, 9.81  # the dm_control pendulum: 1 kg point mass at 0.5 m


def control(obs, pump_gain=10.0, kp=10.0, kd=1.0, balance_cos=0.95):
    cos, sin, omega = obs
    energy = 0.5 * MASS * LENGTH**2 * omega**2 + MASS * GRAVITY * LENGTH * (cos - 1.0)  # 0 when upright at rest
    if cos > balance_cos:
        return float(np.clip(-kp * np.arctan2(sin, cos) - kd * omega, -1.0, 1.0))
    return float(np.clip(-pump_gain * energy * np.sign(omega + 1e-6), -1.0, 1.0))


def record(env, step, seed):
    state = env.reset(jax.random.PRNGKey(seed))
    obs, actions, rewards = [], [], []
    for _ in range(env.episode_length):
        a = np.array([control(np.asarray(state.obs))], np.float32)
        obs.append(np.asarray(state.obs)), actions.append(a)
        state = step(state, jnp.asarray(a))
        rewards.append(float(state.reward))
    return np.stack(obs), np.stack(actions), np.asarray(rewards, np.float32)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--out", default="experiments/demos/pendulum_swingup.npz")
    args = p.parse_args(argv)
    env = envs.make("pendulum_swingup")
    step = jax.jit(env.step)
    episodes = [record(env, step, s) for s in range(args.seeds)]
    returns = [float(ep[2].sum()) for ep in episodes]
    best = int(np.argmax(returns))
    meta = {"env": "pendulum_swingup", "expert": "scripted: energy-shaping swing-up + PD balance "
            "(experiments/scripted_pendulum_demo.py), not SAC", "return": returns[best], "seed": best,
            "returns_of_all_seeds": returns, "device": jax.devices()[0].device_kind,
            "versions": {p: metadata.version(p) for p in ("jax", "mujoco", "mujoco-mjx", "brax")}}
    demos.save(args.out, demos.Demo(*episodes[best], meta))
    print(f"returns per seed {returns}; kept seed {best} ({returns[best]:.0f}) -> {args.out}")


if __name__ == "__main__":
    main()
