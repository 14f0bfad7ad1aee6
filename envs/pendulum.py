"""Pendulum swing-up (dm_control `pendulum.swingup`): obs = (pole zz, pole xz, angular velocity)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mujoco import mjx

from envs import base

_COSINE_BOUND = float(jnp.cos(jnp.deg2rad(8.0)))


class PendulumSwingup(base.Task):
    """`start="random"`: dm_control's uniform initial angle (training); `start="down"`: hanging
    at rest, so an episode is a whole swing-up (the demonstration GWIL imitates: a random start
    near upright would show the agent a trajectory that never leaves its final pose)."""

    episode_length = 1000  # 20 s at dt 0.02

    def __init__(self, settings: base.MJXSettings = base.AS_SHIPPED, start: str = "random"):
        if start not in ("random", "down"):
            raise ValueError(f"start must be 'random' or 'down', not {start!r}")
        super().__init__(base.load_dm_control("pendulum", settings), n_frames=1)
        self._pole = self.mj_model.body("pole").id
        self._start = start

    def initial_state(self, rng):
        if self._start == "down":
            return jnp.full((1,), jnp.pi), jnp.zeros(1)
        qpos = jax.random.uniform(rng, (1,), minval=-jnp.pi, maxval=jnp.pi)
        return qpos, jnp.zeros(1)

    def refresh(self, data):
        return mjx.kinematics(self.sys, data)  # obs and reward read xmat/qpos/qvel only

    def observation(self, data):
        xmat = data.xmat[self._pole]
        return jnp.stack([xmat[2, 2], xmat[0, 2], data.qvel[0]])

    render_camera = "fixed"

    def qpos_from_obs(self, obs):
        return np.arctan2(obs[:, 1], obs[:, 0])[:, None]  # pole zz = cos θ, xz = sin θ

    def reward_terms(self, data, action, info):
        upright = base.tolerance(data.xmat[self._pole, 2, 2], (_COSINE_BOUND, 1.0))
        return upright, {"upright": upright}
