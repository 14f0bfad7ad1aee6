"""Our SAC trainer vs `brax.training.agents.sac.train` on the same task and settings.

Same task, networks (256-256 MLPs, LayerNorm in the critics), number of envs, batch size and
update-to-data ratio (one env step of every env, then `--updates` gradient steps). Prints env
steps/s and gradient updates/s side by side, with the ratio ours / brax, and writes JSON.
Ours is timed after compiling; brax's by its own per-epoch `training/sps`, after its first epoch.

    python benchmarks/sac_throughput.py --env cartpole_swingup --num-envs 256 --updates 32 --batch 1024
    python benchmarks/sac_throughput.py --env pendulum_swingup --num-envs 8 --updates 2 --batch 64 \
        --iterations 20                                                   # a CPU smoke run

brax 0.14.2's training code calls `jax.device_put_replicated`, which current jax removed; a
shim below (benchmark only) restores it for one device.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import time

import jax
import jax.numpy as jnp

import envs
from gwil_jax import cli, sac, train


def _shim_device_put_replicated():
    if hasattr(jax, "device_put_replicated"):
        return

    def device_put_replicated(x, devices):
        stacked = jax.tree.map(lambda a: jnp.stack([a] * len(devices)), x)
        return jax.device_put(stacked, devices[0]) if len(devices) == 1 else stacked

    jax.device_put_replicated = device_put_replicated


def config(args) -> train.TrainConfig:
    return train.TrainConfig(env=args.env, num_envs=args.num_envs, unroll_length=1, updates_per_iteration=args.updates,
                             num_iterations=args.iterations, warmup_steps=0, replay_capacity=args.replay,
                             sac=sac.SACConfig(batch_size=args.batch))


def ours(args, cfg: train.TrainConfig):
    trainer = train.make_trainer(cfg)
    iteration = jax.jit(trainer.iteration, donate_argnums=0)
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    for _ in range(2):  # compile, and fill enough of the buffer to sample from
        state, m = iteration(state)
    jax.block_until_ready(m)
    start = time.perf_counter()
    for _ in range(args.iterations):
        state, m = iteration(state)
    jax.block_until_ready(m)
    sec = time.perf_counter() - start
    return dict(env_steps_per_s=args.iterations * args.num_envs / sec,
                updates_per_s=args.iterations * args.updates / sec)


def brax_sac(args, epochs: int = 3):
    """brax's `sac.train` in one call of `epochs` training epochs of `--iterations` env steps of
    all envs each, rated by brax's own `training/sps` (it times each epoch alone, evaluation
    excluded); the first epoch holds the compile, so the rate is the mean of the others."""
    _shim_device_put_replicated()
    from brax.training.agents.sac import networks as brax_networks
    from brax.training.agents.sac import train as brax_train

    env = envs.make(args.env)
    sps = []
    brax_train.train(env, num_timesteps=args.batch + epochs * args.iterations * args.num_envs,
                     episode_length=env.episode_length, num_envs=args.num_envs, batch_size=args.batch,
                     grad_updates_per_step=args.updates, num_evals=epochs + 1, num_eval_envs=1,
                     min_replay_size=args.batch, max_replay_size=args.replay, learning_rate=3e-4,
                     discounting=0.99, seed=0,
                     network_factory=functools.partial(brax_networks.make_sac_networks,
                                                       q_network_layer_norm=True),  # as ours
                     progress_fn=lambda step, metrics: sps.append(float(metrics.get("training/sps", 0.0))))
    timed = sps[2:]  # sps[0]: the evaluation before training; sps[1]: the epoch that compiled
    if not timed:
        raise RuntimeError(f"brax reported {len(sps)} progress calls; expected {epochs + 1}")
    env_steps_per_s = sum(timed) / len(timed)
    return dict(env_steps_per_s=env_steps_per_s, updates_per_s=env_steps_per_s * args.updates / args.num_envs)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="cartpole_swingup", choices=envs.names())
    p.add_argument("--num-envs", type=cli.positive_int, default=256)
    p.add_argument("--updates", type=cli.positive_int, default=32, help="gradient steps per env step of all envs")
    p.add_argument("--batch", type=cli.positive_int, default=1024)
    p.add_argument("--iterations", type=cli.positive_int, default=200)
    p.add_argument("--replay", type=cli.positive_int, default=1_000_000)
    p.add_argument("--out", type=cli.output_file, default="benchmarks/results/sac_throughput.json")
    args = p.parse_args(argv)
    try:
        cfg = config(args)  # before either trainer runs
    except ValueError as e:
        p.error(str(e))
    device = jax.devices()[0].device_kind
    print(f"device: {device}; {args.env}, {args.num_envs} envs, batch {args.batch}, {args.updates} updates/step",
          flush=True)
    rows = {"gwil_jax": ours(args, cfg)}
    print(f"gwil_jax: {rows['gwil_jax']['env_steps_per_s']:.0f} env steps/s", flush=True)
    rows["brax"] = brax_sac(args)
    print("| trainer | env steps/s | updates/s |\n|---|---|---|")
    for name, r in rows.items():
        print(f"| {name} | {r['env_steps_per_s']:.0f} | {r['updates_per_s']:.0f} |")
    ratio = rows["gwil_jax"]["env_steps_per_s"] / rows["brax"]["env_steps_per_s"]
    print(f"ratio ours / brax: {ratio:.2f}")
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(dict(device=device, args=vars(args), rows=rows, ratio=ratio), f, indent=1)


if __name__ == "__main__":
    main()
