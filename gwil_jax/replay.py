"""A fixed-size ring buffer of transitions that lives on the device (a pytree, jit-friendly)."""

from __future__ import annotations

from typing import NamedTuple

import chex
import flax
import jax
import jax.numpy as jnp


class Transition(NamedTuple):
    """One environment step; every field has the same leading batch shape.

    obs (…, d_obs), action (…, d_act), reward (…), discount (…) = 1 - terminal,
    next_obs (…, d_obs), mask (…) = 0 where next_obs is not the step's successor
    (the step hit the time limit and the auto-reset replaced it).
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    discount: jax.Array
    next_obs: jax.Array
    mask: jax.Array


@flax.struct.dataclass
class ReplayBuffer:
    data: Transition  # leaves (capacity, ...)
    position: jax.Array  # () int32, where the next insert starts
    size: jax.Array  # () int32, filled slots

    @property
    def capacity(self) -> int:
        return self.data.reward.shape[0]


def init(capacity: int, obs_size: int, action_size: int) -> ReplayBuffer:
    if capacity < 1:
        raise ValueError(f"replay capacity must be positive, got {capacity}")
    z = lambda *shape: jnp.zeros((capacity, *shape), jnp.float32)  # noqa: E731
    data = Transition(z(obs_size), z(action_size), z(), z(), z(obs_size), z())
    return ReplayBuffer(data, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))


def insert(buffer: ReplayBuffer, batch: Transition) -> ReplayBuffer:
    """Write `batch` (leaves (n, ...), n ≤ capacity) at the ring position, overwriting the oldest."""
    n = batch.reward.shape[0]
    chex.assert_tree_shape_prefix(batch, (n,))
    if n > buffer.capacity:
        raise ValueError(f"cannot insert {n} transitions into a buffer of {buffer.capacity}")
    idx = (buffer.position + jnp.arange(n)) % buffer.capacity
    data = jax.tree.map(lambda store, new: store.at[idx].set(new.astype(store.dtype)), buffer.data, batch)
    return ReplayBuffer(data, (buffer.position + n) % buffer.capacity,
                        jnp.minimum(buffer.size + n, buffer.capacity))


def sample(buffer: ReplayBuffer, key: jax.Array, batch_size: int) -> Transition:
    """`batch_size` transitions drawn uniformly (with replacement) from the filled slots."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree.map(lambda x: x[idx], buffer.data)
