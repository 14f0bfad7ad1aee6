"""The main job: GWIL end to end — an agent in one domain imitates one expert demo from another.

    python -m gwil_jax.run --pair pendulum_cartpole          # preset by device (cpu/gpu), PAIR_SETTINGS
    python -m gwil_jax.run --expert-env pendulum_swingup --agent-env cartpole_swingup  # the paper's settings
    python -m gwil_jax.run --run-dir runs/pc --resume                   # the run's own settings
    python -m gwil_jax.run --run-dir runs/pc --resume --iterations 200  # train on

Everything of a run lives in --run-dir: config.json, metrics.jsonl / metrics.csv, TensorBoard
events, learning-curve plots (curves.png), agent_vs_expert.mp4, orbax checkpoints, policy.msgpack
(`gwil_jax.policy.load`) and policy_best.msgpack / policy_best.json (each seed at its evaluation of
lowest objective, `load(..., best=True)`). `--seeds K` trains K agents at once (vmapped over the
seed axis); the summary's `seed_by_objective` names the one whose last evaluation has the lowest
objective, GW² to the demo plus any fused term (the video shows it), a choice made without the true
reward.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import csv
import dataclasses
import functools
import json
import os
import sys
import time
from typing import Callable, NamedTuple, Optional

import jax
import numpy as np

import envs
from gwil_jax import checkpoint, cli, demos, policy, sac, sharding, video
from gwil_jax.evaluate import jitted_task, mjx_episode
from gwil_jax.gwil import (AGENT_ONLY_SCOPES, EXPLORATION_NOISES, FEATURE_SCALES, FUSED_TERMS, MEASURES, STEP_REWARDS,
                           GWILConfig, make_gwil)

PAIRS = {
    "pendulum_cartpole": ("pendulum_swingup", "cartpole_swingup"),
    "maze_reflected": ("point_mass_maze", "point_mass_maze_reflected"),
    "cheetah_walker": ("cheetah_run", "walker_walk"),
}
# What a pair needs beyond the paper's settings (explicit flags still win). The maze compares
# states with the ramp measure and the demo's distance scale over 300-step episodes: the one
# variant found under which the expert's path cut short scores better the further it goes, and
# better than random actions past half way (experiments/README.md, "The maze"); with uniform
# mass over 1000 steps, stopping short anywhere scores worse than flailing. Its rewards also need
# more SAC updates per env step than the CPU preset's default gives.
#
# The cartpole compares its pole alone with the pendulum (cos, sin, angular velocity: its
# observation's dimensions 1, 2, 4), each feature in units of the demo's std and distances in the
# demo's scale; a start anchor prices a pole that hangs where the demo's stands; the cart's x is
# charged only on steps matched to the demo's upright rest, and a rest-pose term charges those
# steps' distance from the demo's rest pose. Plain GW on all dimensions let SAC park the cart
# or rest the pole hanging (median 74 at best in 10 minutes on one H100); these settings gave
# medians of 817 and 752 at best, 649 and 722 at the end, on two H100 runs of 5 seeds each
# (experiments/README.md, "pendulum_cartpole"). `--expert-env/--agent-env` runs the paper's.
PAIR_SETTINGS = {
    "maze_reflected": dict(state_only=True, measure="ramp", distance_scale="expert", episode_length=300),
    "pendulum_cartpole": dict(agent_obs_dims=(1, 2, 4), feature_scale="demo_std", distance_scale="expert",
                              start_anchor=19.0, agent_only_dims=(0,), agent_only_weight=2.0,
                              agent_only_scope="rest", rest_pose=3.0),
}
PRESETS = {
    # Minutes on 2 CPU cores: few episodes, GW on every 10th step (T = 100).
    "cpu": dict(num_envs=8, subsample=10, updates_per_iteration=128, num_iterations=80, num_eval_envs=4,
                replay_capacity=200_000, sac=sac.SACConfig(batch_size=256)),
    # One H100: 1000-step rollouts are latency-bound, so few episodes per iteration and many
    # updates (the SAC step, not the simulator, sets the pace).
    "gpu": dict(num_envs=64, subsample=4, updates_per_iteration=1024, num_iterations=400, num_eval_envs=16,
                replay_capacity=1_000_000, sac=sac.SACConfig(batch_size=1024)),
}

# Reached the goal on 2 CPU cores from iteration 190 (experiments/README.md); 128 updates per
# iteration did not.
_MAZE_CPU = dict(num_envs=4, subsample=4, updates_per_iteration=600, num_iterations=250)
PAIR_PRESETS = {
    # 1024 updates per iteration left the pole's swing-up half learnt in 10 minutes (512 at best).
    ("pendulum_cartpole", "gpu"): dict(updates_per_iteration=4096),
    ("maze_reflected", "cpu"): _MAZE_CPU,
    # The CPU preset (its replay and batch too), with more iterations for a GPU's pace (0.56-0.83 s
    # each on an H100, where 1 of 12 seeds reached the goal in 5 minutes); 16 episodes with 600
    # updates of batch 1024 reached none in 300 iterations (experiments/README.md).
    ("maze_reflected", "gpu"): dict(_MAZE_CPU, num_iterations=600, replay_capacity=PRESETS["cpu"]["replay_capacity"],
                                    sac=PRESETS["cpu"]["sac"]),
}


def preset_config(pair: Optional[str], preset: str) -> dict:
    """GWILConfig fields of a preset with a pair's own preset and settings over it (no flags)."""
    return {**PRESETS[preset], **PAIR_PRESETS.get((pair, preset), {}), **PAIR_SETTINGS.get(pair, {})}


