"""Off-policy training on batched MJX tasks: one jitted iteration = collect, insert, update.

    trainer = make_trainer(cfg)
    state = trainer.init(key)
    state, metrics = trainer.iteration(state)      # jit-compiled, pure
    scores = trainer.evaluate(state, key)          # {"eval/return", "eval/terminated"}

or, the whole run as one compiled function of a key (seeds can be vmapped):

    train = make_train(cfg); final_state, metrics = jax.jit(train)(key)

An iteration rolls `unroll_length` steps of `num_envs` auto-resetting envs (`lax.scan` over a
vmapped step), writes the transitions to the device replay buffer, then takes
`updates_per_iteration` SAC gradient steps (`lax.scan`). Uniform-random actions are used, and
no update taken, until `warmup_steps` env steps have been collected.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Dict, NamedTuple, Optional, Tuple

import flax
import jax
import jax.numpy as jnp
from brax.envs import training as brax_training

import envs
from gwil_jax import replay, sac
from gwil_jax.replay import Transition


def require_positive(cfg, names) -> None:
    """ValueError naming the first of `cfg`'s fields `names` that is below 1."""
    for name in names:
        if getattr(cfg, name) < 1:
            raise ValueError(f"{name} must be at least 1, got {getattr(cfg, name)}")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One SAC run on a task's own reward (the experts)."""

    env: str = "cartpole_swingup"
    env_kwargs: Tuple[Tuple[str, Any], ...] = ()  # task constructor arguments, e.g. (("reward", "dense"),)
    demo_env_kwargs: Tuple[Tuple[str, Any], ...] = ()  # changes to env_kwargs for the recorded demo only
    num_envs: int = 256
    unroll_length: int = 1  # policy steps per env per iteration
    action_repeat: int = 1  # task steps per policy step (rewards summed), brax's wrapper
    updates_per_iteration: int = 16
    num_iterations: int = 2000
    warmup_steps: int = 8192
    replay_capacity: int = 1_000_000
    episode_length: Optional[int] = None  # None: the task's own (1000 for DMC)
    num_eval_envs: int = 16
    sac: sac.SACConfig = sac.SACConfig()

    def __post_init__(self):
        require_positive(self, ("num_envs", "unroll_length", "action_repeat", "updates_per_iteration",
                                "num_iterations", "replay_capacity", "num_eval_envs"))
        if self.episode_length is not None and self.episode_length < 1:
            raise ValueError(f"episode_length must be at least 1, got {self.episode_length}")
        if self.warmup_steps < 0:
            raise ValueError(f"warmup_steps must be at least 0, got {self.warmup_steps}")
        if self.num_envs * self.unroll_length > self.replay_capacity:
            raise ValueError("one iteration's transitions must fit in the replay buffer")


@flax.struct.dataclass
class TrainState:
    agent: sac.SACState
    buffer: replay.ReplayBuffer
    env_state: object  # batched brax State of the wrapped training envs
    key: jax.Array
    iteration: jax.Array  # () int32
    env_steps: jax.Array  # () int32


class Trainer(NamedTuple):
    cfg: TrainConfig
    env: envs.Task
    agent: sac.SAC
    init: Callable[[jax.Array], TrainState]
    iteration: Callable[[TrainState], Tuple[TrainState, Dict[str, jax.Array]]]
    evaluate: Callable[[TrainState, jax.Array], Dict[str, jax.Array]]
    record: Callable[[TrainState, jax.Array], Dict[str, jax.Array]]


def sac_updates(agent: sac.SAC, agent_state: sac.SACState, buffer: replay.ReplayBuffer, key: jax.Array,
                num_updates: int, batch_size: int, enabled: jax.Array,
                split_batch: Optional[Callable[[Transition], Transition]] = None):
    """`num_updates` SAC steps on uniform replay samples (one `lax.scan`), or none where
    `enabled` is False. `split_batch` places each sampled batch (e.g. over devices, see
    `gwil_jax.sharding`). Returns the agent state and the mean metrics (zeros when skipped)."""
    split_batch = split_batch or (lambda batch: batch)

    def learn(agent_state, buffer, key):
        def one_update(s, k):
            k_sample, k_update = jax.random.split(k)
            return agent.update(s, split_batch(replay.sample(buffer, k_sample, batch_size)), k_update)

        agent_state, metrics = jax.lax.scan(one_update, agent_state, jax.random.split(key, num_updates))
        return agent_state, jax.tree.map(jnp.mean, metrics)

    def skip(agent_state, buffer, key):
        _, shapes = jax.eval_shape(learn, agent_state, buffer, key)
        return agent_state, jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)

    return jax.lax.cond(enabled, learn, skip, agent_state, buffer, key)


def episode_length(cfg: TrainConfig, env: envs.Task) -> int:
    return cfg.episode_length or env.episode_length


