"""GWIL: SAC on Gromov-Wasserstein pseudo-rewards against one expert demonstration.

One jitted iteration (`make_gwil(cfg, demo).iteration`):
  1. roll out `num_envs` fresh agent episodes in parallel (`lax.scan` over a vmapped MJX step);
  2. build each episode's features (state-action, or state only; all observation dimensions or
     the chosen ones), every `subsample`-th step;
  3. solve GW against the expert for all episodes at once (`vmap(gw.solve)`), masked where an
     episode ended early;
  4. turn couplings into per-step pseudo-rewards (each subsampled step's reward is given to the
     `subsample` steps it stands for), scale, add `external_reward_weight` × task reward (and
     `make_gwil`'s `extra_reward`, if given);
  5. insert the transitions into the device replay buffer and take the SAC updates.
The task's true reward is only logged (and used if `external_reward_weight` > 0).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Dict, NamedTuple, Optional, Tuple

import chex
import flax
import jax
import jax.numpy as jnp
import numpy as np

import envs
from gwil_jax import gw, replay, sac
from gwil_jax.demos import Demo
from gwil_jax.replay import Transition
from gwil_jax.train import require_positive, sac_updates


MEASURES = ("uniform", "ramp", "mixed")
# SAC's exploration noise in training episodes → the exponent of its power spectrum 1 / f^β.
EXPLORATION_NOISES = {"white": 0.0, "pink": 1.0}
STEP_REWARDS = ("distortion", "share", "episode")
FEATURE_SCALES = ("none", "demo_std")
AGENT_ONLY_SCOPES = ("gw", "anchor", "rest")
# The fused terms `make_gwil` can add to GW², by the names its metrics log them under.
FUSED_TERMS = ("time_term", "anchor_term", "rest_term", "pose_term")


def trajectory_measure(mask: jax.Array, kind: str) -> jax.Array:
    """(T,) probability weights of a trajectory's steps, zero where `mask` (T,) is False:
    "uniform" over valid steps, "ramp": ∝ 1, 2, …, T (step index + 1), or "mixed": the mean of
    the two (the first steps keep half their uniform mass, the last get 1.5×)."""
    if kind == "mixed":
        return 0.5 * (trajectory_measure(mask, "uniform") + trajectory_measure(mask, "ramp"))
    w = mask.astype(jnp.float32)
    if kind == "ramp":
        w = w * jnp.arange(1, mask.shape[-1] + 1, dtype=jnp.float32)
    return w / jnp.maximum(w.sum(-1, keepdims=True), 1e-30)


def observation_with_time(obs, t, horizon: int) -> jax.Array:
    """obs (..., d) with the elapsed fraction t / horizon appended: (..., d + 1); t an int, or
    steps broadcast against obs's leading axes. What a `GWILConfig.observe_time` agent sees."""
    frac = jnp.broadcast_to(jnp.asarray(t, jnp.float32) / horizon, obs.shape[:-1])
    return jnp.concatenate([jnp.asarray(obs, jnp.float32), frac[..., None]], -1)


