"""Shared pieces of the MJX tasks: model loading, MJX settings, DMC's `tolerance`, the task base.

Every task follows the Brax environment API (`reset(rng) -> State`, `step(state, action)`),
so brax's wrappers and trainers run on it unchanged. DMC models are read from the installed
`dm-control` package's own XML files and edited for MJX at load time with `mujoco.MjSpec`.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import os
import warnings
from typing import Callable, Dict, Optional, Tuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import PipelineEnv, State
from brax.io import mjcf
from mujoco import mjx


@dataclasses.dataclass(frozen=True)
class MJXSettings:
    """MJX model settings that trade fidelity to MuJoCo for speed (the parity tests measure it).

    Attributes:
      solver_iterations: constraint-solver iterations (None: as shipped, 100).
      ls_iterations: line-search iterations (None: as shipped, 50).
      floor_contacts_only: keep only contacts between the floor and the bodies (drops
        body-body self-collisions, which the planar DMC walkers rarely produce).
    """

    solver_iterations: Optional[int] = None
    ls_iterations: Optional[int] = None
    floor_contacts_only: bool = False


AS_SHIPPED = MJXSettings()
FAST = MJXSettings(solver_iterations=4, ls_iterations=8, floor_contacts_only=True)
# Few solver iterations, every contact kept: enough for a model with one or two active
# constraints (the cartpole's rail limit converges within them).
FEW_ITERATIONS = MJXSettings(solver_iterations=4, ls_iterations=8)


def dm_control_suite_dir() -> str:
    """The folder of the installed dm_control suite's model files (dm_control is not imported)."""
    spec = importlib.util.find_spec("dm_control")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError("dm-control is not installed; `pip install dm-control` provides the DMC models")
    return os.path.join(list(spec.submodule_search_locations)[0], "suite")


def load_model(
    spec: mujoco.MjSpec,
    settings: MJXSettings = AS_SHIPPED,
    edit: Optional[Callable[[mujoco.MjSpec], None]] = None,
) -> mujoco.MjModel:
    """Compile `spec` for MJX: energy flag off (MJX rejects it), then `settings` and `edit`."""
    spec.option.enableflags &= ~int(mujoco.mjtEnableBit.mjENBL_ENERGY)
    if settings.solver_iterations is not None:
        spec.option.iterations = settings.solver_iterations
    if settings.ls_iterations is not None:
        spec.option.ls_iterations = settings.ls_iterations
    if edit is not None:
        edit(spec)
    with warnings.catch_warnings():
        # dm_control's cheetah.xml sets `settotalmass`, which MuJoCo 4 deprecates; the model is
        # dm_control's own, so the warning is not actionable here.
        warnings.filterwarnings("ignore", message="compiler attribute 'settotalmass' is deprecated")
        model = spec.compile()
    if settings.floor_contacts_only:
        # The floor (world body geoms) collides with everything, bodies never with each other.
        world = model.geom_bodyid == 0
        model.geom_contype[:] = world.astype(int)
        model.geom_conaffinity[:] = (~world).astype(int)
    return model


def load_dm_control(name: str, settings: MJXSettings = AS_SHIPPED) -> mujoco.MjModel:
    """One of dm_control's suite models (e.g. "cartpole"), compiled for MJX."""
    path = os.path.join(dm_control_suite_dir(), f"{name}.xml")
    return load_model(mujoco.MjSpec.from_file(path), settings)


def _sigmoid(x, value_at_1, kind):
    if kind == "gaussian":
        scale = jnp.sqrt(-2.0 * jnp.log(value_at_1))
        return jnp.exp(-0.5 * (x * scale) ** 2)
    if kind == "linear":
        scaled = x * (1.0 - value_at_1)
        return jnp.where(jnp.abs(scaled) < 1.0, 1.0 - scaled, 0.0)
    if kind == "quadratic":
        scaled = x * jnp.sqrt(1.0 - value_at_1)
        return jnp.where(jnp.abs(scaled) < 1.0, 1.0 - scaled**2, 0.0)
    raise ValueError(f"unknown sigmoid {kind!r}")


def tolerance(x, bounds=(0.0, 0.0), margin=0.0, sigmoid="gaussian", value_at_margin=0.1):
    """dm_control.utils.rewards.tolerance in jax: 1 inside `bounds`, a sigmoid decay outside."""
    lower, upper = bounds
    in_bounds = (lower <= x) & (x <= upper)
    if margin == 0:
        return jnp.where(in_bounds, 1.0, 0.0)
    d = jnp.where(x < lower, lower - x, x - upper) / margin
    return jnp.where(in_bounds, 1.0, _sigmoid(d, value_at_margin, sigmoid))


def randomize_joints(rng: jax.Array, model: mujoco.MjModel, unlimited_hinges: bool) -> jax.Array:
    """qpos with limited hinges/slides uniform in their range (and, if asked, unlimited hinges
    uniform in [-π, π)), the rest at qpos0 — dm_control's `randomize_limited_and_rotational_joints`
    for models whose joints are all hinges and slides."""
    qpos = jnp.asarray(model.qpos0, jnp.float32)
    keys = jax.random.split(rng, model.njnt)
    for j in range(model.njnt):
        adr, kind = model.jnt_qposadr[j], int(model.jnt_type[j])
        hinge, slide = int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)
        if kind not in (hinge, slide):
            raise NotImplementedError("only hinge and slide joints are randomised")
        if model.jnt_limited[j]:
            lo, hi = model.jnt_range[j]
            qpos = qpos.at[adr].set(jax.random.uniform(keys[j], (), minval=lo, maxval=hi))
        elif unlimited_hinges and kind == hinge:
            qpos = qpos.at[adr].set(jax.random.uniform(keys[j], (), minval=-jnp.pi, maxval=jnp.pi))
    return qpos


