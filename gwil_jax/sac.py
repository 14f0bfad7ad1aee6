"""Soft actor-critic (Haarnoja et al. 2018) in Flax + optax: networks, losses, one update.

Tanh-squashed Gaussian actor, twin Q critics with Polyak-averaged targets, and a learned
temperature whose target entropy is `target_entropy_per_dim` × |A| (default −|A|). Everything
is a pure function of a `SACState`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Dict, NamedTuple, Sequence, Tuple

import chex
import flax
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from gwil_jax.replay import Transition

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


@dataclasses.dataclass(frozen=True)
class SACConfig:
    """SAC hyperparameters (defaults suit hundreds of parallel envs and large batches)."""

    hidden: Tuple[int, ...] = (256, 256)
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    alpha_lr: float = 3e-4
    discount: float = 0.99
    tau: float = 0.005  # Polyak factor of the target critics
    batch_size: int = 512
    init_alpha: float = 1.0
    # The temperature is tuned until the policy's entropy (nats) is this times |A|; a higher one
    # keeps more exploration noise (−1: a std of about 0.09 per dimension before the tanh).
    target_entropy_per_dim: float = -1.0
    reward_scale: float = 1.0
    critic_layer_norm: bool = True  # LayerNorm after each hidden layer of the critics

    def __post_init__(self):
        if not self.hidden or any(int(w) != w or w < 1 for w in self.hidden):
            raise ValueError(f"hidden must be one or more positive layer widths, got {self.hidden!r}")
        for name in ("actor_lr", "critic_lr", "alpha_lr", "init_alpha", "reward_scale"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        if not math.isfinite(self.target_entropy_per_dim):
            raise ValueError(f"target_entropy_per_dim must be finite, got {self.target_entropy_per_dim!r}")
        if not 0 <= self.discount < 1:
            raise ValueError(f"discount must be in [0, 1), got {self.discount!r}")
        if not 0 < self.tau <= 1:
            raise ValueError(f"tau must be in (0, 1], got {self.tau!r}")
        if self.batch_size < 1:
            raise ValueError(f"batch_size must be at least 1, got {self.batch_size}")


class MLP(nn.Module):
    features: Sequence[int]
    activate_final: bool = False
    layer_norm: bool = False  # on hidden layers, before the ReLU

    @nn.compact
    def __call__(self, x):
        for i, width in enumerate(self.features):
            x = nn.Dense(width, kernel_init=nn.initializers.lecun_uniform())(x)
            if i < len(self.features) - 1 or self.activate_final:
                if self.layer_norm:
                    x = nn.LayerNorm()(x)
                x = nn.relu(x)
        return x


class Actor(nn.Module):
    """obs (…, d_obs) → (mean, log_std), each (…, d_act), before the tanh squash."""

    action_size: int
    hidden: Sequence[int]

    @nn.compact
    def __call__(self, obs):
        h = MLP(tuple(self.hidden), activate_final=True)(obs)
        out = nn.Dense(2 * self.action_size)(h)
        mean, log_std = jnp.split(out, 2, axis=-1)
        return mean, jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)


class TwinCritic(nn.Module):
    """(obs, action) → (…, 2): two independent Q estimates."""

    hidden: Sequence[int]
    layer_norm: bool = True

    @nn.compact
    def __call__(self, obs, action):
        x = jnp.concatenate([obs, action], axis=-1)
        q = nn.vmap(MLP, variable_axes={"params": 0}, split_rngs={"params": True}, in_axes=None, out_axes=-1,
                    axis_size=2)(tuple(self.hidden) + (1,), layer_norm=self.layer_norm)(x)
        return q[..., 0, :]


@flax.struct.dataclass
class SACState:
    actor: flax.core.FrozenDict
    critic: flax.core.FrozenDict
    target_critic: flax.core.FrozenDict
    log_alpha: jax.Array
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    alpha_opt: optax.OptState
    updates: jax.Array  # () int32, gradient steps taken


class SAC(NamedTuple):
    """The pure functions of one SAC agent (built by `make_sac`)."""

    init: Callable[[jax.Array], SACState]
    update: Callable[[SACState, Transition, jax.Array], Tuple[SACState, Dict[str, jax.Array]]]
    act: Callable[..., jax.Array]


def powerlaw_noise(key: jax.Array, shape: Tuple[int, ...], exponent: float = 1.0) -> jax.Array:
    """Gaussian noise of `shape` (…, T) whose power spectrum along the last axis falls as
    1 / f^exponent, with unit variance per entry in expectation: 0 is white noise, 1 pink.
    Timmer & König's (1995) method, as the `colorednoise` package that Eberhard et al. (2023) draw
    their pink exploration noise from (frequencies below 1 / T cut off to it), but scaled by the
    exact variance (theirs leaves out the constant term's: 1.09 for pink at T = 300)."""
    T = shape[-1]
    f = np.fft.rfftfreq(T)
    f[0] = 1.0 / T
    scale = f ** (-exponent / 2.0)
    # Each frequency's variance in the signal, × T²: 4 s² for a complex coefficient, 2 s² for the
    # real ones (the constant term and, T even, the Nyquist frequency's).
    power = 4.0 * scale**2
    power[0] /= 2.0
    if T % 2 == 0:
        power[-1] /= 2.0
    sigma = np.sqrt(np.sum(power)) / T
    k_real, k_imag = jax.random.split(key)
    real = jax.random.normal(k_real, (*shape[:-1], len(f))) * scale
    imag = jax.random.normal(k_imag, (*shape[:-1], len(f))) * scale
    real, imag = real.at[..., 0].multiply(np.sqrt(2.0)), imag.at[..., 0].set(0.0)
    if T % 2 == 0:  # the Nyquist frequency's coefficient is real too
        real, imag = real.at[..., -1].multiply(np.sqrt(2.0)), imag.at[..., -1].set(0.0)
    return jnp.fft.irfft(real + 1j * imag, n=T, axis=-1) / sigma


def _squashed_sample(mean, log_std, key, noise=None):
    """Reparameterised tanh-Gaussian sample and its log-probability (…,); `noise` (…, d_act), if
    given, is the standard normal draw to use instead of drawing one from `key`."""
    std = jnp.exp(log_std)
    u = mean + std * (jax.random.normal(key, mean.shape) if noise is None else noise)
    log_prob = jnp.sum(-0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * jnp.log(2 * jnp.pi), axis=-1)
    # log |d tanh(u)/du| = 2 (log 2 - u - softplus(-2u)), numerically stable.
    log_prob -= jnp.sum(2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u)), axis=-1)
    return jnp.tanh(u), log_prob