def parse(argv):
    p = argparse.ArgumentParser(prog="python -m gwil_jax.run", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--pair", help=f"one of {', '.join(PAIRS)}")
    p.add_argument("--expert-env", help="expert task (instead of --pair)")
    p.add_argument("--agent-env", help="agent task (instead of --pair)")
    p.add_argument("--demo", help="expert demo: our .npz or the paper code's pickle; "
                                  "default: the shipped experiments/demos/<expert-env>.npz")
    p.add_argument("--preset", choices=sorted(PRESETS), help="default: gpu if a GPU is present, else cpu")
    p.add_argument("--iterations", type=int)
    p.add_argument("--num-envs", type=int, help="agent episodes per iteration")
    p.add_argument("--episode-length", type=int)
    p.add_argument("--subsample", type=int, help="GW on every k-th step")
    p.add_argument("--updates-per-iteration", type=int)
    p.add_argument("--solver", choices=["cg", "entropic"])
    p.add_argument("--solver-iters", type=int, help="GW outer (Frank-Wolfe) iterations (default 40)")
    p.add_argument("--sinkhorn-iters", type=int, help="Sinkhorn iterations per GW linear step (default 50)")
    p.add_argument("--gw-coarsen", type=int, help="solve GW on every k-th compared step, then refine (default 1)")
    p.add_argument("--gw-epsilon", type=float, help="the GW linear step's final entropic epsilon")
    p.add_argument("--gw-starts", type=int, help="solve GW from this many starting plans and keep the lowest "
                                                 "(default 1; periodic gaits have one local minimum per phase)")
    p.add_argument("--measure", choices=MEASURES, help="mass of each step in GW: uniform (the paper), ramp "
                                                         "(∝ step index: later steps weigh more) or mixed (their mean)")
    p.add_argument("--distance-scale", choices=["own", "expert"],
                   help="divide each trajectory's distances by its own max (the paper) or by the expert demo's")
    p.add_argument("--feature-scale", choices=FEATURE_SCALES,
                   help="divide each feature dimension of both sides by the demo's std along it (demo_std; the "
                        "two sides' features must correspond one to one, e.g. the pole's) or not (none, default)")
    p.add_argument("--expert-obs-dims", type=cli.index_tuple, metavar="I,J,…",
                   help="the expert observation dimensions GW compares (default: all)")
    p.add_argument("--agent-obs-dims", type=cli.index_tuple, metavar="I,J,…",
                   help="the agent observation dimensions GW compares (default: all); the maze's positions: 2,3")
    p.add_argument("--agent-only-dims", type=cli.index_tuple, metavar="I,J,…",
                   help="agent observation dimensions appended to its GW features with no counterpart in the "
                        "demo, so that GW prices any motion along them (the cartpole's cart x: 0; default: none)")
    p.add_argument("--agent-only-weight", type=float, metavar="W",
                   help="what --agent-only-dims are multiplied by, in their own units (default 1)")
    p.add_argument("--agent-only-scope", choices=AGENT_ONLY_SCOPES,
                   help="where --agent-only-dims enter: GW's distances (gw, default; the start anchor's too), "
                        "the start anchor's distances from the first step alone (anchor; needs --start-anchor), "
                        "or a term charging their distance from the first step on steps matched to the demo's "
                        "rest alone (rest)")
    p.add_argument("--rest-tolerance", type=float, metavar="D",
                   help="under --agent-only-scope rest and --rest-pose, the demo's rest: its steps within D of its "
                        "last one, in its distance matrix's units (max 1; default 0.05)")
    p.add_argument("--rest-pose", type=float, metavar="W",
                   help="weight of a fused term charging each agent step matched to the demo's rest its squared "
                        "distance from it in the shared features (needs --feature-scale demo_std; default 0: off)")
    p.add_argument("--state-only", action=argparse.BooleanOptionalAction,
                   help="compare states only (default: state-action, except where the pair's settings say)")
    p.add_argument("--step-reward", choices=STEP_REWARDS,
                   help="a step's pseudo-reward: its mean squared distortion (default; every step costs alike "
                        "whatever the episode's length), its share of -GW² (the paper's: Σ_j r_j = -GW²), or "
                        "the episode's whole objective, -GW² (plus any fused term), paid alike to each of its steps")
    p.add_argument("--normalize", choices=["buffer", "batch", "none"],
                   help="divide pseudo-rewards by the std of all inserted so far (default) or of the batch, "
                        "or not at all; never centred unless --center-rewards")
    p.add_argument("--center-rewards", action=argparse.BooleanOptionalAction,
                   help="subtract the same statistics' mean too: the paper code's z-score (default: off; for tasks "
                        "that never end early, since steps better than the mean then pay > 0 and ending loses them)")
    p.add_argument("--external-reward-weight", type=float, help="weight of the agent task's own reward")
    p.add_argument("--observe-time", action=argparse.BooleanOptionalAction,
                   help="SAC also observes the episode's elapsed fraction t / T (GW's features do not)")
    p.add_argument("--time-feature", type=float, metavar="W",
                   help="elapsed time as one more GW feature of both trajectories: a whole episode spans W × "
                        "the demo's largest feature distance (default 0: off)")
    p.add_argument("--time-alignment", type=float, metavar="W",
                   help="add W × a time-alignment cost to each GW problem (fused GW: matching steps at different "
                        "elapsed fractions of their trajectories costs; a time reversal pays about W/3; "
                        "default 0: off)")
    p.add_argument("--start-anchor", type=float, metavar="W",
                   help="add W × a start anchor to each GW problem (fused GW: matching steps at different "
                        "distances from their own trajectory's first step costs; default 0: off)")
    p.add_argument("--exploration-noise", choices=EXPLORATION_NOISES,
                   help="the draws behind SAC's sampled actions in training episodes: independent per step (white, "
                        "default) or correlated in time with a 1/f spectrum (pink, Eberhard et al. 2023)")
    p.add_argument("--demo-curriculum", type=int, metavar="N",
                   help="GW compares the first share of the demo and of each episode, growing linearly from "
                        "--demo-curriculum-start to all of it over N iterations (the rest of each episode gets no "
                        "reward; evaluations compare whole episodes; default 0: off)")
    p.add_argument("--demo-curriculum-start", type=float, metavar="F",
                   help="the share that --demo-curriculum starts from (default 0.25)")
    p.add_argument("--travel-feature", type=float, metavar="W",
                   help="the runners' distance travelled along x as one more GW feature of both trajectories: "
                        "the demo's travel spans W × its largest feature distance (cheetah_walker; default 0: off)")
    cli.add_sac_flags(p)  # the paper's code: --hidden 1024,1024 --lr 1e-4 --init-alpha 0.1
    p.add_argument("--seeds", type=int, help="independent agents trained together (vmapped; default 1)")
    p.add_argument("--seed", type=int,
                   help="agent i of --seeds K trains from split(PRNGKey(seed), K)[i], the same key whatever K; "
                        "agent 1 of --seed 3 is not agent 0 of --seed 4 (default 0)")
    p.add_argument("--devices", type=int, help="local devices to use (default: all); seeds are split over them "
                                               "when they divide evenly, else the episodes and SAC batches")
    p.add_argument("--minutes", type=cli.positive_float,
                   help="wall-clock budget of training (counted across resumes): "
                        "stop after the last iteration and evaluation that fit it")
    p.add_argument("--eval-every", type=cli.positive_int, help="iterations between evaluations (default 5)")
    p.add_argument("--checkpoint-every", type=cli.positive_int, help="iterations between checkpoints (default 10)")
    p.add_argument("--checkpoint-replay", action=argparse.BooleanOptionalAction,
                   help="write the replay buffer into checkpoints (default); --no-checkpoint-replay keeps them "
                        "small (networks, optimisers, reward statistics: a few MB, not a GB), and a run resumed "
                        "from one refills its buffer from then on")
    p.add_argument("--run-dir", help="default: runs/<pair>-<timestamp>")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --run-dir from its last checkpoint; a flag left out takes the run's "
                        "value (its config.json), and one passed must agree with it, but for --iterations, "
                        "--minutes, --eval-every, --checkpoint-every and --[no-]checkpoint-replay")
    p.add_argument("--no-video", action="store_true", help="skip the MP4 of the agent beside the expert")
    return with_run_fields(p.parse_args(argv))


