"""Half-cheetah run (dm_control `cheetah.run`): obs = (qpos[1:] (8), qvel (9))."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs import base

_RUN_SPEED = 10.0
_SETTLE_STEPS = 200


class CheetahRun(base.Task):
    episode_length = 1000  # 10 s at dt 0.01

    def __init__(self, settings: base.MJXSettings = base.FAST):
        super().__init__(base.load_dm_control("cheetah", settings), n_frames=1)
        self._speed_sensor = self.mj_model.sensor("torso_subtreelinvel").adr[0]

    def initial_state(self, rng):
        qpos = base.randomize_joints(rng, self.mj_model, unlimited_hinges=False)
        return qpos, jnp.zeros(self.sys.nv)

    def settle(self, data):
        # dm_control lets the randomised cheetah fall for 200 steps, then sets time to 0.
        zeros = jnp.zeros(self.sys.nu)
        data = jax.lax.fori_loop(0, _SETTLE_STEPS, lambda _, d: self._pipeline.step(self.sys, d, zeros), data)
        return data.replace(time=jnp.zeros_like(data.time))

    def observation(self, data):
        return jnp.concatenate([data.qpos[1:], data.qvel])

    render_camera = "side"
    x_velocity_dim = 8  # qvel's first entry, the root's x

    def qpos_from_obs(self, obs):
        # The root's x is not observed: integrate its velocity (the side camera tracks the body).
        x = np.asarray(self.travelled(obs), np.float64)
        return np.concatenate([x[:, None], obs[:, :8]], axis=1)

    def speed(self, data):
        return data.sensordata[self._speed_sensor]

    def reward_terms(self, data, action, info):
        speed = self.speed(data)
        run = base.tolerance(speed, (_RUN_SPEED, jnp.inf), margin=_RUN_SPEED, value_at_margin=0.0, sigmoid="linear")
        return run, {"run": run, "speed": speed}
