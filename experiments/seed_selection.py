"""Does selecting seeds by GW² get more of them to the maze's goal than independent seeds?

In the maze SAC's seeds rarely find the goal (1 of 62 GPU seeds); those that do score the
lowest GW² under the mixed measure (0.0025 against 0.0080 for the closest that stops short,
experiments/README.md). This trains a `gwil_jax.run` config with `--seeds K` as the main job does,
and every `--select-every` iterations, after an evaluation, copies the seed whose deterministic
policy has the lowest evaluation GW² over the `--replace` seeds of highest GW²: their SAC state
(networks, optimisers, temperature), replay buffer and reward statistics. Each keeps its own
random key, so the copies explore apart. The choice uses the imitation objective only, never
the true reward. `--select-every 0` never selects: the control, identical up to the first
selection. Flags after `--` are the main job's.

    python experiments/seed_selection.py --iterations 200 --select-every 20 --out-dir runs/select \\
        -- --pair maze_reflected --preset cpu --measure mixed --seeds 4

Writes OUT_DIR/metrics.jsonl (`gwil_jax.run`'s rows, every iteration; a selection's row has
`copied`: for each seed, the seed it now is a copy of, itself if none), and OUT_DIR, a policy
directory for `gwil_jax.policy.load` and `experiments/maze_paths.py`.
"""

from __future__ import annotations

import argparse
import os
import sys

import jax
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from experiments.loop import main_job_config, split_argv, train_and_save  # noqa: E402
from gwil_jax import cli, demos, run  # noqa: E402


def copy_sources(gw2_per_seed, replace: int) -> np.ndarray:
    """(K,) for each seed the seed whose state it takes: the lowest-GW² seed for the `replace`
    seeds of highest GW² (never the best itself), itself for the others."""
    gw2 = np.asarray(gw2_per_seed)
    order = np.argsort(gw2, kind="stable")  # best first
    sources = np.arange(len(gw2))
    sources[order[::-1][:min(replace, len(gw2) - 1)]] = order[0]
    return sources


@jax.jit
def take_seeds(state, sources):
    """Seed-stacked `state` with seed i's leaves taken from seed sources[i], its key kept."""
    copied = jax.tree.map(lambda x: x[sources], state)
    return copied.replace(key=state.key)


def select(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    ours, theirs = split_argv(argv)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--iterations", type=cli.positive_int, required=True)
    p.add_argument("--eval-every", type=cli.positive_int, default=5)
    p.add_argument("--select-every", type=int, required=True,
                   help="a multiple of --eval-every; 0: never (the control)")
    p.add_argument("--replace", type=cli.positive_int, default=1, help="seeds overwritten at each selection")
    p.add_argument("--out-dir", required=True)
    a = p.parse_args(ours)
    if a.select_every < 0 or a.select_every % a.eval_every:
        p.error(f"--select-every must be 0 or a multiple of --eval-every ({a.eval_every}), got {a.select_every}")
    if os.path.exists(a.out_dir):
        p.error(f"{a.out_dir} exists; choose another")
    args, cfg, demo_path = main_job_config(p, theirs, a.iterations)
    if a.select_every and args.seeds < 2:
        p.error("selection needs --seeds 2 or more")
    _, _, init, iteration, evaluate = run.compiled(cfg, demo_path, args.seeds)  # a bad demo stops here

    def selection(i, state, row):
        if a.select_every and i % a.select_every == 0 and i < a.iterations:
            sources = copy_sources(row["eval/gw2_per_seed"], a.replace)
            row["copied"] = sources.tolist()
            print(f"     copied {row['copied']}", flush=True)
            return take_seeds(state, sources)
        return state

    train_and_save(a.out_dir, cfg, args, (init, iteration, evaluate), a.iterations, a.eval_every, selection)


main = cli.main(select, errors=(demos.DemoError,))  # a bad demo or config: one line, exit 2

if __name__ == "__main__":
    main()