# config.json's fields beside GWILConfig's (`config_json`), and a new run's values of them.
RUN_FIELDS = dict(seeds=1, seed=0, minutes=None, eval_every=5, checkpoint_every=10, checkpoint_replay=True,
                  demo=None, preset=cli.device_preset)


def with_run_fields(args):
    """`args` with each run field (`RUN_FIELDS`) it was not given: a resumed run's own (the
    settings of `--resume --run-dir DIR` alone; `args.stored` is its config.json), else a new
    run's. A shipped demo stays unnamed, so that it is found from any working directory."""
    given_demo = args.demo
    args = cli.with_run_fields(args, RUN_FIELDS)
    if given_demo is None and args.demo == demos.shipped_name((args.stored or {}).get("expert_env")):
        args.demo = None
    return args


def config_from(args) -> GWILConfig:
    """The run's config: the preset's with the pair's own over it, then the flags given. Resumed
    (`args.stored`: its config.json), the run's own config, then the flags given, which
    `cli.check_run_dir` then refuses where they differ from it; `--pair` or `--expert-env/--agent-env`
    may be left out then."""
    if args.pair is not None and (args.expert_env or args.agent_env):
        raise cli.UsageError("pass --pair, or --expert-env with --agent-env, not both")
    if args.pair is not None:
        if args.pair not in PAIRS:
            raise cli.UsageError(f"unknown pair {args.pair!r}; known pairs: {', '.join(PAIRS)}")
        expert_env, agent_env = PAIRS[args.pair]
    elif args.expert_env and args.agent_env:
        expert_env, agent_env = args.expert_env, args.agent_env
    elif args.stored is not None and not (args.expert_env or args.agent_env):
        expert_env, agent_env = args.stored.get("expert_env"), args.stored.get("agent_env")
    else:
        raise cli.UsageError("pass --pair, or both --expert-env and --agent-env")
    for name in (expert_env, agent_env):
        if name not in envs.names():
            raise cli.UsageError(f"unknown task {name!r}; known tasks: {', '.join(envs.names())}")
    if args.seeds < 1:
        raise cli.UsageError(f"--seeds must be at least 1, got {args.seeds}")
    if args.stored is not None:
        kw = cli.resumed_fields(GWILConfig, args)
    else:
        kw = preset_config(args.pair, args.preset)
    kw.update(expert_env=expert_env, agent_env=agent_env)
    for flag, field in (("iterations", "num_iterations"), ("num_envs", "num_envs"), ("subsample", "subsample"),
                        ("state_only", "state_only"), ("expert_obs_dims", "expert_obs_dims"),
                        ("agent_obs_dims", "agent_obs_dims"), ("agent_only_dims", "agent_only_dims"),
                        ("agent_only_weight", "agent_only_weight"), ("agent_only_scope", "agent_only_scope"),
                        ("rest_tolerance", "rest_tolerance"), ("rest_pose", "rest_pose"),
                        ("episode_length", "episode_length"), ("updates_per_iteration", "updates_per_iteration"),
                        ("solver", "solver"), ("step_reward", "step_reward"), ("normalize", "normalize"),
                        ("center_rewards", "center_rewards"),
                        ("measure", "measure"), ("distance_scale", "distance_scale"),
                        ("feature_scale", "feature_scale"),
                        ("external_reward_weight", "external_reward_weight"), ("observe_time", "observe_time"),
                        ("time_feature", "time_feature"), ("time_alignment", "time_alignment"),
                        ("start_anchor", "start_anchor"), ("travel_feature", "travel_feature"),
                        ("exploration_noise", "exploration_noise"), ("demo_curriculum", "demo_curriculum"),
                        ("demo_curriculum_start", "demo_curriculum_start"),
                        ("gw_coarsen", "gw_coarsen"),
                        ("gw_epsilon", "gw_epsilon"), ("gw_starts", "gw_starts"), ("solver_iters", "solver_iters"),
                        ("sinkhorn_iters", "sinkhorn_iters")):
        if getattr(args, flag) is not None:
            kw[field] = getattr(args, flag)
    try:
        kw["sac"] = dataclasses.replace(kw["sac"], **cli.sac_overrides(args))
        return GWILConfig(**kw)
    except ValueError as e:
        raise cli.UsageError(str(e)) from None


