"""Point-mass U-maze (after the PointMass maze of Hejna et al. 2020) and its reflection.

A point mass (slide joints x, y; one motor each) moves in a U-shaped corridor: it starts in
the top-left arm, the goal is at the end of the top-right arm, and a wall hangs from the top
between them. `point_mass_maze_reflected` mirrors everything through the horizontal axis
(y → -y): start, goal, walls, and so also observations and actions (the Theorem 1 case).

obs = (velocity (2), position (2), goal position (2)); action in [-1, 1]²; dt 0.02 s.
The episode ends when the goal is reached, otherwise after 1000 steps.
Rewards: `sparse` = 1 on the step the goal is reached; `dense` = corridor progress - 1 ∈ [-1, 0]
(for training experts: every step costs, arriving ends the cost).
"""

from __future__ import annotations

from typing import Callable, Optional

import jax.numpy as jnp
import mujoco
import numpy as np

from envs import base

HALF = 0.4  # the arena is [-HALF, HALF]²
WALL = 0.02  # half-thickness of the walls
DIVIDER = ((0.0, 0.1), (0.06, 0.3))  # centre, half-size of the wall between the two arms
START = (-0.22, 0.25)
GOAL = (0.22, 0.25)
GOAL_RADIUS = 0.05
# The corridor's centre line, from start to goal: its arc length measures progress.
WAYPOINTS = np.array([START, (-0.22, -0.27), (0.22, -0.27), GOAL], np.float32)


def _walls():
    """(centre, half-size) of each wall box before any reflection."""
    outer = [((0.0, HALF), (HALF, WALL)), ((0.0, -HALF), (HALF, WALL)),
             ((HALF, 0.0), (WALL, HALF)), ((-HALF, 0.0), (WALL, HALF))]
    return outer + [DIVIDER]


def _xml(sign: float) -> str:
    walls = "\n".join(
        f'<geom name="wall{i}" type="box" pos="{cx} {sign * cy} 0.02" size="{sx} {sy} 0.02" rgba=".6 .6 .7 1"/>'
        for i, ((cx, cy), (sx, sy)) in enumerate(_walls())
    )
    gx, gy = GOAL
    return f"""
<mujoco model="point_mass_maze">
  <option timestep="0.02"/>
  <worldbody>
    <light pos="0 0 2"/>
    <geom name="floor" type="plane" size="{HALF} {HALF} 0.1" rgba=".9 .9 .9 1" contype="0" conaffinity="0"/>
    <geom name="goal" type="cylinder" pos="{gx} {sign * gy} 0.001" size="{GOAL_RADIUS} 0.001" rgba="1 0 0 .5"
          contype="0" conaffinity="0"/>
    {walls}
    <body name="pointmass" pos="0 0 0.02">
      <joint name="root_x" type="slide" axis="1 0 0" damping="1"/>
      <joint name="root_y" type="slide" axis="0 1 0" damping="1"/>
      <geom name="pointmass" type="sphere" size="0.02" mass="0.3" rgba=".2 .8 .2 1" contype="1" conaffinity="1"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="x" joint="root_x" gear="0.3" ctrlrange="-1 1" ctrllimited="true"/>
    <motor name="y" joint="root_y" gear="0.3" ctrlrange="-1 1" ctrllimited="true"/>
  </actuator>
</mujoco>"""


def corridor_progress(position: jnp.ndarray, waypoints: jnp.ndarray) -> jnp.ndarray:
    """Arc length (fraction of the whole) of the closest point on the centre line."""
    a, b = waypoints[:-1], waypoints[1:]
    seg = b - a
    length = jnp.linalg.norm(seg, axis=1)
    t = jnp.clip(jnp.sum((position - a) * seg, axis=1) / length**2, 0.0, 1.0)
    closest = a + t[:, None] * seg
    k = jnp.argmin(jnp.linalg.norm(position - closest, axis=1))
    before = jnp.concatenate([jnp.zeros(1), jnp.cumsum(length)])[k]
    return (before + t[k] * length[k]) / jnp.sum(length)


class PointMassMaze(base.Task):
    episode_length = 1000

    # A sphere against boxes: 4 / 8 solver iterations follow MuJoCo's own step through the wall
    # contacts (tests/test_envs.py), as MuJoCo's default 100 / 50 do, and the step is 2× faster
    # (benchmarks/README.md).
    # `edit` changes the model before it compiles (`base.load_model`), e.g. frictionless contacts
    # (experiments/maze_stalls.py).
    def __init__(self, reflected: bool = False, reward: str = "sparse",
                 settings: base.MJXSettings = base.FEW_ITERATIONS,
                 edit: Optional[Callable[[mujoco.MjSpec], None]] = None):
        if reward not in ("sparse", "dense"):
            raise ValueError(f"reward must be 'sparse' or 'dense', not {reward!r}")
        self.reflected, self.reward_kind = reflected, reward
        self.sign = -1.0 if reflected else 1.0
        # The reflection of states and actions, an isometry: diag(1, sign) on each (x, y) pair.
        self.reflection = jnp.array([1.0, self.sign], jnp.float32)
        model = base.load_model(mujoco.MjSpec.from_string(_xml(self.sign)), settings, edit)
        super().__init__(model, n_frames=1)
        self.start = jnp.array(START, jnp.float32) * self.reflection
        self.goal = jnp.array(GOAL, jnp.float32) * self.reflection
        self.waypoints = jnp.asarray(WAYPOINTS) * self.reflection

    def initial_state(self, rng):
        # A fixed start, as the paper's maze: one expert trajectory defines the task.
        return self.start, jnp.zeros(2)

    def refresh(self, data):
        return data  # obs and reward read qpos and qvel only, which the step leaves current

    def observation(self, data):
        return jnp.concatenate([data.qvel[:2], data.qpos[:2], self.goal])

    def qpos_from_obs(self, obs):
        return np.asarray(obs[:, 2:4])

    def reached(self, data):
        return jnp.linalg.norm(data.qpos[:2] - self.goal) < GOAL_RADIUS

    def done(self, data):
        return self.reached(data).astype(jnp.float32)

    def reward_terms(self, data, action, info):
        sparse = self.reached(data).astype(jnp.float32)
        progress = corridor_progress(data.qpos[:2], self.waypoints)
        dense = progress - 1.0
        terms = {"sparse": sparse, "dense": dense, "progress": progress}
        return (sparse if self.reward_kind == "sparse" else dense), terms
