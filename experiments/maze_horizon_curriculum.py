"""Does a longer horizon pull a maze policy that stops short on to the goal?

Over 300-step episodes GW² on the maze's positions ranks paths that stop short of the goal below
paths that arrive; over 400 steps it ranks every path that arrives first, but SAC trained at 400
steps from scratch stays near the start (experiments/README.md, the maze). This trains a
`gwil_jax.run` config at its own horizon for `--iterations` iterations, then goes on at
`--then-episode-length` for `--then-iterations` more with the same SAC state (networks,
optimisers, temperature) and a fresh replay buffer and reward statistics (the rewards of the
first horizon's episodes are not the second's). Flags after `--` are the main job's.

    python experiments/maze_horizon_curriculum.py --iterations 250 --then-episode-length 400 \\
        --then-iterations 150 --out-dir runs/curriculum -- --pair maze_reflected --seeds 2 --seed 8 \\
        --measure mixed --expert-obs-dims 2,3 --agent-obs-dims 2,3

Writes OUT_DIR/first and OUT_DIR/then, each a policy directory for `gwil_jax.policy.load` and
`experiments/maze_paths.py`, and OUT_DIR/metrics.jsonl (`gwil_jax.run`'s rows, every iteration of
both phases, with `phase` and `horizon`: that phase's episode length).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import jax
import jax.numpy as jnp

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from experiments.loop import main_job_config, save_policies, split_argv, train  # noqa: E402
from gwil_jax import cli, demos, run  # noqa: E402


def curriculum(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    ours, theirs = split_argv(argv)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--iterations", type=cli.positive_int, required=True,
                   help="at the run config's own episode length")
    p.add_argument("--then-episode-length", type=cli.positive_int, required=True)
    p.add_argument("--then-iterations", type=cli.positive_int, required=True)
    p.add_argument("--eval-every", type=cli.positive_int, default=10)
    p.add_argument("--out-dir", required=True)
    a = p.parse_args(ours)
    if os.path.exists(a.out_dir):
        p.error(f"{a.out_dir} exists; choose another")
    args, first, demo_path = main_job_config(p, theirs, a.iterations)
    then = dataclasses.replace(first, episode_length=a.then_episode_length, num_iterations=a.then_iterations)
    # This loads the demo: a bad one stops here, before OUT_DIR is made.
    _, _, init, iteration, evaluate = run.compiled(first, demo_path, args.seeds)
    os.makedirs(a.out_dir)
    log = open(os.path.join(a.out_dir, "metrics.jsonl"), "w")
    eval_key = jax.random.PRNGKey(args.seed + 1)
    state = init(run.seed_keys(args.seed, args.seeds))
    t0 = time.time()
    state = train(iteration, evaluate, state, a.iterations, a.eval_every, eval_key, log, t0, label="first ",
                  fields={"phase": "first", "horizon": first.episode_length})
    save_policies(os.path.join(a.out_dir, "first"), first, args, state)

    _, _, _, iteration, evaluate = run.compiled(then, demo_path, args.seeds)
    # An empty buffer (replay.init's zeros, position and size 0) and no reward statistics.
    state = state.replace(buffer=jax.tree.map(jnp.zeros_like, state.buffer),
                          reward_moments=jnp.zeros_like(state.reward_moments))
    state = train(iteration, evaluate, state, a.then_iterations, a.eval_every, eval_key, log, t0, label="then ",
                  fields={"phase": "then", "horizon": then.episode_length})
    save_policies(os.path.join(a.out_dir, "then"), then, args, state)
    log.close()


main = cli.main(curriculum, errors=(demos.DemoError,))  # a bad demo or config: one line, exit 2

if __name__ == "__main__":
    main()