def seed_keys(seed: int, seeds: int) -> jax.Array:
    """(seeds, 2) uint32 PRNG keys of the agents of `--seed seed --seeds seeds`: agent i trains from
    `split(PRNGKey(seed), seeds)[i]`. Under jax's default threefry (`jax_threefry_partitionable`)
    that key does not depend on `seeds`, so agent i of `--seed 3 --seeds 4` is agent i of `--seed 3
    --seeds 2`; its agent 1 is not agent 0 of `--seed 4`, a key of its own."""
    return jax.random.split(jax.random.PRNGKey(seed), seeds)


@functools.lru_cache(maxsize=4)
def compiled(cfg: GWILConfig, demo_path: str, seeds: int = 1, devices: Optional[int] = None,
             extra_reward: Optional[Callable] = None):
    """The GWIL functions of a config, jitted and vmapped over seeds, laid out on `devices`
    (`extra_reward`: `make_gwil`'s)."""
    try:
        layout = sharding.plan(devices, seeds, cfg.num_envs, cfg.num_eval_envs, cfg.sac.batch_size)
    except ValueError as e:
        raise cli.UsageError(str(e)) from None
    demo = demos.load(demo_path)
    try:
        g = make_gwil(cfg, demo, split_batch=layout.split_batch(), extra_reward=extra_reward)
    except ValueError as e:
        raise cli.UsageError(f"{demo_path}: {e}") from None
    return g, layout, layout.jit(jax.vmap(g.init)), layout.jit(jax.vmap(g.iteration)), layout.jit(jax.vmap(g.evaluate))