def make_sac(obs_size: int, action_size: int, cfg: SACConfig = SACConfig()) -> SAC:
    actor, critic = Actor(action_size, cfg.hidden), TwinCritic(cfg.hidden, cfg.critic_layer_norm)
    actor_tx, critic_tx, alpha_tx = optax.adam(cfg.actor_lr), optax.adam(cfg.critic_lr), optax.adam(cfg.alpha_lr)
    target_entropy = cfg.target_entropy_per_dim * action_size

    def init(key):
        k_actor, k_critic = jax.random.split(key)
        obs, act = jnp.zeros((1, obs_size)), jnp.zeros((1, action_size))
        actor_params = actor.init(k_actor, obs)
        critic_params = critic.init(k_critic, obs, act)
        log_alpha = jnp.asarray(jnp.log(cfg.init_alpha), jnp.float32)
        return SACState(actor_params, critic_params, critic_params, log_alpha, actor_tx.init(actor_params),
                        critic_tx.init(critic_params), alpha_tx.init(log_alpha), jnp.zeros((), jnp.int32))

    def act(actor_params, obs, key=None, deterministic=False, noise=None):
        """obs (…, d_obs) → action (…, d_act) in [-1, 1]; sampled with `key`, or with the standard
        normal draws `noise` (…, d_act) if given (e.g. `powerlaw_noise`, correlated in time)."""
        mean, log_std = actor.apply(actor_params, obs)
        if deterministic:
            return jnp.tanh(mean)
        return _squashed_sample(mean, log_std, key, noise)[0]

    def critic_loss(critic_params, state, batch, key):
        alpha = jnp.exp(state.log_alpha)
        next_action, next_log_prob = _squashed_sample(*actor.apply(state.actor, batch.next_obs), key)
        next_q = critic.apply(state.target_critic, batch.next_obs, next_action).min(-1) - alpha * next_log_prob
        target = cfg.reward_scale * batch.reward + cfg.discount * batch.discount * next_q
        q = critic.apply(critic_params, batch.obs, batch.action)
        err = (q - jax.lax.stop_gradient(target)[..., None]) * batch.mask[..., None]
        return 0.5 * jnp.sum(err**2) / jnp.maximum(batch.mask.sum(), 1.0), q.mean()

    def actor_loss(actor_params, state, batch, key):
        alpha = jnp.exp(state.log_alpha)
        action, log_prob = _squashed_sample(*actor.apply(actor_params, batch.obs), key)
        q = critic.apply(state.critic, batch.obs, action).min(-1)
        return jnp.mean(alpha * log_prob - q), log_prob

    def alpha_loss(log_alpha, log_prob):
        return -jnp.mean(log_alpha * jax.lax.stop_gradient(log_prob + target_entropy))

    def update(state: SACState, batch: Transition, key: jax.Array):
        chex.assert_shape(batch.obs, (None, obs_size))
        k_critic, k_actor = jax.random.split(key)
        (c_loss, q_mean), c_grad = jax.value_and_grad(critic_loss, has_aux=True)(state.critic, state, batch, k_critic)
        c_upd, critic_opt = critic_tx.update(c_grad, state.critic_opt)
        critic_params = optax.apply_updates(state.critic, c_upd)
        state = state.replace(critic=critic_params, critic_opt=critic_opt,
                              target_critic=optax.incremental_update(critic_params, state.target_critic, cfg.tau))

        (a_loss, log_prob), a_grad = jax.value_and_grad(actor_loss, has_aux=True)(state.actor, state, batch, k_actor)
        a_upd, actor_opt = actor_tx.update(a_grad, state.actor_opt)
        al_loss, al_grad = jax.value_and_grad(alpha_loss)(state.log_alpha, log_prob)
        al_upd, alpha_opt = alpha_tx.update(al_grad, state.alpha_opt)
        state = state.replace(actor=optax.apply_updates(state.actor, a_upd), actor_opt=actor_opt,
                              log_alpha=optax.apply_updates(state.log_alpha, al_upd), alpha_opt=alpha_opt,
                              updates=state.updates + 1)
        metrics = {"sac/critic_loss": c_loss, "sac/actor_loss": a_loss, "sac/alpha": jnp.exp(state.log_alpha),
                   "sac/q": q_mean, "sac/entropy": -log_prob.mean()}
        return state, metrics

    return SAC(init, update, act)