@dataclasses.dataclass(frozen=True)
class GWILConfig:
    expert_env: str = "pendulum_swingup"
    agent_env: str = "cartpole_swingup"
    num_envs: int = 64  # agent episodes per iteration
    episode_length: int = 1000
    subsample: int = 4  # GW compares every k-th step of both trajectories
    state_only: bool = False
    # The observation dimensions GW compares on each side (None: all), e.g. the maze's positions
    # (2, 3) without its velocities (0, 1): with them, paths that stop short can match the demo's
    # speeds closer than paths that reach the goal (experiments/README.md, the maze).
    expert_obs_dims: Optional[Tuple[int, ...]] = None
    agent_obs_dims: Optional[Tuple[int, ...]] = None
    # Agent observation dimensions appended to its GW features after any feature scale, in their
    # own units × agent_only_weight, with no counterpart in the demo: a coordinate held still adds
    # nothing to the agent's distances and one that moves distorts them, so GW prices motion along
    # it. For the cartpole's cart x (0) beside its pole (1, 2, 4), which the pendulum lacks: GW on
    # the pole alone cannot see a cart that drifts to the rail's end (experiments/reward_terms.py).
    # (): none (the paper's).
    agent_only_dims: Tuple[int, ...] = ()
    agent_only_weight: float = 1.0
    # Where agent_only_dims enter: "gw", GW's distances (and so the start anchor's, read off them);
    # "anchor", only the start anchor's distance of each step from its episode's first, GW's staying
    # the shared dimensions'. There a cart that stays far out pays for every step it stays, matched
    # to the demo's steps at their own distance from its start, where in GW's distances each move
    # of the cart distorts them, the swing-up's too. Needs start_anchor > 0. For the cart's x at
    # weight 2-5 it ranks the cartpole expert first, but trained at 2 and 3 SAC kept the poles down
    # (experiments/README.md, "The cart's x in the anchor alone"). "rest", only a fused term that
    # charges each agent step its distance from its episode's first step along them, squared, for
    # its mass matched to the demo's rest (`gw.rest_offset_cost`; in C_a's units): a cart parked
    # out while the pole stands up pays, the swing-up's cart moves do not. For the cart's x at 5 it
    # ranks the cartpole expert first; trained at 2 on one H200 four of five poles got up with their
    # carts 0.28-0.85 m out (median 505 at the end, 610 at best; experiments/README.md, "The cart's
    # x at the demo's rest alone").
    agent_only_scope: str = "gw"
    # The demo's rest under agent_only_scope "rest" and rest_pose: its compared steps within this
    # distance of its last one, in C_e's units (max 1). The pendulum demo's: its last 161 of 250,
    # from step 356.
    rest_tolerance: float = 0.05
    # Weight w of a fused term that charges each agent step, for its mass matched to a step of the
    # demo's rest, its squared distance from that step in the shared features (in the demo's std
    # units, over the demo's largest feature distance): the pose the demo rests in, which GW cannot
    # tell from its mirror images (a hanging pole for an upright one), and which a swing-up that
    # gets up late or falls leaves for part of the demo's rest. Needs feature_scale "demo_std",
    # under which the two sides' features correspond one to one. At 10 (with the cart's x under
    # agent_only_scope "rest" at 2) it ranks the cartpole expert first of every trained policy
    # (experiments/README.md, "The pole's pose at the demo's rest"). 0: off (the paper's).
    rest_pose: float = 0.0
    # The distance travelled along x so far (`envs.Task.travelled`, both tasks must be runners)
    # as one more GW feature of both sides, × one weight w: w = travel_feature × the demo's largest
    # feature distance / the range of its travel, so at 1 the demo's travel spans as much as its
    # other features. The runners observe their velocities, not their x, and one constant added
    # to a feature of every step keeps every distance: without it a steady speed is invisible to
    # GW, and a walker pedalling on its back in place matches the running cheetah better than the
    # walker expert (experiments/travel_feature.py ranks the walker expert first from 3 on, under
    # distance_scale 'expert'). Trained on the CPU preset at 1, 3 and 10, SAC did not climb it: the
    # walker stayed put (experiments/README.md, "Cheetah → walker"). 0: off (the paper's).
    travel_feature: float = 0.0
    solver: str = "cg"
    # The measure a trajectory's steps carry in GW. "uniform": the paper's. "ramp": mass ∝ step
    # index, so that where an episode ends up weighs most; uniform mass cannot tell a trajectory
    # from its time reversal (a swing-up from "rest, then swing": experiments/gw_alignment.py).
    # "mixed": their mean, so that a path which returns to its start still pays for it (the
    # maze's "up the first arm and back" ties the expert under the ramp alone).
    measure: str = "uniform"
    # Distances of each trajectory divided by "own" max (the paper's: GW then cannot tell a
    # trajectory from a shrunk copy of it, e.g. a maze path that stops short), or by the "expert"
    # demo's max for both (the agent's scale counts; for domains whose features share units).
    distance_scale: str = "own"
    # "demo_std": every feature dimension of both sides divided by the demo's std along it, before
    # distances, where the two sides' features correspond one to one (the pendulum's pole and the
    # cartpole's, `agent_obs_dims` 1,2,4). Raw, the pendulum demo's angular velocity (±8 rad/s)
    # spans 8× its cos/sin, so GW sees mostly the speed profile: a pole resting hanging is 0.12 of
    # the demo's largest distance from one resting upright. "none": raw features (the paper's).
    feature_scale: str = "none"
    solver_iters: int = 40
    sinkhorn_iters: int = 50
    # `gw.solve`'s coarsen (solve on every k-th compared step, then refine and polish) and its
    # final epsilon (None: the solver's default); experiments/gw_loop_solver.py measures them.
    gw_coarsen: int = 1
    gw_epsilon: Optional[float] = None
    # Solve every episode's GW from this many of `gw.starting_plans` and keep the lowest: the
    # independent plan, then phase-shifted time alignments. A gait's GW² has a local minimum per
    # phase (the walker expert's to the cheetah demo: 0.0276 from 1 start, 0.0233 from 5); each
    # start costs one more solve.
    gw_starts: int = 1
    # What one agent step is paid. "distortion": the mean squared distortion of its matches (its
    # share of -GW² over its mass; with the uniform measure T_A × the paper's reward), so every
    # step costs on one scale whatever the episode's length, and an episode that ends early (the
    # maze's goal) saves the steps it did not take. "share": its share of -GW² (the paper's
    # reward, Σ_j r_j = -GW²), about GW² / T_A per step: at equal GW², a 1000-step episode that
    # never arrives pays 4× less per step than one that arrives in 250, and under discounting
    # can cost less in all. Episodes of one fixed length train alike under both (up to scale).
    # "episode": every step is paid its episode's whole objective (-GW² plus the fused terms, the
    # mass-weighted mean of its "distortion" rewards), so no step is charged for leaving where the
    # rest of its episode is (a pole raised alone while the others hang).
    step_reward: str = "distortion"
    # How pseudo-rewards are scaled when inserted: divided by the std of every pseudo-reward
    # inserted so far ("buffer": the scale settles, so old and new transitions agree), or of the
    # iteration's own valid steps ("batch"); "none": raw. Not centred by default: they stay ≤ 0, so
    # that ending an episode never loses reward (with a mean subtracted, steps better than average
    # pay > 0 and an agent learns to avoid the maze's goal to go on collecting them).
    normalize: str = "buffer"
    # Subtract the same statistics' mean as well: the z-score of the paper's code. Meant for tasks
    # that never end early (all here but the mazes): see `normalize`.
    center_rewards: bool = False
    external_reward_weight: float = 0.0
    # Append the episode's elapsed fraction t / T to what SAC observes (not to GW's features), and
    # end the return at the horizon. A step's pseudo-reward depends on where in the episode it
    # falls (the expert's path is traversed in time), so without t the same state is paid
    # differently on the way out and on the way back, and SAC's critic averages the two.
    observe_time: bool = False
    # Elapsed time as one more GW feature of both trajectories: step t's features get
    # time_feature × spread × t / episode_length appended, spread being the demo's largest feature
    # distance (each trajectory's own under distance_scale "own"). Plain GW compares point clouds,
    # blind to the order of steps; with time, two visits of one state (the maze's way out and way
    # back) are far apart, and steps replayed out of order cost. An isometric copy at the same pace
    # still scores GW² = 0, and so does its time reversal (t → T - t keeps time's distances; the
    # ramp measure tells that one apart). 0: off (the paper's).
    time_feature: float = 0.0
    # Weight w of a time-alignment term in every GW problem: the solver minimises GW² + w <L, θ>,
    # L_ij the squared difference of expert step i's and agent step j's elapsed fractions of their
    # trajectories (`gw.time_alignment_cost`; fused GW, Vayer et al. 2019; w = 1 weighs the two as
    # POT's fused GW at alpha = 0.5), and each step's pseudo-reward includes its share of the term.
    # Unlike `time_feature` this charges a time reversal (<L, θ> ≈ 1/3 under uniform masses): GW²
    # alone scores a cartpole that rests and then swings up like a swing-up (experiments/README.md,
    # "A time-alignment term"). 0: off (the paper's).
    time_alignment: float = 0.0
    # Weight w of a start anchor in every GW problem: the solver minimises GW² + w <L, θ>, L_ij the
    # squared difference of expert step i's and agent step j's distances from their own
    # trajectory's first step (`gw.start_anchor_cost`, in the units of each distance matrix; w = 4
    # weighs it as POT's fused GW at alpha = 0.2). Both tasks start at rest, so it charges a
    # coupling that matches the demo's upright rest with a hanging pole; the pace stays free.
    # 0: off (the paper's).
    start_anchor: float = 0.0
    # A curriculum over the demo's horizon: GW compares the first share f of the demo's compared
    # steps with the first f of each episode's, f growing linearly from demo_curriculum_start at
    # iteration 0 to 1 at iteration demo_curriculum. The steps after an episode's first f get no
    # pseudo-reward and no critic target (their replay rows are masked), so SAC first learns to
    # follow the start of the demo in a short horizon, then each stage asks for a little more of it
    # in proportionally more steps. For a path that SAC follows part of the way and then stops (the
    # maze). Evaluations always compare whole episodes with the whole demo. 0: off (the paper's).
    demo_curriculum: int = 0
    demo_curriculum_start: float = 0.25
    # The standard normal draws behind SAC's sampled actions in training episodes: independent at
    # every step ("white", SAC's), or correlated in time with a 1 / f power spectrum along each
    # episode ("pink", Eberhard et al. 2023, `sac.powerlaw_noise`), so that an agent pushed one
    # way keeps going that way for a while: it explores further from where its policy leads, as
    # along a maze's next arm from a corner. The policy, its entropy and the losses are SAC's.
    exploration_noise: str = "white"
    updates_per_iteration: int = 256
    warmup_iterations: int = 1  # iterations of uniform-random actions before learning
    replay_capacity: int = 1_000_000
    num_iterations: int = 100
    num_eval_envs: int = 8
    sac: sac.SACConfig = sac.SACConfig()

    def __post_init__(self):
        if self.solver not in ("cg", "entropic"):
            raise ValueError(f"solver must be 'cg' or 'entropic', not {self.solver!r}")
        if self.distance_scale not in ("own", "expert"):
            raise ValueError(f"distance_scale must be 'own' or 'expert', not {self.distance_scale!r}")
        if self.measure not in MEASURES:
            raise ValueError(f"measure must be one of {MEASURES}, not {self.measure!r}")
        if self.step_reward not in STEP_REWARDS:
            raise ValueError(f"step_reward must be one of {STEP_REWARDS}, not {self.step_reward!r}")
        if self.feature_scale not in FEATURE_SCALES:
            raise ValueError(f"feature_scale must be one of {FEATURE_SCALES}, not {self.feature_scale!r}")
        if self.exploration_noise not in EXPLORATION_NOISES:
            raise ValueError(f"exploration_noise must be one of {tuple(EXPLORATION_NOISES)}, not "
                             f"{self.exploration_noise!r}")
        if self.normalize not in ("buffer", "batch", "none"):
            raise ValueError(f"normalize must be 'buffer', 'batch' or 'none', not {self.normalize!r}")
        if self.center_rewards and self.normalize == "none":
            raise ValueError("center_rewards needs normalize 'buffer' or 'batch': their mean is what is subtracted")
        for name in ("expert_obs_dims", "agent_obs_dims"):
            dims = getattr(self, name)
            if dims is not None and (not dims or len(set(dims)) != len(dims) or min(dims) < 0):
                raise ValueError(f"{name} must be distinct observation indices >= 0, got {dims!r}")
        if len(set(self.agent_only_dims)) != len(self.agent_only_dims) or min(self.agent_only_dims, default=0) < 0:
            raise ValueError(f"agent_only_dims must be distinct observation indices >= 0, got {self.agent_only_dims!r}")
        if not (math.isfinite(self.agent_only_weight) and self.agent_only_weight > 0):
            raise ValueError(f"agent_only_weight must be finite and > 0, got {self.agent_only_weight!r}")
        if self.agent_only_scope not in AGENT_ONLY_SCOPES:
            raise ValueError(f"agent_only_scope must be one of {AGENT_ONLY_SCOPES}, not {self.agent_only_scope!r}")
        if self.agent_only_scope == "anchor" and not (self.agent_only_dims and self.start_anchor > 0):
            raise ValueError("agent_only_scope 'anchor' puts agent_only_dims into the start anchor alone: it needs "
                             "agent_only_dims and start_anchor > 0")
        if self.agent_only_scope == "rest" and not self.agent_only_dims:
            raise ValueError("agent_only_scope 'rest' charges agent_only_dims' offsets at the demo's rest: it needs "
                             "agent_only_dims")
        if not 0 < self.rest_tolerance <= 1:
            raise ValueError(f"rest_tolerance must lie in (0, 1] (C_e's units), got {self.rest_tolerance!r}")
        if self.rest_pose > 0 and self.feature_scale != "demo_std":
            raise ValueError("rest_pose compares the two sides' features one by one: it needs feature_scale 'demo_std'")
        require_positive(self, ("num_envs", "episode_length", "subsample", "updates_per_iteration",
                                "num_iterations", "replay_capacity", "num_eval_envs", "gw_coarsen", "gw_starts",
                                "solver_iters", "sinkhorn_iters"))
        compared = -(-self.episode_length // self.subsample)  # steps 0, k, 2k, … of an episode
        if compared < 2:
            raise ValueError(f"episode_length {self.episode_length} with subsample {self.subsample} compares "
                             f"{compared} step of each episode: GW needs at least 2")
        if -(-compared // self.gw_coarsen) < 2:
            raise ValueError(f"gw_coarsen {self.gw_coarsen} leaves one coarse step of the {compared} compared "
                             "in each episode: GW needs at least 2")
        for name in ("time_feature", "time_alignment", "start_anchor", "travel_feature", "rest_pose"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {getattr(self, name)!r}")
        if int(self.demo_curriculum) != self.demo_curriculum or self.demo_curriculum < 0:
            raise ValueError(f"demo_curriculum must be a whole number of iterations >= 0, got {self.demo_curriculum!r}")
        if not 0 < self.demo_curriculum_start <= 1:
            raise ValueError(f"demo_curriculum_start must lie in (0, 1], got {self.demo_curriculum_start!r}")
        if self.demo_curriculum and math.ceil(self.demo_curriculum_start * compared) < 2:
            raise ValueError(f"demo_curriculum_start {self.demo_curriculum_start} compares "
                             f"{math.ceil(self.demo_curriculum_start * compared)} step of each episode at first: "
                             "GW needs at least 2")
        if not math.isfinite(self.external_reward_weight):
            raise ValueError(f"external_reward_weight must be finite, got {self.external_reward_weight!r}")
        if self.gw_epsilon is not None and not self.gw_epsilon > 0:
            raise ValueError(f"gw_epsilon must be positive, got {self.gw_epsilon!r}")
        if self.num_envs * self.episode_length > self.replay_capacity:
            raise ValueError("one iteration's episodes must fit in the replay buffer")


@flax.struct.dataclass
class GWILState:
    agent: sac.SACState
    buffer: replay.ReplayBuffer
    key: jax.Array
    iteration: jax.Array  # () int32
    env_steps: jax.Array  # () int32
    reward_moments: jax.Array  # (3,): count, mean, sum of squared deviations of inserted pseudo-rewards


def merge_moments(moments: jax.Array, x: jax.Array, mask: jax.Array) -> jax.Array:
    """Running (count, mean, M2) updated with the valid entries of `x` (Chan et al.'s formula)."""
    n_a, mean_a, m2_a = moments
    n_b = mask.sum()
    mean_b = jnp.sum(x * mask) / jnp.maximum(n_b, 1.0)
    m2_b = jnp.sum(((x - mean_b) * mask) ** 2)
    n = n_a + n_b
    delta = mean_b - mean_a
    mean = mean_a + delta * n_b / jnp.maximum(n, 1.0)
    m2 = m2_a + m2_b + delta**2 * n_a * n_b / jnp.maximum(n, 1.0)
    return jnp.stack([n, mean, m2])


class GWIL(NamedTuple):
    cfg: GWILConfig
    env: envs.Task
    agent: sac.SAC
    init: Callable[[jax.Array], GWILState]
    iteration: Callable[[GWILState], Tuple[GWILState, Dict[str, jax.Array]]]
    evaluate: Callable[[GWILState, jax.Array], Dict[str, jax.Array]]
    rollout: Callable  # (actor params, key, n, deterministic, random) -> episode dict
    gw_rewards: Callable  # episode dict -> (pseudo-rewards (n, T), GWOutput of each episode)
    transitions: Callable  # (episode dict, rewards (n, T)) -> Transition of n·T replay rows


def compared_obs(obs: jax.Array, dims: Optional[Tuple[int, ...]], task: envs.Task, what: str) -> jax.Array:
    """obs (..., d_obs) restricted to the dimensions `dims` that GW compares (all if None);
    ValueError naming `what` (the field and its task) for one that `task` does not have."""
    check_obs_dims(dims, task, what)
    return obs if dims is None else obs[..., np.asarray(dims)]


def check_obs_dims(dims: Optional[Tuple[int, ...]], task: envs.Task, what: str) -> None:
    if dims is not None and max(dims) >= task.observation_size:
        raise ValueError(f"{what} {list(dims)} must lie in 0..{task.observation_size - 1}")


def expert_features(demo: Demo, expert: envs.Task, cfg: GWILConfig) -> np.ndarray:
    """(T_E / subsample, d_E) features of the demonstration, checked against the expert task."""
    if demo.obs.shape[1] != expert.observation_size or demo.action.shape[1] != expert.action_size:
        raise ValueError(f"the demo has obs/action dims {demo.obs.shape[1]}/{demo.action.shape[1]}, but "
                         f"{cfg.expert_env} has {expert.observation_size}/{expert.action_size}")
    obs = compared_obs(jnp.asarray(demo.obs), cfg.expert_obs_dims, expert, f"expert_obs_dims of {cfg.expert_env}")
    feats = np.asarray(expert.features(obs, jnp.asarray(demo.action), cfg.state_only))[:: cfg.subsample]
    if len(feats) < 2 or not np.any(np.ptp(feats, axis=0) > 0):
        # D_E would be all zeros: GW² is then smallest for an agent that never moves.
        raise ValueError(f"the demo's {len(feats)} compared step(s) are a single point in its features: "
                         "GW has no distances to match")
    return feats


def feature_spread(x: jax.Array, mask: Optional[jax.Array] = None) -> jax.Array:
    """() the largest distance between valid rows of features x (T, d) (1e-12 at least)."""
    return jnp.maximum(jnp.max(gw.pairwise_distances(x, mask, scale=1.0)), 1e-12)


def with_time(x: jax.Array, cfg: GWILConfig, spread: jax.Array) -> jax.Array:
    """Features x (m, d) of every `subsample`-th step with time_feature × spread × t / T appended:
    (m, d + 1), t the step index and T the episode length; x itself if time_feature is 0."""
    if cfg.time_feature == 0:
        return x
    t = jnp.arange(x.shape[0], dtype=jnp.float32) * cfg.subsample / cfg.episode_length
    return jnp.concatenate([x, (cfg.time_feature * spread * t)[:, None].astype(x.dtype)], -1)


def agent_only_coords(obs: jax.Array, dims: Tuple[int, ...], weight: float, subsample: int) -> jax.Array:
    """(..., m, len(dims)): `weight` × obs's (..., T, d_obs) dimensions `dims` (`agent_only_dims`)
    on every `subsample`-th step."""
    return weight * obs[..., ::subsample, :][..., np.asarray(dims, dtype=int)]


def with_agent_only(x: jax.Array, obs: jax.Array, dims: Tuple[int, ...], weight: float, subsample: int) -> jax.Array:
    """Features x (..., m, d) of every `subsample`-th step of obs (..., T, d_obs) with
    `agent_only_coords` appended: (..., m, d + len(dims)); x itself if dims is ()."""
    if not dims:
        return x
    return jnp.concatenate([x, agent_only_coords(obs, dims, weight, subsample)], -1)


class ExpertSide(NamedTuple):
    """The demonstration's half of every GW problem of a run."""

    C_e: jax.Array  # (T_E / subsample,) ** 2 distances between the demo's features, max 1
    a: jax.Array  # (T_E / subsample,) the demo's trajectory measure, sums to 1
    agent_scale: Optional[jax.Array]  # () what agent distances are divided by; None: their own max
    spread: jax.Array  # () the demo's largest feature distance (travel included, before any time feature)
    dim_scale: Optional[jax.Array]  # (d_E,) what each feature dimension is divided by; None: raw
    travel_weight: Optional[jax.Array]  # () what the metres travelled are multiplied by; None: off
    features: jax.Array  # (T_E / subsample, d_E) the demo's features in GW's units, before travel and time


def demo_dimension_scale(x_e: np.ndarray) -> np.ndarray:
    """(d,) the demo's std along each feature dimension of x_e (m, d), a dimension that hardly moves
    floored at 1e-3 of the largest std, so that it is not blown up into noise."""
    std = np.std(np.asarray(x_e, np.float64), axis=0)
    return np.maximum(std, 1e-3 * std.max()).astype(np.float32)


def feature_width(task: envs.Task, obs_dims: Optional[Tuple[int, ...]], state_only: bool) -> int:
    """The number of feature dimensions GW compares for `task`: its observation dimensions `obs_dims`
    (all if None), and its action's unless `state_only`."""
    d_obs = len(obs_dims) if obs_dims is not None else task.observation_size
    return d_obs + (0 if state_only else task.action_size)


def check_feature_scale(cfg: GWILConfig, env: envs.Task, expert: ExpertSide) -> None:
    """ValueError, before anything is traced, where `feature_scale` pairs the agent's feature
    dimensions with the demo's one by one and their numbers differ."""
    if expert.dim_scale is None:
        return
    d_a = feature_width(env, cfg.agent_obs_dims, cfg.state_only)
    if d_a != expert.dim_scale.shape[0]:
        raise ValueError(f"feature_scale {cfg.feature_scale!r} divides each agent feature dimension by the demo's "
                         f"std along the same one, but {cfg.agent_env} compares {d_a} and the demo "
                         f"{expert.dim_scale.shape[0]}: choose matching agent_obs_dims/expert_obs_dims")


def check_travels(cfg: GWILConfig, expert: envs.Task, agent: envs.Task) -> None:
    """ValueError unless both tasks observe a horizontal velocity (`travel_feature` integrates it)."""
    lacking = [name for name, task in ((cfg.expert_env, expert), (cfg.agent_env, agent)) if task.x_velocity_dim is None]
    if lacking:
        raise ValueError(f"travel_feature needs tasks whose bodies go somewhere (the runners); "
                         f"{' and '.join(lacking)} observe no horizontal velocity")


def expert_side(cfg: GWILConfig, demo: Demo, expert: envs.Task) -> ExpertSide:
    x_e = expert_features(demo, expert, cfg)
    dim_scale = jnp.asarray(demo_dimension_scale(x_e)) if cfg.feature_scale == "demo_std" else None
    x_e = jnp.asarray(x_e)
    if dim_scale is not None:
        x_e = x_e / dim_scale
    features = x_e
    travel_weight = None
    if cfg.travel_feature > 0:
        travel = expert.travelled(demo.obs)[:: cfg.subsample]
        travel_weight = cfg.travel_feature * feature_spread(x_e) / jnp.maximum(jnp.ptp(travel), 1e-12)
        x_e = jnp.concatenate([x_e, travel_weight * travel[:, None]], -1)
    spread = feature_spread(x_e)
    x_e = with_time(x_e, cfg, spread)
    agent_scale = feature_spread(x_e) if cfg.distance_scale == "expert" else None
    return ExpertSide(gw.pairwise_distances(x_e), trajectory_measure(jnp.ones(x_e.shape[0], bool), cfg.measure),
                      agent_scale, spread, dim_scale, travel_weight, features)


def shared_features(cfg: GWILConfig, env: envs.Task, ep: Dict[str, jax.Array], expert: ExpertSide) -> jax.Array:
    """(n, m, d) the features of every `subsample`-th step of episodes `ep` that have a counterpart
    in the demo's (`ExpertSide.features`): observation dimensions agent_obs_dims and the action
    (unless state_only), divided by the demo's std along each under feature_scale "demo_std"."""
    obs = compared_obs(ep["obs"], cfg.agent_obs_dims, env, f"agent_obs_dims of {cfg.agent_env}")
    feats = env.features(obs, ep["action"], cfg.state_only)[:, :: cfg.subsample]
    if expert.dim_scale is not None:
        check_feature_scale(cfg, env, expert)
        feats = feats / expert.dim_scale
    return feats


def agent_features(cfg: GWILConfig, env: envs.Task, ep: Dict[str, jax.Array],
                   expert: ExpertSide) -> Tuple[jax.Array, jax.Array]:
    """GW's points (n, m, d): the features of every `subsample`-th step of episodes `ep` as GW
    compares them (any time feature appended; agent_only_dims among them under agent_only_scope
    "gw"), and (n, m) True on those steps before each episode's end. `ep` holds obs (n, T, d_obs),
    action (n, T, d_act) and alive (n, T)."""
    feats = shared_features(cfg, env, ep, expert)
    check_obs_dims(cfg.agent_only_dims or None, env, f"agent_only_dims of {cfg.agent_env}")
    if cfg.agent_only_scope == "gw":
        feats = with_agent_only(feats, ep["obs"], cfg.agent_only_dims, cfg.agent_only_weight, cfg.subsample)
    if expert.travel_weight is not None:
        travel = env.travelled(ep["obs"])[:, :: cfg.subsample, None]
        feats = jnp.concatenate([feats, (expert.travel_weight * travel).astype(feats.dtype)], -1)
    mask = ep["alive"][:, :: cfg.subsample] > 0

    def timed(x, m):
        spread = expert.spread if cfg.distance_scale == "expert" else feature_spread(x, m)
        return with_time(x, cfg, spread)

    return jax.vmap(timed)(feats, mask), mask


def agent_side(cfg: GWILConfig, env: envs.Task, ep: Dict[str, jax.Array],
               expert: ExpertSide) -> Tuple[jax.Array, jax.Array]:
    """The agent episodes' half of their GW problems: C_a (n, m, m), the distances between each
    episode's features on every `subsample`-th step (zero on steps after its end; divided by
    `expert.agent_scale`, or by their own max if None), and b (n, m), their trajectory measures
    (zero after the end). `ep` as in `agent_features`."""
    points, mask = agent_features(cfg, env, ep, expert)
    distances = jax.vmap(lambda x, m: gw.pairwise_distances(x, m, scale=expert.agent_scale))(points, mask)
    return distances, trajectory_measure(mask, cfg.measure)


def agent_only_offsets(cfg: GWILConfig, env: envs.Task, ep: Dict[str, jax.Array], expert: ExpertSide) -> jax.Array:
    """(n, m) each compared step's distance from its episode's first along `agent_only_coords`, in
    the units of C_a from `agent_side` (the demo's spread, or the max of GW's own points), zero
    after the end."""
    points, mask = agent_features(cfg, env, ep, expert)

    def offsets(x, obs, m):
        unit = expert.agent_scale if expert.agent_scale is not None else feature_spread(x, m)  # C_a's
        only = agent_only_coords(obs, cfg.agent_only_dims, cfg.agent_only_weight, cfg.subsample)
        return jnp.where(m, jnp.linalg.norm(only - only[:1], axis=-1), 0.0) / unit

    return jax.vmap(offsets)(points, ep["obs"], mask)


def distances_from_start(cfg: GWILConfig, env: envs.Task, ep: Dict[str, jax.Array], expert: ExpertSide,
                         C_a: jax.Array) -> jax.Array:
    """(n, m) the start anchor's agent side: each compared step's distance from its episode's first,
    in the units of C_a (n, m, m) from `agent_side`, zero after the end: C_a's first column, under
    agent_only_scope "anchor" with `agent_only_offsets` added in quadrature (GW's points and the
    agent-only coordinates as one vector)."""
    if cfg.agent_only_scope != "anchor":
        return C_a[:, :, 0]
    return jnp.hypot(C_a[:, :, 0], agent_only_offsets(cfg, env, ep, expert))


def compared_share(cfg: GWILConfig, iteration: jax.Array) -> jax.Array:
    """() the share f ∈ (0, 1] of the demo and of each episode that GW compares at `iteration`
    under `demo_curriculum`: demo_curriculum_start at 0, growing linearly to 1; 1 without one."""
    if cfg.demo_curriculum == 0:
        return jnp.ones(())
    grown = jnp.minimum(jnp.asarray(iteration, jnp.float32) / cfg.demo_curriculum, 1.0)
    return cfg.demo_curriculum_start + (1.0 - cfg.demo_curriculum_start) * grown


def first_steps(n: int, share: jax.Array) -> jax.Array:
    """(n,) True on the first ceil(share × n) of n steps (all of them at share 1)."""
    return jnp.arange(n) < jnp.ceil(share * n)


def demo_prefix(cfg: GWILConfig, expert: ExpertSide, share: jax.Array) -> Tuple[jax.Array, jax.Array]:
    """The demo's half of GW on its first `share` of compared steps: C_e (n, n), rescaled to max 1
    over those steps under distance_scale "own" (as the agent's own distances are), and its
    trajectory measure a (n,) over them, zero on the rest."""
    keep = first_steps(expert.C_e.shape[0], share)
    C_e = expert.C_e
    if cfg.distance_scale == "own":
        C_e = C_e / jnp.maximum(jnp.max(jnp.where(keep[:, None] & keep[None, :], C_e, 0.0)), 1e-12)
    return C_e, trajectory_measure(keep, cfg.measure)


def demo_at_rest(C_e: jax.Array, tolerance: float) -> jax.Array:
    """(n,) True on the demo's compared steps within `tolerance` of its last one (C_e (n, n))."""
    return C_e[:, -1] <= tolerance


def make_gwil(cfg: GWILConfig, demo: Demo, split_batch: Optional[Callable] = None,
              extra_reward: Optional[Callable] = None) -> GWIL:
    """`split_batch` (from `gwil_jax.sharding`) places arrays with a leading batch axis of
    episodes or of SAC samples, to split them over devices; None keeps them where they are.

    `extra_reward(buffer, ep)`, if given, returns a reward (n, T) added to each step's scaled
    pseudo-reward before insertion, from the replay `buffer` as it was before this iteration and
    the new episodes `ep` (leaves (n, T, ...)): a reward of the agent's own making, such as a
    novelty bonus (experiments/maze_novelty.py). Reading the task's reward there would make it
    no longer imitation; `external_reward_weight` is the switch for that."""
    split = split_batch or (lambda tree: tree)
    env = envs.make(cfg.agent_env)
    check_obs_dims(cfg.agent_obs_dims, env, f"agent_obs_dims of {cfg.agent_env}")  # now, not when traced
    check_obs_dims(cfg.agent_only_dims or None, env, f"agent_only_dims of {cfg.agent_env}")
    expert_task = envs.make(cfg.expert_env)
    if cfg.travel_feature > 0:
        check_travels(cfg, expert_task, env)
    expert = expert_side(cfg, demo, expert_task)
    check_feature_scale(cfg, env, expert)
    C_e, a = expert.C_e, expert.a
    at_rest = demo_at_rest(C_e, cfg.rest_tolerance)  # (T_E/k,) the demo's rest, for the rest and pose terms
    demo_pose = expert.features / expert.spread  # (T_E/k, d) the demo's features in the pose term's units
    T, k = cfg.episode_length, cfg.subsample
    obs_size = env.observation_size + int(cfg.observe_time)
    agent = sac.make_sac(obs_size, env.action_size, cfg.sac)
    # Both take each episode's linear cost L (T_E/k, T/k): the time-alignment term's, or None.
    # Both also take the demo's half (C_e, a), shared by the episodes: the whole demo's, or under
    # demo_curriculum its first steps' (`demo_prefix`).
    solve = jax.vmap(lambda C_a, b, L, C_e, a: gw.solve(C_e, C_a, a=a, b=b, method=cfg.solver,
                                                        max_iters=cfg.solver_iters, sinkhorn_iters=cfg.sinkhorn_iters,
                                                        coarsen=cfg.gw_coarsen, epsilon=cfg.gw_epsilon,
                                                        starts=cfg.gw_starts, linear_cost=L),
                     in_axes=(0, 0, 0, None, None))
    rewards_of = jax.vmap(lambda C_a, plan, b, L, C_e, a: gw.pseudo_rewards(C_e, C_a, plan, a=a, b=b, linear_cost=L),
                          in_axes=(0, 0, 0, 0, None, None))

    def policy_obs(obs, t):
        """What SAC sees: obs (..., d_obs) at step t (an int, or steps broadcast against obs's
        leading axes), with t / T appended if the config observes time."""
        return observation_with_time(obs, t, T) if cfg.observe_time else obs

    def init(key):
        k_agent, key = jax.random.split(key)
        return GWILState(agent.init(k_agent), replay.init(cfg.replay_capacity, obs_size, env.action_size),
                         key, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32), jnp.zeros(3))

    def rollout(actor, key, n, deterministic=False, random=False):
        """n fresh episodes of T steps; leaves (n, T, ...); `alive` marks steps before the end."""
        k_reset, k_steps = jax.random.split(key)
        first = split(jax.vmap(env.reset)(jax.random.split(k_reset, n)))
        noise = None  # white: each step's policy draws its own
        if cfg.exploration_noise != "white" and not deterministic:
            # (T, n, d_act) the draws behind sampled actions, along each episode's time axis.
            k_steps, k_noise = jax.random.split(k_steps)
            noise = jnp.moveaxis(sac.powerlaw_noise(k_noise, (n, env.action_size, T),
                                                    EXPLORATION_NOISES[cfg.exploration_noise]), -1, 0)

        def one_step(carry, xs):
            state, alive = carry
            k, t, draws = xs
            k_pol, k_rand = jax.random.split(k)
            policy = agent.act(actor, policy_obs(state.obs, t), k_pol, deterministic=deterministic, noise=draws)
            action = jnp.where(random, jax.random.uniform(k_rand, policy.shape, minval=-1.0, maxval=1.0), policy)
            nxt = jax.vmap(env.step)(state, action)
            out = dict(obs=state.obs, action=action, next_obs=nxt.obs, reward=nxt.reward, done=nxt.done, alive=alive)
            if "reward/speed" in nxt.metrics:  # the runners' horizontal velocity (m/s)
                out["speed"] = nxt.metrics["reward/speed"]
            return (nxt, alive * (1.0 - nxt.done)), out

        _, ep = jax.lax.scan(one_step, (first, jnp.ones(n)), (jax.random.split(k_steps, T), jnp.arange(T), noise))
        return split(jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), ep))

    def fused_terms(ep, C_a, b, C_e, a):
        """name → (n, T_E/k, T/k) weighted linear cost of each fused term the config turns on, against
        the demo's half (C_e, a)."""
        terms = {}
        if cfg.time_alignment > 0:
            terms["time_term"] = cfg.time_alignment * jax.vmap(lambda b_i: gw.time_alignment_cost(a, b_i))(b)
        if cfg.start_anchor > 0:
            terms["anchor_term"] = cfg.start_anchor * jax.vmap(
                lambda d_i, b_i: gw.start_anchor_cost(C_e[:, 0], d_i, a, b_i))(
                    distances_from_start(cfg, env, ep, expert, C_a), b)
        if cfg.agent_only_scope == "rest":
            terms["rest_term"] = jax.vmap(lambda o_i, b_i: gw.rest_offset_cost(at_rest, o_i, a, b_i))(
                agent_only_offsets(cfg, env, ep, expert), b)
        if cfg.rest_pose > 0:
            x_a = shared_features(cfg, env, ep, expert) / expert.spread
            terms["pose_term"] = cfg.rest_pose * at_rest[None, :, None] * jax.vmap(
                lambda x_i, b_i: gw.feature_cost(demo_pose, x_i, a, b_i))(x_a, b)
        return terms

    def pseudo_rewards(ep, C_a, b, L, out, C_e, a):
        """(n, T) pseudo-rewards of episodes `ep` from their GW solutions `out` (see `gw_rewards`)."""
        mask = b > 0  # the steps before each episode's end
        r = rewards_of(C_a, out.coupling, b, L, C_e, a)  # (n, T/k), sums to -out.cost
        r = jnp.where(mask, r / jnp.where(mask, b, 1.0), 0.0)
        if cfg.step_reward == "episode":
            r = jnp.where(mask, -out.cost[:, None], 0.0)
        elif cfg.step_reward == "share":
            # Spread over the steps each compared step stands for before the episode's end: fewer
            # than k in the block the end (or the horizon, T not a multiple of k) cuts short.
            n, m = r.shape
            stands_for = jnp.pad(ep["alive"], ((0, 0), (0, m * k - T))).reshape(n, m, k).sum(-1)
            r = r / jnp.maximum(mask.sum(1, keepdims=True), 1) / jnp.maximum(stands_for, 1.0)
        r = jnp.repeat(r, k, axis=1)[:, :T]
        return r * ep["alive"]

    def solved_rewards(ep, demo_half=(C_e, a)):
        """`gw_rewards` against the demo's half (C_e, a), and each fused term's mean <L, θ> over the
        episodes (name → ())."""
        C_a, b = agent_side(cfg, env, ep, expert)
        terms = fused_terms(ep, C_a, b, *demo_half)
        L = sum(terms.values()) if terms else None
        out = solve(C_a, b, L, *demo_half)
        values = {name: jnp.sum(L_t * out.coupling, (1, 2)).mean() for name, L_t in terms.items()}
        return pseudo_rewards(ep, C_a, b, L, out, *demo_half), out, values

    def gw_rewards(ep):
        """Pseudo-rewards (n, T) and the GW solutions (`GWOutput`, leaves (n, ...)) of a batch of
        episodes; with `time_alignment` or `start_anchor` the outputs' cost includes their terms
        (`linear_term`).

        Agent step j gets its share of -GW² divided by its mass b_j ("distortion"), times the mean
        mass ("share": with the uniform measure exactly the paper's reward, Σ_j r_j = -GW²). Over
        the mass, so that under the ramp late steps are not penalised more for their larger mass
        (SAC does not observe time). A subsampled step's reward is given to each of the k steps it
        stands for as a per-step rate ("distortion"), or split among those of them before the
        episode's end ("share", so that the sum stays -GW² whatever T, k and the end)."""
        return solved_rewards(ep)[:2]

    def transitions(ep, reward):
        """The replay rows (n·T, ...) of episodes `ep` (leaves (n, T, ...)) paid `reward` (n, T):
        what SAC observes (`policy_obs`), and no bootstrap past the horizon if it observes time."""
        flat = lambda x: x.reshape((-1,) + x.shape[2:])  # noqa: E731
        steps_t = jnp.arange(T)  # (T,), broadcast over the episodes
        obs, next_obs = policy_obs(ep["obs"], steps_t), policy_obs(ep["next_obs"], steps_t + 1)
        discount = 1.0 - ep["done"]
        if cfg.observe_time:  # the horizon is part of the state: nothing follows step T - 1
            discount = jnp.where(steps_t == T - 1, 0.0, discount)
        return Transition(flat(obs), flat(ep["action"]), flat(reward), flat(discount), flat(next_obs),
                          flat(ep["alive"]))

    def iteration(state: GWILState):
        key, k_roll, k_learn = jax.random.split(state.key, 3)
        warm = state.iteration < cfg.warmup_iterations
        ep = rollout(state.agent.actor, k_roll, cfg.num_envs, random=warm)
        curriculum = {}
        if cfg.demo_curriculum:  # GW, rewards and critic targets on the episodes' first steps only
            share = compared_share(cfg, state.iteration)
            compared = dict(ep, alive=ep["alive"] * first_steps(T, share))
            pseudo, out, fused = solved_rewards(compared, demo_prefix(cfg, expert, share))
            curriculum = {"compared_share": share}
        else:
            compared = ep
            pseudo, out, fused = solved_rewards(ep)
        alive = compared["alive"]
        moments = merge_moments(state.reward_moments, pseudo, alive)
        if cfg.normalize == "none":
            mean, std = 0.0, 1.0
        else:
            count, mean, m2 = moments if cfg.normalize == "buffer" else merge_moments(jnp.zeros(3), pseudo, alive)
            std = jnp.maximum(jnp.sqrt(m2 / jnp.maximum(count, 1.0)), 1e-8)
            mean = mean if cfg.center_rewards else 0.0
        reward = (pseudo - mean) / std * alive + cfg.external_reward_weight * ep["reward"]
        extra = {}
        if extra_reward is not None:
            bonus = extra_reward(state.buffer, ep)
            chex.assert_shape(bonus, alive.shape)  # a (n,) or scalar bonus would broadcast silently
            bonus = bonus * alive
            reward, extra = reward + bonus, {"extra_return": bonus.sum(1).mean()}
        buffer = replay.insert(state.buffer, transitions(compared, reward))

        agent_state, sac_metrics = sac_updates(agent, state.agent, buffer, k_learn, cfg.updates_per_iteration,
                                               cfg.sac.batch_size, enabled=~warm, split_batch=split_batch)
        steps = state.env_steps + jnp.sum(ep["alive"]).astype(jnp.int32)
        metrics = {
            "gw2": (out.cost - out.linear_term).mean(),
            "pseudo_return": pseudo.sum(1).mean(),
            "true_return": (ep["reward"] * ep["alive"]).sum(1).mean(),
            "episode_length": ep["alive"].sum(1).mean(),
            **curriculum,
            "gw_marginal_error": out.marginal_error.max(),
            **fused,
            **extra,
            **sac_metrics,
        }
        return GWILState(agent_state, buffer, key, state.iteration + 1, steps, moments), metrics

    def evaluate(state: GWILState, key):
        """Deterministic policy: true return (never trained on) and GW² to the expert."""
        ep = rollout(state.agent.actor, key, cfg.num_eval_envs, deterministic=True)
        _, out, fused = solved_rewards(ep)
        length = ep["alive"].sum(1)
        metrics = {"eval/true_return": (ep["reward"] * ep["alive"]).sum(1).mean(),
                   "eval/gw2": (out.cost - out.linear_term).mean(),
                   "eval/episode_length": length.mean(),
                   "eval/terminated": (ep["done"] * ep["alive"]).sum(1).mean(),  # e.g. the maze's goal reached
                   **{f"eval/{name}": value for name, value in fused.items()}}
        if "speed" in ep:  # signed mean horizontal velocity of an episode (m/s), averaged over episodes
            metrics["eval/speed"] = ((ep["speed"] * ep["alive"]).sum(1) / jnp.maximum(length, 1)).mean()
        return metrics

    return GWIL(cfg, env, agent, init, iteration, evaluate, rollout, gw_rewards, transitions)