def _plot(rows, run_dir):
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib is not installed: no plots (pip install matplotlib)", file=sys.stderr)
        return
    evals = [r for r in rows if "eval/true_return" in r]
    fig, axes = plt.subplots(2, 2, figsize=(10, 7))
    for col, x in enumerate(("env_steps", "seconds")):
        axes[0, col].plot([r[x] for r in rows], [r["gw2"] for r in rows])
        axes[0, col].set(xlabel=x, ylabel="GW² (training episodes)", yscale="log")
        axes[1, col].plot([r[x] for r in evals], [r["eval/true_return"] for r in evals], marker="o")
        axes[1, col].set(xlabel=x, ylabel="true return (deterministic)")
    fig.tight_layout()
    fig.savefig(os.path.join(run_dir, "curves.png"), dpi=100)
    plt.close(fig)


def _video(run_dir: str, cfg: GWILConfig, demo_path: str, seed: int = 0) -> None:
    """agent_vs_expert.mp4: one deterministic episode of `seed` beside the demonstration."""
    env, expert = jitted_task(cfg.agent_env)[0], envs.make(cfg.expert_env)
    try:
        video.check_renderer(env)  # before the agent's episode, which compiles for tens of seconds
        qpos = mjx_episode(policy.load(run_dir, seed), cfg.agent_env, jax.random.PRNGKey(0), cfg.episode_length).qpos
        path = video.agent_beside_expert(os.path.join(run_dir, "agent_vs_expert.mp4"), env, qpos, expert,
                                         demos.load(demo_path).obs)
        print(f"video: {path}", file=sys.stderr)
    except video.VideoUnavailable as e:
        print(f"no video: {e}", file=sys.stderr)


def demo_path_of(cfg: GWILConfig, args) -> str:
    """The demo a run imitates: `--demo`, else the one shipped for the expert task (UsageError if none)."""
    demo_path = args.demo or demos.shipped(cfg.expert_env)
    if args.demo is None and not os.path.isfile(demo_path):
        if not os.path.isdir(os.path.dirname(demo_path)):  # `pip install .` copies the package alone
            raise cli.UsageError(f"the shipped demos are not beside this gwil_jax ({os.path.dirname(demo_path)}): "
                                 "install it from a checkout with pip install -e, or pass --demo PATH")
        raise cli.UsageError(f"no demo of {cfg.expert_env} ships with gwil_jax ({demo_path}); pass --demo PATH, "
                             f"or record one with python -m gwil_jax.train_expert --env {cfg.expert_env}")
    return demo_path


