"""Env steps/s of `jit(vmap(step))` rolled with `lax.scan`, per task and batch size.

    python benchmarks/env_throughput.py                                  # GPU grid
    python benchmarks/env_throughput.py --tasks pendulum_swingup --batches 16 --steps 20  # CPU smoke
    python benchmarks/env_throughput.py --dm-control-only                # dm_control, one CPU core

Each measurement resets a batch, compiles a scan of `--steps` steps under random actions,
then times a second scan (median of `--repeats`). `--settings` picks the MJX model settings
(`default`: what `envs.make` uses; `shipped`: MuJoCo's 100 solver / 50 line-search iterations, as
dm_control ships its models; `few`: 4 / 8, `envs.FEW_ITERATIONS`). Where dm_control is
installed, its steps/s on one CPU core (the paper code's setting) are measured too and every
row gets the ratio. Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import jax

import envs
from gwil_jax import cli


# `--settings` → envs.make's keyword arguments (every task takes `settings`).
SETTINGS = {"default": {}, "shipped": {"settings": envs.AS_SHIPPED}, "few": {"settings": envs.FEW_ITERATIONS}}


def mjx_steps_per_s(env, batch, steps, repeats, key):
    reset = jax.jit(jax.vmap(env.reset))

    @jax.jit
    def rollout(state, key):
        def body(carry, k):
            action = jax.random.uniform(k, (batch, env.action_size), minval=-1.0, maxval=1.0)
            return jax.vmap(env.step)(carry, action), ()

        state, _ = jax.lax.scan(body, state, jax.random.split(key, steps))
        return state

    state = reset(jax.random.split(key, batch))
    for _ in range(2):  # compile (the reset state's pytree may differ in weak types) and warm up
        state = jax.block_until_ready(rollout(state, key))
    times = []
    for r in range(repeats):
        start = time.perf_counter()
        state = jax.block_until_ready(rollout(state, jax.random.fold_in(key, r)))
        times.append(time.perf_counter() - start)
    return batch * steps / statistics.median(times)


def dm_control_steps_per_s(name, steps=2000):
    """One dm_control environment in this process (MuJoCo steps on one core, as the paper's code)."""
    try:
        from dm_control import suite
    except ImportError:
        return None
    if not hasattr(suite, "load"):  # only the model files are present (e.g. carried to a GPU)
        return None
    import numpy as np

    env = suite.load(*envs.DM_CONTROL_NAMES[name], task_kwargs={"random": 0})
    spec = env.action_spec()
    rng = np.random.default_rng(0)
    env.reset()
    start = time.perf_counter()
    for _ in range(steps):
        if env.step(rng.uniform(spec.minimum, spec.maximum)).last():
            env.reset()
    return steps / (time.perf_counter() - start)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", default="pendulum_swingup,cartpole_swingup,cheetah_run,walker_walk,point_mass_maze")
    parser.add_argument("--batches", type=cli.positive_ints, default="256,1024,4096,16384")
    parser.add_argument("--steps", type=cli.positive_int, default=100, help="env steps per timed scan")
    parser.add_argument("--repeats", type=cli.positive_int, default=3)
    parser.add_argument("--settings", choices=sorted(SETTINGS), default="default")
    parser.add_argument("--dm-control-only", action="store_true")
    parser.add_argument("--out", type=cli.output_file, default="benchmarks/results/env_throughput.json")
    args = parser.parse_args(argv)
    tasks = args.tasks.split(",")
    unknown = sorted(set(tasks) - set(envs.names()))
    if unknown:
        parser.error(f"unknown tasks {unknown}; known: {envs.names()}")

    dmc = {t: dm_control_steps_per_s(t) for t in tasks if t in envs.DM_CONTROL_NAMES}
    device = jax.devices()[0].device_kind
    rows = []
    if not args.dm_control_only:
        print(f"device: {device} ({jax.default_backend()}), jax {jax.__version__}, settings={args.settings}")
        for task in tasks:
            env = envs.make(task, **SETTINGS[args.settings])
            for batch in args.batches:
                sps = mjx_steps_per_s(env, batch, args.steps, args.repeats, jax.random.PRNGKey(0))
                base = dmc.get(task)
                rows.append(dict(task=task, batch=batch, steps_per_s=sps, dm_control_steps_per_s=base,
                                 ratio_to_dm_control=None if base is None else sps / base))
                print(f"{task:26s} batch {batch:6d}: {sps/1e6:8.3f} M steps/s", flush=True)

    print("\n| task | batch | MJX M steps/s | dm_control steps/s (1 core) | ratio |\n|---|---|---|---|---|")
    for r in rows:
        ratio = "-" if r["ratio_to_dm_control"] is None else f"{r['ratio_to_dm_control']:.0f}×"
        base = "-" if r["dm_control_steps_per_s"] is None else f"{r['dm_control_steps_per_s']:.0f}"
        print(f"| {r['task']} | {r['batch']} | {r['steps_per_s']/1e6:.3f} | {base} | {ratio} |")
    for task, sps in dmc.items():
        if sps is not None and args.dm_control_only:
            print(f"| {task} | 1 | - | {sps:.0f} | - |")
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(dict(device=device, backend=jax.default_backend(), jax=jax.__version__, settings=args.settings,
                       dm_control_steps_per_s=dmc, rows=rows), f, indent=1)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
