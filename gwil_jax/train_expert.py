"""Train a SAC expert on a task's true reward, then record its demonstration.

    python -m gwil_jax.train_expert --env cartpole_swingup              # preset by device
    python -m gwil_jax.train_expert --run-dir runs/cp --resume          # the run's own settings

Writes into `--run-dir`: config.json, metrics.jsonl, orbax checkpoints; at the end one
deterministic episode (1000 steps, or until the task ends it) to
`experiments/demos/<env>.npz` (or `--demo-out`).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import sys
import time
from importlib import metadata

import jax

import envs
from gwil_jax import checkpoint, cli, demos, policy, sac, train

PRESETS = {
    # A smoke-sized run that finishes in minutes on 2 CPU cores (it will not make an expert).
    "cpu": dict(num_envs=16, unroll_length=1, updates_per_iteration=4, num_iterations=200, warmup_steps=512,
                replay_capacity=100_000, sac=sac.SACConfig(batch_size=128)),
    "gpu": dict(num_envs=256, unroll_length=1, updates_per_iteration=32, num_iterations=6000, warmup_steps=8192,
                replay_capacity=1_000_000,
                sac=sac.SACConfig(batch_size=1024, actor_lr=1e-3, critic_lr=1e-3, alpha_lr=1e-3)),
}
# Per-task changes to any preset. The pendulum's reward is sparse (within 8 degrees of upright):
# holding each action for 4 steps makes random exploration pump energy (as MuJoCo Playground does).
# Its expert trains from dm_control's random angles, but its demonstration starts hanging down.
# The mazes' experts learn from the dense corridor-progress reward (the sparse one is the test).
TASK_DEFAULTS = {"pendulum_swingup": dict(action_repeat=4, demo_env_kwargs=(("start", "down"),)),
                 "point_mass_maze": dict(env_kwargs=(("reward", "dense"),)),
                 "point_mass_maze_reflected": dict(env_kwargs=(("reward", "dense"),))}


@functools.lru_cache(maxsize=8)
def compiled(cfg: train.TrainConfig):
    """A trainer and its jitted functions, shared by every run of the same config in a process."""
    trainer = train.make_trainer(cfg)
    # init is jitted too: its outputs are then distinct buffers (an auto-reset state shares
    # arrays with its first state), which the donating iteration needs.
    return (trainer, jax.jit(trainer.init), jax.jit(trainer.iteration, donate_argnums=0),
            jax.jit(trainer.evaluate), jax.jit(trainer.record))


def _versions():
    out = {}
    for pkg in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "brax", "flax", "optax"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    return out


def parse(argv):
    p = argparse.ArgumentParser(prog="python -m gwil_jax.train_expert", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", help=f"task name: {', '.join(envs.names())}")
    p.add_argument("--preset", choices=sorted(PRESETS), help="default: gpu if a GPU is present, else cpu")
    p.add_argument("--iterations", type=int, help="override the preset's number of iterations")
    p.add_argument("--num-envs", type=int)
    p.add_argument("--updates-per-iteration", type=int)
    p.add_argument("--episode-length", type=int, help="default: the task's (1000)")
    p.add_argument("--action-repeat", type=int, help="task steps per policy step (default: per task, else 1)")
    p.add_argument("--minutes", type=cli.positive_float,
                   help="stop training after this wall-clock budget (counted across resumes)")
    cli.add_sac_flags(p)
    p.add_argument("--seed", type=int, help="default 0")
    p.add_argument("--eval-every", type=cli.positive_int, help="iterations between evaluations (default 200)")
    p.add_argument("--checkpoint-every", type=cli.positive_int, help="iterations between checkpoints (default 500)")
    p.add_argument("--run-dir", help="default: runs/expert-<env>-<timestamp>")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --run-dir from its checkpoint; a flag left out takes the run's value "
                        "(its config.json), and one passed must agree with it, but for --iterations, --minutes, "
                        "the schedules and the demo's flags")
    p.add_argument("--demo-out", help="default: the repository's experiments/demos/<env>.npz")
    p.add_argument("--no-demo", action="store_true", default=None, help="do not record a demonstration")
    return cli.with_run_fields(p.parse_args(argv), RUN_FIELDS)


# config.json's fields beside TrainConfig's, and a new run's values of them.
RUN_FIELDS = dict(seed=0, minutes=None, eval_every=200, checkpoint_every=500, preset=cli.device_preset,
                  demo_out=None, no_demo=False)


def config_from(args) -> train.TrainConfig:
    """The run's config: the preset's with the task's defaults over it, then the flags given.
    Resumed (`args.stored`: its config.json), the run's own config, then the flags given, which
    `cli.check_run_dir` then refuses where they differ from it; `--env` may be left out then."""
    env = args.env if args.env is not None else (args.stored or {}).get("env")
    if env is None:
        raise cli.UsageError("pass --env TASK, the task to train on")
    if env not in envs.names():
        raise cli.UsageError(f"unknown task {env!r}; known tasks: {', '.join(envs.names())}")
    if args.stored is not None:
        kw = cli.resumed_fields(train.TrainConfig, args)
    else:
        kw = dict(PRESETS[args.preset], **TASK_DEFAULTS.get(env, {}))
    kw["env"] = env
    for flag, field in (("iterations", "num_iterations"), ("num_envs", "num_envs"),
                        ("updates_per_iteration", "updates_per_iteration"), ("episode_length", "episode_length"),
                        ("action_repeat", "action_repeat")):
        if getattr(args, flag) is not None:
            kw[field] = getattr(args, flag)
    try:
        kw["sac"] = dataclasses.replace(kw["sac"], **cli.sac_overrides(args))
        return train.TrainConfig(**kw)
    except ValueError as e:
        raise cli.UsageError(str(e)) from None


def run(args) -> dict:
    cfg = config_from(args)
    run_dir = cli.run_dir_of(args.run_dir, f"expert-{cfg.env}", args.resume)
    cfg_json = cli.run_config_json(cfg, args, RUN_FIELDS)
    cli.check_run_dir(run_dir, cfg_json, args.stored, cli.resume_defaults(train.TrainConfig(), cfg_json, RUN_FIELDS))
    demo_out = None if args.no_demo else args.demo_out or demos.shipped(cfg.env)
    if demo_out is not None:
        cli.check_creatable(demo_out, "the demo")
    cli.write_config(run_dir, cfg_json)

    from tqdm import tqdm

    trainer, init, iteration, evaluate, record = compiled(cfg)
    state = init(jax.random.PRNGKey(args.seed))
    mgr = checkpoint.manager(os.path.join(run_dir, "checkpoints"))
    if args.resume:
        state = cli.resumed_state(mgr, state, run_dir)
    start_iter = int(state.iteration)
    eval_key = jax.random.PRNGKey(args.seed + 10_000)
    log_path = os.path.join(run_dir, cli.LOG_FILE)
    rows = cli.resume_log(run_dir, start_iter) if args.resume else []
    t0, scores = time.time() - (rows[-1]["seconds"] if rows else 0.0), None  # seconds count across resumes
    log = open(log_path, "a")
    bar = tqdm(range(start_iter, cfg.num_iterations), initial=start_iter, total=cfg.num_iterations,
               desc=cfg.env, file=sys.stderr, disable=None)
    with cli.StopRequest() as stop:  # Ctrl-C ends the run as a spent budget does
        for i in bar:
            state, metrics = iteration(state)
            done = i + 1
            if done % args.eval_every == 0 or done == cfg.num_iterations:
                scores = {k: float(v) for k, v in evaluate(state, jax.random.fold_in(eval_key, done)).items()}
                row = {"iteration": done, "env_steps": int(state.env_steps), "seconds": time.time() - t0,
                       **scores, **{k: float(v) for k, v in metrics.items()}}
                log.write(json.dumps(row) + "\n"), log.flush()
                cli.report(bar, done, row["seconds"], ret=f"{scores['eval/return']:.1f}",
                           steps=str(int(state.env_steps)))
            if done % args.checkpoint_every == 0:
                policy.save(run_dir, state.agent.actor)  # as the main job does: a killed run's policy loads
                checkpoint.save(mgr, done, state)
            if stop.requested or args.minutes is not None and time.time() - t0 > 60 * args.minutes:
                break
    bar.close()
    checkpoint.save(mgr, int(state.iteration), state)
    policy.save(run_dir, state.agent.actor)  # the expert's actor alone, to re-record a demo from
    wall = time.time() - t0  # this run and the ones it resumed
    if scores is None:
        scores = {k: float(v) for k, v in evaluate(state, eval_key).items()}
    summary = {"env": cfg.env, "eval_return": scores["eval/return"], "eval_terminated": scores["eval/terminated"],
               "iterations": int(state.iteration),
               "env_steps": int(state.env_steps), "train_seconds": wall, "run_dir": run_dir,
               "interrupted": stop.requested}
    if demo_out is not None and not stop.requested:  # no demo from an expert stopped by hand
        ep = jax.device_get(record(state, jax.random.PRNGKey(args.seed + 20_000)))
        n = int(ep["valid"].sum())
        meta = {"env": cfg.env, "return": float(ep["reward"][:n].sum()), "seed": args.seed,
                "training_env_steps": int(state.env_steps), "training_iterations": int(state.iteration),
                "wall_clock_s": wall, "device": jax.devices()[0].device_kind, "versions": _versions(),
                "config": json.loads(cfg_json)}
        demos.save(demo_out, demos.Demo(ep["obs"][:n], ep["action"][:n], ep["reward"][:n], meta))
        summary.update(demo=demo_out, demo_return=meta["return"], demo_steps=n)
    print(json.dumps(summary))
    if stop.requested:
        sys.exit(130)  # a shell's status for a command ended by Ctrl-C
    return summary


main = cli.main(lambda argv: run(parse(argv)), errors=(demos.DemoError,))


if __name__ == "__main__":
    main()