def config_json(cfg: GWILConfig, args) -> str:
    """A run directory's config.json: the config and the run fields (`RUN_FIELDS`: the seeds, the
    time budget, the schedules, the preset and the demo)."""
    # A shipped demo is recorded by its place in the repository, so that a run directory can be
    # resumed from another checkout or machine.
    return cli.run_config_json(cfg, args, RUN_FIELDS, demo=args.demo or demos.shipped_name(cfg.expert_env))


def train_fields(state, metrics: dict, seconds: float, iteration_seconds: float) -> dict:
    """A metrics row's fields of one training iteration of seed-stacked `state` (after it): the
    iterations done, env steps summed over seeds, the wall-clock `seconds` since the run began and
    this iteration's, each training metric (`iteration`'s, each of shape [seeds]) as its mean, and
    the per-seed values (`<metric>_per_seed`) of the episodes' true return and length (a maze seed
    whose mean length is below the horizon had a sampled episode reach the goal)."""
    return {"iteration": int(np.asarray(state.iteration)[0]), "env_steps": int(np.asarray(state.env_steps).sum()),
            "seconds": seconds, "iteration_seconds": iteration_seconds,
            **seed_fields(metrics, ("true_return", "episode_length"))}


def eval_fields(ev: dict) -> dict:
    """A metrics row's fields of one evaluation (`evaluate`'s metrics, each of shape [seeds]): every
    metric's mean over seeds, and the per-seed values (`<metric>_per_seed`) of those compared across seeds."""
    return seed_fields(ev, ("eval/true_return", "eval/terminated", "eval/gw2", *(f"eval/{t}" for t in FUSED_TERMS),
                           "eval/speed"))


def eval_objective(row: dict) -> list:
    """An evaluation row's objective seed by seed, what training lowers: its GW² plus each fused
    term logged (`eval/<term>_per_seed`, each already times its weight)."""
    terms = [row[f"eval/{t}_per_seed"] for t in FUSED_TERMS if f"eval/{t}_per_seed" in row]
    return [gw2 + sum(term[s] for term in terms) for s, gw2 in enumerate(row["eval/gw2_per_seed"])]


BEST_JSON = "policy_best.json"  # beside policy.BEST_POLICY_FILE: at which iteration each seed's was evaluated


class BestPolicy(NamedTuple):
    """Each seed's actor at its evaluation of lowest objective so far (`eval_objective`; the true
    return is never looked at), as host arrays: objective [seeds] (inf before the first
    evaluation), iteration [seeds] (0 then), actor (the seed-stacked actor parameters)."""
    objective: np.ndarray
    iteration: np.ndarray
    actor: dict


def kept_best(best: BestPolicy, row: dict, actor) -> BestPolicy:
    """`best` with the seeds whose objective at evaluation `row` is below their best so far taking
    that evaluation's iteration, objective and actor (seed-stacked `actor`, fetched only then)."""
    objective = np.asarray(eval_objective(row), np.float32)
    better = objective < best.objective
    if not better.any():
        return best
    pick = lambda new, old: np.where(better.reshape((-1,) + (1,) * (old.ndim - 1)), new, old)  # noqa: E731
    return BestPolicy(pick(objective, best.objective), pick(np.int32(row["iteration"]), best.iteration),
                      jax.tree.map(pick, jax.device_get(actor), best.actor))


def save_best(run_dir: str, best: BestPolicy) -> None:
    """The run directory's `policy_best.msgpack` (`policy.load(..., best=True)`) and
    `policy_best.json` (each seed's iteration and objective), once a seed has been evaluated."""
    if not np.isfinite(best.objective).any():
        return
    policy.save(run_dir, best.actor, policy.BEST_POLICY_FILE)
    with open(os.path.join(run_dir, BEST_JSON + ".tmp"), "w") as f:
        json.dump({"iteration_per_seed": best.iteration.tolist(),
                   "objective_per_seed": [float(x) for x in best.objective]}, f)
    os.replace(os.path.join(run_dir, BEST_JSON + ".tmp"), os.path.join(run_dir, BEST_JSON))