def make_trainer(cfg: TrainConfig, env: Optional[envs.Task] = None) -> Trainer:
    env = env or envs.make(cfg.env, **dict(cfg.env_kwargs))
    length = episode_length(cfg, env)
    repeat = cfg.action_repeat
    train_env = brax_training.wrap(env, episode_length=length, action_repeat=repeat)
    eval_env = brax_training.EpisodeWrapper(brax_training.VmapWrapper(env), length, repeat)
    policy_steps = -(-length // repeat)
    demo_env = envs.make(cfg.env, **dict(cfg.env_kwargs + cfg.demo_env_kwargs)) if cfg.demo_env_kwargs else env
    agent = sac.make_sac(env.observation_size, env.action_size, cfg.sac)

    def init(key):
        k_agent, k_env, key = jax.random.split(key, 3)
        return TrainState(
            agent=agent.init(k_agent),
            buffer=replay.init(cfg.replay_capacity, env.observation_size, env.action_size),
            env_state=train_env.reset(jax.random.split(k_env, cfg.num_envs)),
            key=key,
            iteration=jnp.zeros((), jnp.int32),
            env_steps=jnp.zeros((), jnp.int32),
        )

    def collect(state: TrainState, key):
        warm = state.env_steps < cfg.warmup_steps

        def one_step(env_state, k):
            k_pol, k_rand = jax.random.split(k)
            policy = agent.act(state.agent.actor, env_state.obs, k_pol)
            uniform = jax.random.uniform(k_rand, policy.shape, minval=-1.0, maxval=1.0)
            action = jnp.where(warm, uniform, policy)
            nxt = train_env.step(env_state, action)
            truncated = nxt.info["truncation"]
            t = Transition(env_state.obs, action, nxt.reward, 1.0 - nxt.done * (1.0 - truncated), nxt.obs,
                           1.0 - truncated)
            return nxt, (t, nxt.reward, nxt.done)

        env_state, (batch, rewards, dones) = jax.lax.scan(one_step, state.env_state,
                                                          jax.random.split(key, cfg.unroll_length))
        flat = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), batch)
        return env_state, flat, {"train/reward": rewards.mean(), "train/episodes_done": dones.sum()}

    def iteration(state: TrainState):
        key, k_collect, k_learn = jax.random.split(state.key, 3)
        env_state, batch, metrics = collect(state, k_collect)
        buffer = replay.insert(state.buffer, batch)
        env_steps = state.env_steps + cfg.num_envs * cfg.unroll_length * repeat
        agent_state, sac_metrics = sac_updates(agent, state.agent, buffer, k_learn, cfg.updates_per_iteration,
                                               cfg.sac.batch_size, enabled=env_steps > cfg.warmup_steps)
        new = TrainState(agent_state, buffer, env_state, key, state.iteration + 1, env_steps)
        return new, {**metrics, **sac_metrics}

    def evaluate(state: TrainState, key):
        """The deterministic policy over `num_eval_envs` episodes: mean undiscounted return, and
        the fraction of episodes the task itself ended (the maze's goal) before the time limit."""
        first = eval_env.reset(jax.random.split(key, cfg.num_eval_envs))

        def one_step(carry, _):
            env_state, ret, alive, ended = carry
            action = agent.act(state.agent.actor, env_state.obs, deterministic=True)
            nxt = eval_env.step(env_state, action)
            ended = ended + alive * nxt.done * (1.0 - nxt.info["truncation"])
            return (nxt, ret + alive * nxt.reward, alive * (1.0 - nxt.done), ended), ()

        zeros, ones = jnp.zeros(cfg.num_eval_envs), jnp.ones(cfg.num_eval_envs)
        (_, ret, _, ended), _ = jax.lax.scan(one_step, (first, zeros, ones, zeros), (), policy_steps)
        return {"eval/return": ret.mean(), "eval/terminated": ended.mean()}

    def record(state: TrainState, key):
        """One deterministic episode of the raw task (with `demo_env_kwargs`): obs (T, d_obs),
        action (T, d_act), reward, done (T,); steps after the first done are marked by `valid` =
        False. Each policy action is held for `action_repeat` task steps, all of them recorded.
        The actor runs at full float32 matmul precision, as `policy.load`'s does, so that the
        loaded policy re-acts the demo on any backend (a GPU's default TF32 differs by ~1e-4)."""
        first = demo_env.reset(key)

        def one_step(carry, t):
            env_state, alive, held = carry
            with jax.default_matmul_precision("highest"):
                fresh = agent.act(state.agent.actor, env_state.obs, deterministic=True)
            action = jnp.where(t % repeat == 0, fresh, held)
            nxt = demo_env.step(env_state, action)
            out = dict(obs=env_state.obs, action=action, reward=nxt.reward, valid=alive > 0)
            return (nxt, alive * (1.0 - nxt.done), action), out

        carry = (first, jnp.ones(()), jnp.zeros(env.action_size))
        _, out = jax.lax.scan(one_step, carry, jnp.arange(length))
        return out

    return Trainer(cfg, env, agent, init, iteration, evaluate, record)


def make_train(cfg: TrainConfig, env: Optional[envs.Task] = None):
    """`train(key) -> (final TrainState, per-iteration metrics)`: the whole run, one scan."""
    trainer = make_trainer(cfg, env)

    def train(key):
        return jax.lax.scan(lambda s, _: trainer.iteration(s), trainer.init(key), (), cfg.num_iterations)

    return train
