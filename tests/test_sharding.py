"""Several devices (four simulated CPU devices): the sharded step equals the one-device step."""

import os
import subprocess
import sys

import pytest

ROOT = os.path.join(os.path.dirname(__file__), "..")

CHECK = r"""
import jax, numpy as np
from jax.sharding import PartitionSpec
from gwil_jax import demos, sac, sharding
from gwil_jax.gwil import GWILConfig, make_gwil

assert len(jax.devices()) == 4, jax.devices()
t = np.arange(40) * 0.02
angle = 2.5 * np.cos(2.2 * t)
demo = demos.Demo(np.stack([np.cos(angle), np.sin(angle), np.gradient(angle, 0.02)], 1),
                  np.clip(np.sin(3 * t), -1, 1)[:, None], np.zeros(40), {})

def final(seeds, devices, num_envs):
    # Pendulum imitating pendulum: the cheapest pair to compile; the layouts do not depend on it.
    cfg = GWILConfig(expert_env="pendulum_swingup", agent_env="pendulum_swingup", num_envs=num_envs,
                     episode_length=40, subsample=2, updates_per_iteration=4, replay_capacity=4096,
                     num_eval_envs=4, sac=sac.SACConfig(hidden=(32, 32), batch_size=16))
    layout = sharding.plan(devices, seeds, num_envs, cfg.num_eval_envs, cfg.sac.batch_size)
    g = make_gwil(cfg, demo, split_batch=layout.split_batch())
    init, iteration = layout.jit(jax.vmap(g.init)), layout.jit(jax.vmap(g.iteration))
    state = init(layout.place(jax.random.split(jax.random.PRNGKey(0), seeds)))
    step = iteration.lower(state).compile()
    for _ in range(2):  # a random warm-up iteration, then one with the policy and 4 SAC updates
        state, metrics = step(state)
    return layout, state, step.as_text()


def same(a, b):
    # Episodes agree to float rounding. Pseudo-rewards (z-scored) agree to 1 % of a standard
    # deviation: 40 Frank-Wolfe steps with Sinkhorn at eps 1e-4 amplify reordered float sums.
    # Adam's steps are about lr each whatever the gradient's size, so such differences can move
    # a parameter by up to lr per update; a wrong layout (another seed's key, gradients not
    # averaged) moves them by far more.
    for field in ("obs", "action", "next_obs", "discount", "mask"):
        x, y = getattr(a.buffer.data, field), getattr(b.buffer.data, field)
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-4, atol=1e-5, err_msg=field)
    np.testing.assert_allclose(np.asarray(a.buffer.data.reward), np.asarray(b.buffer.data.reward), atol=1e-2)
    np.testing.assert_allclose(np.asarray(a.reward_moments), np.asarray(b.reward_moments), rtol=1e-3)
    for x, y in zip(jax.tree.leaves(a.agent.actor), jax.tree.leaves(b.agent.actor)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), atol=4 * 3e-4)

_, single, _ = final(seeds=2, devices=1, num_envs=8)

# Seeds over devices: each device runs its own seeds, no communication at all.
layout, a, hlo = final(seeds=2, devices=2, num_envs=8)
assert layout.layout == "seeds" and a.agent.log_alpha.sharding.spec == PartitionSpec("devices")
assert "all-reduce" not in hlo and "all-gather" not in hlo
same(a, single)

# Seeds that do not divide over 4 devices: episodes and SAC batches are split, gradients all-reduced.
layout, a, hlo = final(seeds=2, devices=4, num_envs=8)
assert layout.layout == "episodes" and "all-reduce" in hlo
same(a, single)
# Neither 3 seeds nor 6 episodes split over 4 devices: refused, saying what to change.
try:
    sharding.plan(4, 3, 6, 4, 16)
    raise SystemExit("an indivisible layout was accepted")
except ValueError as e:
    assert "multiples of 4" in str(e), e
print("sharding ok")
"""


def test_four_devices_equal_one_device():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu",
               PYTHONPATH=os.pathsep.join([ROOT, os.environ.get("PYTHONPATH", "")]))
    out = subprocess.run([sys.executable, "-c", CHECK], env=env, capture_output=True, text=True, timeout=900)
    assert out.returncode == 0 and "sharding ok" in out.stdout, out.stderr[-3000:]


def test_a_device_count_that_splits_nothing_is_refused():
    from gwil_jax import sharding

    with pytest.raises(ValueError, match="between 1 and"):
        sharding.plan(64, 1, 8, 4, 16)
