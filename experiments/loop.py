"""The training loop the maze experiments share, their command-line split, and the reading of
metrics logs that the scripts over shipped logs share.

`train` runs compiled GWIL iterations of seed-stacked state (`gwil_jax.run.compiled`'s), logs
`gwil_jax.run`'s rows (every iteration: training metrics as means over seeds; evaluations also per
seed) and evaluates the deterministic policies every few iterations with the main job's keys.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from typing import Callable, Optional, Tuple

import jax
import numpy as np

from gwil_jax import cli, policy, run


def split_argv(argv: list) -> tuple:
    """(the script's own flags, the main job's: those after `--`)."""
    return (argv[:argv.index("--")], argv[argv.index("--") + 1:]) if "--" in argv else (argv, [])


def read_logs(parser, paths: list) -> dict:
    """{name: rows} of main-job metrics logs (`cli.read_log`'s rows, in iteration order), each
    named by its file name, or by its path as given where two share one (runs/*/metrics.jsonl); a
    missing file, one that is not such a log, or one without rows ends in `parser.error`: one
    line, exit 2, before anything is written."""
    if not paths:
        parser.error("no metrics logs given or found")
    names = [os.path.basename(path) for path in paths]
    logs = {}
    for path, name in zip(paths, names):
        if not os.path.isfile(path):
            parser.error(f"log not found: {path}")
        try:
            rows, _ = cli.read_log(path)
        except (cli.UsageError, UnicodeDecodeError) as e:
            parser.error(f"{path} is not a gwil_jax.run metrics log: {e}")
        if not rows:
            parser.error(f"{path} holds no gwil_jax.run metrics rows")
        logs[name if names.count(name) == 1 else path] = rows
    return logs


def seed_policies(run_dir: str) -> Tuple[dict, list]:
    """(config.json's fields, the deterministic policy of each seed: `gwil_jax.policy.load`'s) of a
    `gwil_jax.run` directory, or of a `gwil_jax.train_expert` one (one seed); FileNotFoundError or
    ValueError, one line saying why, for a directory that is not such a run."""
    first = policy.load(run_dir)  # reads config.json and the policies, and says what is wrong with them
    with open(os.path.join(run_dir, "config.json")) as f:
        cfg = json.load(f)
    return cfg, [first] + [policy.load(run_dir, s) for s in range(1, int(cfg.get("seeds", 1)))]


def run_policies(parser, run_dir: str, task: Optional[str] = None) -> Tuple[dict, list]:
    """`seed_policies(run_dir)`; a directory that is not a run, or (with `task`) whose agent acts
    in another task, ends in `parser.error`: one line, exit 2."""
    try:
        cfg, acts = seed_policies(run_dir)
    except (OSError, ValueError) as e:
        parser.error(str(e))
    if task is not None and acts[0].env_name != task:
        parser.error(f"{run_dir} trained {acts[0].env_name}, not {task}")
    return cfg, acts


def write_result(path: str, table: dict) -> None:
    """Write a script's JSON result `table` to `path` (its folder made if missing) and say so."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        json.dump(table, f, indent=1)
    print(f"wrote {path}")


def main_job_config(parser, argv: list, iterations: int):
    """(args, config, demo path) of the main job's flags `argv`, the config recording `iterations`
    as its num_iterations (the compiled step does not depend on them); bad flags end in
    `parser.error`: one line, exit 2."""
    try:
        args = run.parse(argv)
        cfg = dataclasses.replace(run.config_from(args), num_iterations=iterations)
        return args, cfg, run.demo_path_of(cfg, args)
    except (cli.UsageError, ValueError) as e:
        parser.error(str(e))


def save_policies(out_dir: str, cfg, args, state) -> None:
    """Write config.json and the seeds' policies of `state` into `out_dir` (made if missing): a
    policy directory for `gwil_jax.policy.load` and `experiments/maze_paths.py`."""
    os.makedirs(out_dir, exist_ok=True)
    cli.write_config(out_dir, run.config_json(cfg, args))
    policy.save(out_dir, state.agent.actor)


def train_and_save(out_dir: str, cfg, args, compiled: tuple, iterations: int, eval_every: int,
                   on_eval: Callable) -> None:
    """Make `out_dir` (it must not exist), train `args.seeds` seeds from the main job's keys with
    `compiled` (`run.compiled`'s init, iteration, evaluate) for `iterations`, evaluating after the
    first too, and write metrics.jsonl, then config.json and the policies there."""
    init, iteration, evaluate = compiled
    os.makedirs(out_dir)
    state = init(run.seed_keys(args.seed, args.seeds))
    eval_key = jax.random.PRNGKey(args.seed + 1)  # the main job's evaluation keys
    with open(os.path.join(out_dir, "metrics.jsonl"), "w") as log:
        state = train(iteration, evaluate, state, iterations, eval_every, eval_key, log, time.time(),
                      first_eval=True, on_eval=on_eval)
    save_policies(out_dir, cfg, args, state)


def train(iteration, evaluate, state, iterations: int, eval_every: int, eval_key, log, t0: float, *,
          fields: Optional[dict] = None, first_eval: bool = False, on_eval: Optional[Callable] = None,
          label: str = ""):
    """`iterations` compiled iterations of seed-stacked `state`; returns the state after them.

    Evaluates after every `eval_every`-th iteration, the last, and the first if `first_eval`, with
    the keys split from `fold_in(eval_key, i)`, i counting from 1 in this call. A row has `fields`
    first, then `run.train_fields`, `run.eval_fields` where evaluated, and what
    `on_eval(i, state, row) -> state` adds to it (it may also change the state); it goes to `log`
    (a text file, one JSON row per line). `seconds` counts from `t0`; `label` starts printed lines.
    """
    seeds = np.asarray(state.iteration).shape[0]
    for i in range(1, iterations + 1):
        t_iter = time.time()
        state, metrics = iteration(state)
        row = {**(fields or {}),
               **run.train_fields(state, jax.device_get(metrics), time.time() - t0, time.time() - t_iter)}
        if i % eval_every == 0 or i == iterations or (first_eval and i == 1):
            keys = jax.random.split(jax.random.fold_in(eval_key, i), seeds)
            row.update(run.eval_fields(jax.device_get(evaluate(state, keys))))
            print(f"{label}{row['iteration']:4d} ({row['seconds']:.0f} s): gw2={row['gw2']:.4f} "
                  f"eval gw2={np.round(row['eval/gw2_per_seed'], 4).tolist()} "
                  f"goal={row['eval/terminated_per_seed']}", flush=True)
            if on_eval is not None:
                state = on_eval(i, state, row)
        log.write(json.dumps(row) + "\n")
        log.flush()
    return state
