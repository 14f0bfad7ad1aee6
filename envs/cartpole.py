"""Cart-pole swing-up (dm_control `cartpole.swingup`) and its sparse variant.

obs = (cart position, pole zz, pole xz, cart velocity, pole angular velocity).
`cartpole_swingup_sparse` is the paper's (appendix B): reward 1 only once the pole has been
within dm_control's sparse bounds for 10 consecutive steps.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mujoco import mjx

from envs import base

_CART_RANGE = (-0.25, 0.25)
_ANGLE_COSINE_RANGE = (0.995, 1.0)
_SPARSE_STREAK = 10


class CartpoleSwingup(base.Task):
    episode_length = 1000  # 10 s at dt 0.01

    # The rail limit is the only constraint; 4 solver / 8 line-search iterations give the same
    # trajectories bit for bit as the shipped 100 / 50 at the limit and step 1.9-3.7× faster
    # (2-core CPU, batch 8-320).
    def __init__(self, sparse: bool = False, settings: base.MJXSettings = base.FEW_ITERATIONS):
        super().__init__(base.load_dm_control("cartpole", settings), n_frames=1)
        self.sparse = sparse
        self._pole = self.mj_model.body("pole_1").id

    def initial_state(self, rng):
        k1, k2 = jax.random.split(rng)
        qpos = jnp.array([0.0, jnp.pi]) + 0.01 * jax.random.normal(k1, (2,))
        return qpos, 0.01 * jax.random.normal(k2, (2,))

    render_camera = "fixed"

    def qpos_from_obs(self, obs):
        return np.stack([obs[:, 0], np.arctan2(obs[:, 2], obs[:, 1])], axis=1)

    def refresh(self, data):
        return mjx.kinematics(self.sys, data)  # obs and reward read xmat/qpos/qvel only

    def observation(self, data):
        xmat = data.xmat[self._pole]
        return jnp.stack([data.qpos[0], xmat[2, 2], xmat[0, 2], data.qvel[0], data.qvel[1]])

    def _in_bounds(self, data):
        cart = base.tolerance(data.qpos[0], _CART_RANGE)
        angle = base.tolerance(data.xmat[self._pole, 2, 2], _ANGLE_COSINE_RANGE)
        return cart * angle

    def initial_info(self):
        return {"upright_streak": jnp.zeros((), jnp.int32)}

    def next_info(self, data, info):
        # At every reset the pole hangs down, so the streak restarts by itself after an
        # auto-reset too (brax's AutoResetWrapper does not reset `info`).
        up = self._in_bounds(data) > 0
        return {"upright_streak": jnp.where(up, info["upright_streak"] + 1, 0)}

    def reward_terms(self, data, action, info):
        upright = (data.xmat[self._pole, 2, 2] + 1.0) / 2.0
        centered = (1.0 + base.tolerance(data.qpos[0], margin=2.0)) / 2.0
        small_control = (4.0 + base.tolerance(action[0], margin=1.0, value_at_margin=0.0, sigmoid="quadratic")) / 5.0
        small_velocity = (1.0 + base.tolerance(data.qvel[1], margin=5.0)) / 2.0
        smooth = upright * small_control * small_velocity * centered
        terms = {"upright": upright, "centered": centered, "small_control": small_control,
                 "small_velocity": small_velocity, "smooth": smooth}
        if not self.sparse:
            return smooth, terms
        sparse = (info["upright_streak"] >= _SPARSE_STREAK).astype(jnp.float32)
        return sparse, {**terms, "sparse": sparse}