def seed_fields(metrics: dict, per_seed: tuple) -> dict:
    """Each metric of shape [seeds] as its mean over seeds, and those named in `per_seed` (where
    present) also seed by seed, as `<metric>_per_seed`."""
    fields = {k: float(np.mean(v)) for k, v in metrics.items()}
    fields.update({f"{k}_per_seed": [float(x) for x in np.asarray(metrics[k])] for k in per_seed if k in metrics})
    return fields


def run(args) -> dict:
    cfg = config_from(args)
    demo_path = demo_path_of(cfg, args)
    pair = args.pair or f"{cfg.expert_env}-{cfg.agent_env}"
    run_dir = cli.run_dir_of(args.run_dir, pair, args.resume)
    cfg_json = config_json(cfg, args)
    cli.check_run_dir(run_dir, cfg_json, args.stored, cli.resume_defaults(GWILConfig(), cfg_json, RUN_FIELDS))
    # The compiled step does not depend on the run's length, so resuming for more iterations reuses it.
    g, layout, init, iteration, evaluate = compiled(dataclasses.replace(cfg, num_iterations=1), demo_path,
                                                    args.seeds, args.devices)  # validates first
    cli.write_config(run_dir, cfg_json)

    from tqdm import tqdm

    state = init(layout.place(seed_keys(args.seed, args.seeds)))
    mgr = checkpoint.manager(os.path.join(run_dir, "checkpoints"))
    # A checkpoint may lack the buffer (--no-checkpoint-replay); a resumed run then starts it empty.
    without_replay = jax.tree.map(lambda _: True, state).replace(buffer=jax.tree.map(lambda _: False, state.buffer))
    best = BestPolicy(np.full(args.seeds, np.inf, np.float32), np.zeros(args.seeds, np.int32),
                      jax.device_get(state.agent.actor))
    # Checkpoints hold the best policy beside the state, so that a resume keeps it exactly; one
    # written before they did resumes with none yet.
    keep_best, best_optional = (jax.tree.map(lambda _: flag, best) for flag in (True, False))
    keep_state = jax.tree.map(lambda _: True, state) if args.checkpoint_replay else without_replay
    if args.resume:
        state, best = cli.resumed_state(mgr, (state, best), run_dir, required=(without_replay, best_optional))
        state, best = layout.place(state), jax.device_get(best)
        if int(np.asarray(state.iteration)[0]) > 0 and int(np.asarray(state.buffer.size).max()) == 0:
            print("--resume: the checkpoint holds no replay buffer (--no-checkpoint-replay), so it refills from "
                  "the next iteration's episodes", file=sys.stderr)
    start = int(np.asarray(state.iteration)[0])
    log_path = os.path.join(run_dir, cli.LOG_FILE)
    rows = cli.resume_log(run_dir, start) if args.resume else []
    try:
        from tensorboardX import SummaryWriter

        writer = SummaryWriter(os.path.join(run_dir, "tensorboard"))
    except ImportError:
        writer = None
    t0 = time.time() - (rows[-1]["seconds"] if rows else 0.0)
    bar = tqdm(range(start, cfg.num_iterations), initial=start, total=cfg.num_iterations, desc=pair,
               file=sys.stderr, disable=None)
    log = open(log_path, "a")
    eval_key = jax.random.PRNGKey(args.seed + 1)
    eval_keys = lambda done: jax.random.split(jax.random.fold_in(eval_key, done), args.seeds)  # noqa: E731
    first_eval = None
    if start == 0 and cfg.warmup_iterations >= 1 and layout.layout != "episodes":
        # Iteration 1 takes random actions and no SAC update, so the policy evaluated after it is
        # the initial one: evaluate that on another thread now, and its compile overlaps the first
        # iteration's (XLA compiles without holding the GIL) instead of following it. Not where
        # both programs hold cross-device collectives ("episodes"): two of those launched from
        # two threads may queue in different orders on different devices and wait on each other.
        pool = concurrent.futures.ThreadPoolExecutor(max_workers=1)
        first_eval = pool.submit(evaluate, state, eval_keys(1))  # `state` bound now: the loop rebinds it
        pool.shutdown(wait=False)  # the thread ends with this one evaluation
    # What the next pass is expected to cost: 0 until each program has run once in this process,
    # since its first run includes its compile (a budget of a few minutes would otherwise end
    # after one iteration whose compile took half of it).
    eval_seconds, evaluated_here = 0.0, False
    last_eval = next((r for r in reversed(rows) if "eval/true_return" in r), {})
    with cli.StopRequest() as stop:
        for i in bar:
            t_iter = time.time()
            state, metrics = iteration(state)
            metrics = jax.device_get(metrics)
            done = i + 1
            row = train_fields(state, metrics, time.time() - t0, time.time() - t_iter)
            # Ctrl-C ends the run as a spent budget does: this iteration is evaluated and saved.
            iteration_seconds = row["iteration_seconds"] if i > start else 0.0
            out_of_time = stop.requested or cli.out_of_time(row["seconds"], iteration_seconds + eval_seconds,
                                                            args.minutes)
            if done % args.eval_every == 0 or done == cfg.num_iterations or done == 1 or out_of_time:
                t_eval = time.time()
                if done == 1 and first_eval is not None:
                    ev = jax.device_get(first_eval.result())
                else:
                    ev = jax.device_get(evaluate(state, eval_keys(done)))
                eval_seconds = time.time() - t_eval if evaluated_here else 0.0
                evaluated_here = True
                row.update(eval_fields(ev))
                last_eval = row
                best = kept_best(best, row, state.agent.actor)
            rows.append(row)
            log.write(json.dumps(row) + "\n"), log.flush()
            if writer is not None:
                for k, v in row.items():
                    if isinstance(v, float):
                        writer.add_scalar(k, v, row["env_steps"])
            # The training episodes' GW² and pseudo-return; the last evaluation's GW² and true return.
            cli.report(bar, done, row["seconds"], line="eval/true_return" in row, env_steps=f"{row['env_steps']:,}",
                       gw2=f"{row['gw2']:.4f}", pseudo_return=f"{row['pseudo_return']:.2f}",
                       eval_gw2=f"{last_eval.get('eval/gw2', float('nan')):.4f}",
                       true=f"{last_eval.get('eval/true_return', float('nan')):.1f}",
                       sps=f"{cfg.num_envs * cfg.episode_length * args.seeds / row['iteration_seconds']:.0f}")
            if done % args.checkpoint_every == 0 or done == cfg.num_iterations or out_of_time:
                policy.save(run_dir, state.agent.actor)  # first: the user's result, small and quick
                save_best(run_dir, best)
                checkpoint.save(mgr, done, (state, best), keep=(keep_state, keep_best))
            if out_of_time:
                break
    bar.close()
    log.close()
    if writer is not None:
        writer.close()
    if rows:
        keys_ = sorted({k for r in rows for k in r if not isinstance(r[k], list)})
        with open(os.path.join(run_dir, "metrics.csv"), "w", newline="") as f:
            w = csv.DictWriter(f, keys_)
            w.writeheader()
            w.writerows([{k: r.get(k, "") for k in keys_} for r in rows])
        _plot(rows, run_dir)
    evals = [r for r in rows if "eval/gw2" in r]
    # The imitation objective alone picks a seed (the true return is never looked at).
    seed_shown = int(np.argmin(eval_objective(evals[-1]))) if evals and "eval/gw2_per_seed" in evals[-1] else 0
    if rows and not args.no_video and not stop.requested:
        _video(run_dir, cfg, demo_path, seed=seed_shown)
    summary = {"run_dir": run_dir, "iterations": len(rows), "env_steps": rows[-1]["env_steps"] if rows else 0,
               "first_eval_gw2": evals[0]["eval/gw2"] if evals else None,
               "last_eval_gw2": evals[-1]["eval/gw2"] if evals else None,
               "last_true_return": evals[-1]["eval/true_return"] if evals else None,
               "seed_by_objective": seed_shown, "best_iteration_per_seed": best.iteration.tolist(),
               **({"last_speed_per_seed": evals[-1]["eval/speed_per_seed"]}
                  if evals and "eval/speed_per_seed" in evals[-1] else {}),
               "seconds": rows[-1]["seconds"] if rows else 0.0,
               "device_layout": layout.layout, "devices": 1 if layout.mesh is None else layout.mesh.size,
               "interrupted": stop.requested}
    print(json.dumps(summary))
    if stop.requested:
        sys.exit(130)  # a shell's status for a command ended by Ctrl-C
    return summary


main = cli.main(lambda argv: run(parse(argv)), errors=(demos.DemoError,))


if __name__ == "__main__":
    main()
