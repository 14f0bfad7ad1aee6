"""Planar walker (dm_control `walker.walk`, `walker.run`).

obs = (body orientations xx, xz for the 7 bodies (14), torso height (1), qvel (9)).
Control timestep 0.025 s = 10 physics steps of 0.0025 s; 1000 steps per episode.
"""

from __future__ import annotations

import jax.numpy as jnp

from envs import base

_STAND_HEIGHT = 1.2


class Walker(base.Task):
    episode_length = 1000  # 25 s at the 0.025 s control timestep

    def __init__(self, move_speed: float, settings: base.MJXSettings = base.FAST):
        super().__init__(base.load_dm_control("walker", settings), n_frames=10)
        self.move_speed = move_speed
        self._torso = self.mj_model.body("torso").id
        self._speed_sensor = self.mj_model.sensor("torso_subtreelinvel").adr[0]

    def initial_state(self, rng):
        qpos = base.randomize_joints(rng, self.mj_model, unlimited_hinges=True)
        return qpos, jnp.zeros(self.sys.nv)

    def observation(self, data):
        orientations = data.xmat[1:][:, [0, 0], [0, 2]].reshape(-1)
        return jnp.concatenate([orientations, data.xpos[self._torso, 2:3], data.qvel])

    render_camera = "side"
    x_velocity_dim = 16  # qvel is (rootz, rootx, rooty, the legs' six)

    def horizontal_velocity(self, data):
        return data.sensordata[self._speed_sensor]

    def reward_terms(self, data, action, info):
        standing = base.tolerance(data.xpos[self._torso, 2], (_STAND_HEIGHT, jnp.inf), margin=_STAND_HEIGHT / 2)
        upright = (1.0 + data.xmat[self._torso, 2, 2]) / 2.0
        stand = (3.0 * standing + upright) / 4.0
        speed = self.horizontal_velocity(data)
        move = base.tolerance(speed, (self.move_speed, jnp.inf), margin=self.move_speed / 2,
                              value_at_margin=0.5, sigmoid="linear")
        reward = stand * (5.0 * move + 1.0) / 6.0
        return reward, {"stand": stand, "move": move, "speed": speed}
