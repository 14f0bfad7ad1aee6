"""Run a learned policy on its task's true reward, in our MJX task or in dm_control's.

    python -m gwil_jax.evaluate runs/pendulum_cartpole-… [--sim dm_control] [--episodes 5] [--seed 0] [--best]
    python -m gwil_jax.evaluate runs/expert-cheetah_run-… --sim dm_control     # an expert's run
    python -m gwil_jax.evaluate runs/sparse-… --env cartpole_swingup   # another task of the same spaces

`--env` scores the policy on another registered task whose observations and actions it can
take, e.g. a cartpole trained on `cartpole_swingup_sparse` on the dense `cartpole_swingup`.

Each action is held for the policy's `action_repeat` task steps, as in its training.
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
from typing import Dict, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

import envs
from gwil_jax import policy as policy_lib


class Episode(NamedTuple):
    """One episode, step by step: the states acted in and what was done there."""

    qpos: np.ndarray  # (T, nq) joint positions
    obs: np.ndarray  # (T, d_obs)
    action: np.ndarray  # (T, d_act)
    reward: np.ndarray  # (T,) reward of each step's transition
    # (T,) each of the task's reward terms at each step (`Task.reward_terms`, e.g. the cartpole's
    # "upright" and "centered"), keyed by name.
    terms: Dict[str, np.ndarray]

    @property
    def total(self) -> float:
        return float(self.reward.sum())


def action_at(act, obs: np.ndarray, t: int) -> np.ndarray:
    """`act`'s action for obs at step t of its episode: a time-aware policy (`horizon` set,
    trained with --observe-time) is given t, any other callable only obs."""
    return act(obs, step=t) if getattr(act, "horizon", None) else act(obs)


@functools.lru_cache(maxsize=8)
def jitted_task(name: str):
    """`(task, jit(reset), jit(step))` of a registered task, made once per process: every fresh
    jit of a task's step is another compile (about 10 s for the cartpole on a CPU)."""
    env = envs.make(name)
    return env, jax.jit(env.reset), jax.jit(env.step)


def mjx_episode(act, env_name: str, key, max_steps: Optional[int] = None, action_repeat: int = 1) -> Episode:
    """One episode of a NumPy policy in our MJX task `env_name`, until the task ends it or
    `max_steps` task steps (default: the task's episode length); each action is held for
    `action_repeat` steps."""
    return task_episode(act, jitted_task(env_name), key, max_steps, action_repeat)


def task_episode(act, jitted, key, max_steps: Optional[int] = None, action_repeat: int = 1) -> Episode:
    """`mjx_episode` in `jitted` = (task, jit(reset), jit(step)), as `jitted_task` gives them: for
    a task built other than by its registry name (e.g. `envs.make(name, edit=...)`)."""
    env, reset, step = jitted
    state, rows = reset(key), []
    for t in range(max_steps or env.episode_length):
        qpos, obs = np.asarray(state.pipeline_state.qpos), np.asarray(state.obs)
        if t % action_repeat == 0:
            action = np.asarray(action_at(act, obs, t))
        state = step(state, jnp.asarray(action))
        reward, done, terms = jax.device_get(  # one transfer per step
            (state.reward, state.done, {k[len("reward/"):]: v for k, v in state.metrics.items()
                                        if k.startswith("reward/")}))
        rows.append((qpos, obs, action, float(reward), terms))
        if float(done):
            break
    qpos, obs, action, reward, terms = zip(*rows)
    terms = {k: np.array([t[k] for t in terms], np.float32) for k in terms[0]}
    return Episode(np.stack(qpos), np.stack(obs), np.stack(action), np.array(reward, np.float32), terms)


def mjx_returns(act, name, episodes, seed):
    return [mjx_episode(act, name, jax.random.PRNGKey(seed + ep), action_repeat=act.action_repeat).total
            for ep in range(episodes)]


def dm_control_returns(act, name, episodes, seed):
    if name not in envs.DM_CONTROL_NAMES:
        raise ValueError(f"{name} has no dm_control original (ours: the maze); use --sim mjx")
    from dm_control import suite

    env = suite.load(*envs.DM_CONTROL_NAMES[name], task_kwargs={"random": seed})
    out = []
    repeat = act.action_repeat
    for _ in range(episodes):
        ts, total, t = env.reset(), 0.0, 0
        while not ts.last():
            if t % repeat == 0:
                obs = np.concatenate([np.ravel(v) for v in ts.observation.values()])
                action = action_at(act, obs, t)
            ts, t = env.step(action), t + 1
            total += ts.reward
        out.append(total)
    return out


def task_for(act, name: Optional[str]) -> str:
    """The task to run `act` in: its own (name None), or `name` if its spaces are act's."""
    if name is None or name == act.env_name:
        return act.env_name
    env = jitted_task(name)[0]  # the runner's own (cached); unknown names: ValueError listing the known ones
    if (env.observation_size, env.action_size) != (act.observation_size, act.action_size):
        raise ValueError(f"{name} has observation size {env.observation_size} and action size {env.action_size}; "
                         f"the policy's ({act.env_name}) are {act.observation_size} and {act.action_size}")
    return name


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m gwil_jax.evaluate", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir")
    p.add_argument("--sim", choices=["mjx", "dm_control"], default="mjx")
    p.add_argument("--episodes", type=int, default=5)
    p.add_argument("--seed", type=int, default=0, help="which of the run's seeds")
    p.add_argument("--env", help="run it in this registered task instead of its own (same spaces)")
    p.add_argument("--best", action="store_true",
                   help="the seed's policy at its evaluation of lowest objective (policy_best.msgpack), not the last")
    args = p.parse_args(argv)
    try:
        if args.episodes < 1:
            raise ValueError(f"--episodes must be at least 1, got {args.episodes}")
        act = policy_lib.load(args.run_dir, args.seed, best=args.best)
        runner = mjx_returns if args.sim == "mjx" else dm_control_returns
        name = task_for(act, args.env)
        returns = runner(act, name, args.episodes, args.seed)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    print(json.dumps({"env": name, "sim": args.sim, "returns": returns, "mean": float(np.mean(returns))}))


if __name__ == "__main__":
    main()
