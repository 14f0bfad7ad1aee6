"""A learned policy as a plain function: NumPy observation in, NumPy action out.

    act = gwil_jax.policy.load("runs/pendulum_cartpole-…")     # seed 0 of the run
    act = gwil_jax.policy.load(run_dir, seed=2, best=True)     # seed 2 at its lowest-objective evaluation
    action = act(obs)                                           # (d_obs,) or (n, d_obs) → [-1, 1]
    action = act(obs, step=t)                                   # a run with --observe-time: t of the episode

`gwil_jax.run` writes `policy.msgpack` (the actors of every seed) beside `config.json` at each
checkpoint and at its end; `gwil_jax.train_expert` writes its one actor the same way, so an
expert's run loads too, and so does a run killed after its first checkpoint. `gwil_jax.run` also
writes `policy_best.msgpack`: each seed's actor at its evaluation of lowest objective so far.
"""

from __future__ import annotations

import json
import os
from typing import Callable, Optional

import flax.serialization
import jax
import numpy as np

import envs
from gwil_jax import sac
from gwil_jax.gwil import observation_with_time

POLICY_FILE = "policy.msgpack"
BEST_POLICY_FILE = "policy_best.msgpack"  # each seed at its evaluation of lowest objective (gwil_jax.run)


def save(run_dir: str, actor_params, name: str = POLICY_FILE) -> None:
    """Write the (seed-stacked) actor parameters atomically as `run_dir`/`name`."""
    tmp = os.path.join(run_dir, name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(flax.serialization.to_bytes(jax.device_get(actor_params)))
    os.replace(tmp, os.path.join(run_dir, name))


def load(run_dir: str, seed: int = 0, best: bool = False) -> Callable[..., np.ndarray]:
    """The deterministic policy (tanh of the actor's mean) of seed `seed` of a `gwil_jax.run`,
    or of the expert of a `gwil_jax.train_expert` run (one seed): the last one, or with `best`
    the seed's actor at its evaluation of lowest objective (`policy_best.msgpack`, chosen without
    the true reward; `policy_best.json` says at which iteration).

    The function carries `env_name` (the task it acts in), `observation_size` and
    `action_size` (that task's, before any time input), `action_repeat` (task steps each
    action is held for, as in training; 1 for GWIL agents) and `horizon`: for a run with
    `--observe-time`, its episode length T, and the function then needs `step`, the index of
    the episode's step (it sees obs and step / T); None otherwise (`step` is ignored). And
    `jax_act`, the jitted JAX function behind it, for use inside JAX code: observations
    (..., d), d = `observation_size` (+ 1, step / T, with a horizon) → actions (..., `action_size`)
    in [-1, 1]. The actor runs at full float32 matmul precision on every backend (a GPU's default
    TF32 moves actions by ~1e-4)."""
    config_path = os.path.join(run_dir, "config.json")
    policy_path = os.path.join(run_dir, BEST_POLICY_FILE if best else POLICY_FILE)
    if not os.path.isfile(config_path):
        raise FileNotFoundError(f"{config_path} not found: is {run_dir} a gwil_jax.run or train_expert directory?")
    if not os.path.isfile(policy_path):
        if best:
            raise FileNotFoundError(f"{policy_path} not found: gwil_jax.run writes it at each checkpoint after an "
                                    "evaluation (since stop 76; train_expert does not)")
        raise FileNotFoundError(f"{policy_path} not found: the run writes it at each checkpoint and at its end, "
                                "and this one has reached neither (--resume it)")
    try:
        with open(config_path) as f:
            cfg = json.load(f)
        expert = "seeds" not in cfg  # train_expert's TrainConfig: one unstacked actor
        seeds = 1 if expert else int(cfg["seeds"])
        env_name = cfg["env"] if expert else cfg["agent_env"]
        horizon = cfg["episode_length"] if cfg.get("observe_time") else None
        hidden = tuple(cfg["sac"]["hidden"])
    except (ValueError, KeyError, TypeError, AttributeError) as e:  # not JSON, or not a run's config
        raise ValueError(f"{config_path} is not the config of a gwil_jax.run or train_expert run "
                         f"({type(e).__name__}: {e})") from None
    if not 0 <= seed < seeds:
        raise ValueError(f"seed {seed} out of range: the run trained {seeds} seed(s)")
    env = envs.make(env_name, **dict(cfg.get("env_kwargs", [])))
    obs_size = env.observation_size  # a property that traces the task's reset: read it once
    agent = sac.make_sac(obs_size + (horizon is not None), env.action_size, sac.SACConfig(hidden=hidden))
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)

    def actor_of(key):
        return agent.init(key).actor

    # Shapes only: the stored arrays replace every leaf.
    template = jax.eval_shape(lambda: actor_of(keys[0]) if expert else jax.vmap(actor_of)(keys))
    with open(policy_path, "rb") as f:
        try:
            params = flax.serialization.from_bytes(template, f.read())
        except Exception as e:  # msgpack's or flax's error: a damaged file, or another run's
            raise ValueError(f"{policy_path} does not hold this run's policy ({type(e).__name__}: {e})") from None
    if not expert:
        params = jax.tree.map(lambda x: x[seed], params)

    @jax.jit
    def jax_act(obs: jax.Array) -> jax.Array:
        with jax.default_matmul_precision("highest"):  # not a GPU's TF32: the same action on every backend
            return agent.act(params, obs, deterministic=True)

    def policy(obs: np.ndarray, step: Optional[int] = None) -> np.ndarray:
        obs = np.asarray(obs, np.float32)
        if obs.ndim not in (1, 2) or obs.shape[-1] != obs_size:
            raise ValueError(f"the policy of {env_name} takes observations of shape ({obs_size},) "
                             f"or (N, {obs_size}), got {obs.shape}")
        if horizon is not None:
            if step is None:
                raise ValueError(f"this policy observes time: pass step, the episode's step index (of {horizon})")
            obs = observation_with_time(obs, step, horizon)
        return np.asarray(jax_act(obs))

    policy.env_name = env_name
    policy.observation_size, policy.action_size = obs_size, env.action_size
    policy.action_repeat = int(cfg.get("action_repeat", 1))
    policy.horizon = horizon
    policy.jax_act = jax_act
    return policy