class Task(PipelineEnv):
    """A task on brax's MJX pipeline.

    Subclasses define `initial_state`, `observation` and `reward_terms`; `reward` combines the
    terms into the task's true reward. `done` is 0 unless the task can end early (the maze).
    `episode_length` is the DMC time limit in env steps; brax's `EpisodeWrapper` enforces it.
    """

    episode_length: int = 1000

    def __init__(self, model: mujoco.MjModel, n_frames: int = 1):
        self.mj_model = model
        with warnings.catch_warnings():
            # brax warns on every load that its own pipelines are unmaintained; we use MJX's.
            warnings.filterwarnings("ignore", message="Brax System", category=UserWarning)
            system = mjcf.load_model(model)
        super().__init__(system, backend="mjx", n_frames=n_frames)

    # -- what a task family defines -------------------------------------------------------
    def initial_state(self, rng: jax.Array) -> Tuple[jax.Array, jax.Array]:
        """(qpos, qvel) of a new episode."""
        raise NotImplementedError

    def settle(self, data):
        """Physics steps taken after the initial state (cheetah lets itself fall)."""
        return data

    def refresh(self, data):
        """Bring position- and velocity-derived fields up to date after a step.

        `mjx.step` computes xpos, xmat and sensors *before* integrating, so after a step they
        describe the previous state; dm_control re-runs the kinematics after every step and
        its observations and rewards read the new state. Tasks that only read kinematics
        override this with the cheaper `mjx.kinematics`.
        """
        return mjx.forward(self.sys, data)

    def observation(self, data) -> jax.Array:
        raise NotImplementedError

    def reward_terms(self, data, action: jax.Array, info: Dict) -> Tuple[jax.Array, Dict[str, jax.Array]]:
        """(true reward, {term name: value})."""
        raise NotImplementedError

    def done(self, data) -> jax.Array:
        return jnp.zeros(())

    # -- the Brax API ----------------------------------------------------------------------
    def reset(self, rng: jax.Array) -> State:
        qpos, qvel = self.initial_state(rng)
        return self.state_at(self.settle(self.pipeline_init(qpos, qvel)))

    def state_at(self, data) -> State:
        """An episode's first State at physics `data`: zero reward, not done, and the pytree
        layout (metrics, info) that `step` returns, so that a jitted step compiles once."""
        info = self.initial_info()
        _, terms = self.reward_terms(data, jnp.zeros(self.sys.nu), info)
        metrics = {f"reward/{k}": jnp.zeros(()) for k in terms}
        return State(data, self.observation(data), jnp.zeros(()), jnp.zeros(()), metrics, info)

    def step(self, state: State, action: jax.Array) -> State:
        data = self.refresh(self.pipeline_step(state.pipeline_state, action))
        info = {**state.info, **self.next_info(data, state.info)}
        reward, terms = self.reward_terms(data, action, info)
        # Keep keys that wrappers added (brax's EvalWrapper adds "reward"), as brax's own envs do.
        metrics = {**state.metrics, **{f"reward/{k}": v for k, v in terms.items()}}
        return state.replace(
            pipeline_state=data,
            obs=self.observation(data),
            reward=reward,
            done=self.done(data),
            metrics=metrics,
            info=info,
        )

    def initial_info(self) -> Dict[str, jax.Array]:
        return {}

    def next_info(self, data, info: Dict) -> Dict[str, jax.Array]:
        return {}

    @property
    def observation_size(self) -> int:
        # brax's version runs an eager reset (cheetah's takes 200 physics steps): trace it instead.
        return jax.eval_shape(self.reset, jax.random.PRNGKey(0)).obs.shape[-1]

    # -- rendering --------------------------------------------------------------------------
    render_camera: str = ""  # the model's camera for videos ("": MuJoCo's free camera)

    def qpos_from_obs(self, obs: np.ndarray) -> Optional[np.ndarray]:
        """(T, nq) joint positions behind a trajectory of observations (T, d_obs), so that a
        demonstration can be rendered; None where the observations do not determine them."""
        return None

    # -- what GWIL compares ----------------------------------------------------------------
    def features(self, obs: jax.Array, action: jax.Array, state_only: bool = False) -> jax.Array:
        """The vectors whose distances GW compares: (..., obs + action) or (..., obs)."""
        return obs if state_only else jnp.concatenate([obs, action], axis=-1)

    # The observation dimension holding the root's horizontal velocity (m/s), for a task whose
    # body goes somewhere (the runners); None where there is none.
    x_velocity_dim: Optional[int] = None

    def travelled(self, obs: jax.Array) -> jax.Array:
        """(..., T) metres travelled along x by each step of observations (..., T, d_obs) since the
        first: x_t - x_0 = Σ_{s=1..t} v_s dt, v the root's horizontal velocity, which the
        observations hold though (as dm_control's) not the position. Exact under MuJoCo's
        semi-implicit Euler with one physics step per env step (the cheetah); with the walker's 10
        it is off by 3 cm over 200 random steps."""
        if self.x_velocity_dim is None:
            raise ValueError(f"{type(self).__name__} observes no horizontal velocity to integrate")
        dt = float(self.mj_model.opt.timestep) * self._n_frames  # brax's `dt` is an array, traced under jit
        step = jnp.asarray(obs)[..., 1:, self.x_velocity_dim] * dt
        return jnp.concatenate([jnp.zeros_like(step[..., :1]), jnp.cumsum(step, axis=-1)], axis=-1)
