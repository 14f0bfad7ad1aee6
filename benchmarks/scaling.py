"""Wall-clock scaling of one GWIL iteration: its split into env rollout / GW / SAC updates.

Starting from a base configuration (the first value of every list), each axis is varied on
its own: number of parallel episodes, episode length, number of seeds (vmapped), solver, its
Frank-Wolfe steps, coarsening and starting plans, the time-alignment term's weight (fused GW),
SAC updates per iteration.
For every point: seconds per iteration (median of repeats, compile excluded), the seconds of
the rollout alone, of GW alone and of the SAC updates alone, the rest of the iteration (replay
insert, reward scaling, and the noise between separately timed programs), and env steps/s.

    python benchmarks/scaling.py                                   # the GPU grid
    python benchmarks/scaling.py --num-envs 4,8 --episode-length 100 --seeds 1 --solver cg \\
        --updates 8 --repeats 1                                     # CPU smoke

`--pair` starts from the main job's configuration of that pair and `--preset` (its
`PAIR_SETTINGS` and pair presets, e.g. the maze's states-only ramp measure and 600 updates); the
axes' flags still set episodes, length and seeds, so the maze's GPU main job is

    python benchmarks/scaling.py --pair maze_reflected --num-envs 4 --episode-length 300 --seeds 4 \\
        --solver cg

With `--devices 1,2,4,8` it measures device scaling instead: seconds per iteration and env
steps/s at fixed work per device (weak: `--scale-by` episodes or seeds multiplied by the device
count) and at fixed global work (strong), with the efficiencies t(1)/t(n) and t(1)/(n t(n)).

    python benchmarks/scaling.py --devices 1,2,4,8 --scale-by episodes

Prints a table, writes JSON (default benchmarks/results/scaling.json) and a PNG beside it.
Time to a true-return threshold comes from training runs' logs: `benchmarks/time_to_threshold.py`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import time

import jax

import gw_solvers  # (beside this script: the GW benchmark's solver budgets)

from gwil_jax import cli, demos, run, sharding
from gwil_jax.gwil import GWILConfig, make_gwil
from gwil_jax.train import sac_updates


# What a coarsened solve runs with: the GW benchmark's cg-coarse8 budget.
COARSE_GW = dict(gw_epsilon=gw_solvers.OURS["cg-coarse8"]["epsilon"],
                 solver_iters=gw_solvers.OURS["cg-coarse8"]["max_iters"])


def _median_seconds(fn, *args, repeats):
    jax.block_until_ready(fn(*args))  # compile and warm up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def _learning_state(cfg: GWILConfig, demo, seeds: int, layout: sharding.Plan):
    """The GWIL functions laid out by `layout`, and a seed-stacked state past warm-up (so that
    an iteration runs its SAC updates, which are skipped while warming up)."""
    g = make_gwil(cfg, demo, split_batch=layout.split_batch())
    keys = layout.place(jax.random.split(jax.random.PRNGKey(0), seeds))
    state = layout.jit(jax.vmap(g.init))(keys)
    return g, keys, state.replace(iteration=state.iteration + cfg.warmup_iterations)


def _config(base: dict, **fields) -> GWILConfig:
    """The base preset with `fields` changed, its replay buffer grown to hold one iteration."""
    replay = max(base["replay_capacity"], fields["num_envs"] * fields["episode_length"])
    return GWILConfig(**dict(base, **fields, replay_capacity=replay))


def measure(cfg: GWILConfig, demo, seeds: int, repeats: int) -> dict:
    """Seconds of one full iteration and of its rollout, GW and SAC-update parts, each timed
    alone, `seeds` agents vmapped."""
    g, keys, state = _learning_state(cfg, demo, seeds, sharding.plan(1, seeds))
    iteration = jax.jit(jax.vmap(g.iteration))
    rollout = jax.jit(jax.vmap(lambda actor, k: g.rollout(actor, k, cfg.num_envs)))
    episodes = rollout(state.agent.actor, keys)
    gw_part = jax.jit(jax.vmap(g.gw_rewards))
    updates = jax.jit(jax.vmap(lambda s, k: sac_updates(g.agent, s.agent, s.buffer, k, cfg.updates_per_iteration,
                                                        cfg.sac.batch_size, enabled=True)[0]))

    total = _median_seconds(lambda s: iteration(s)[1], state, repeats=repeats)
    roll = _median_seconds(rollout, state.agent.actor, keys, repeats=repeats)
    gw_s = _median_seconds(gw_part, episodes, repeats=repeats)
    filled = iteration(state)[0]  # one iteration's transitions in the buffer to sample from
    updates_s = _median_seconds(updates, filled, keys, repeats=repeats)
    steps = seeds * cfg.num_envs * cfg.episode_length
    return dict(iteration_s=total, rollout_s=roll, gw_s=gw_s, updates_s=updates_s,
                other_s=total - roll - gw_s - updates_s, gw_fraction=gw_s / total, env_steps_per_s=steps / total)


def measure_devices(cfg: GWILConfig, demo, seeds: int, devices: int, repeats: int) -> dict:
    """Seconds of one full iteration with `devices` devices (see `gwil_jax.sharding`)."""
    layout = sharding.plan(devices, seeds, cfg.num_envs, cfg.num_eval_envs, cfg.sac.batch_size)
    g, _, state = _learning_state(cfg, demo, seeds, layout)
    iteration = layout.jit(jax.vmap(g.iteration))
    total = _median_seconds(lambda s: iteration(s)[1], state, repeats=repeats)
    steps = seeds * cfg.num_envs * cfg.episode_length
    return dict(layout=layout.layout, iteration_s=total, env_steps_per_s=steps / total)


def device_sweep(args, base, demo, device_counts):
    envs0, seeds0, length, solver = args.num_envs[0], args.seeds[0], args.episode_length[0], args.solver[0]
    points = []
    for scale in ("weak", "strong"):
        for n in device_counts:
            k = n if scale == "weak" else 1
            num_envs = envs0 * k if args.scale_by == "episodes" else envs0
            seeds = seeds0 * k if args.scale_by == "seeds" else seeds0
            cfg = _config(base, num_envs=num_envs, episode_length=length, solver=solver)
            sharding.plan(n, seeds, cfg.num_envs, cfg.num_eval_envs, cfg.sac.batch_size)  # refused before any timing
            points.append((scale, n, num_envs, seeds, cfg))
    rows = []
    for scale, n, num_envs, seeds, cfg in points:
        row = dict(scale=scale, devices=n, num_envs=num_envs, seeds=seeds,
                   **measure_devices(cfg, demo, seeds, n, args.repeats))
        first = row if n == device_counts[0] else next(r for r in rows if r["scale"] == scale)
        # weak: t(1) / t(n); strong: t(1) / (n t(n)), both relative to the first device count.
        ratio = first["iteration_s"] / row["iteration_s"]
        row["efficiency"] = ratio if scale == "weak" else ratio * first["devices"] / n
        rows.append(row)
        print(f"{scale:6s} devices={n} envs={num_envs} seeds={seeds} ({row['layout']}): "
              f"{row['iteration_s']:.3f} s/iteration, {row['env_steps_per_s']:,.0f} env steps/s, "
              f"efficiency {100 * row['efficiency']:.0f}%", flush=True)
    print("\n| scaling | devices | envs | seeds | layout | s / iteration | env steps/s | efficiency |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['scale']} | {r['devices']} | {r['num_envs']} | {r['seeds']} | {r['layout']} | "
              f"{r['iteration_s']:.3f} | {r['env_steps_per_s']:,.0f} | {100 * r['efficiency']:.0f}% |")
    return rows


def _solvers(text: str) -> list:
    """argparse type: comma-separated solvers of `gwil_jax.run --solver`."""
    solvers = text.split(",")
    if any(v not in ("cg", "entropic") for v in solvers):
        raise argparse.ArgumentTypeError(f"expected cg and/or entropic, comma-separated, got {text!r}")
    return solvers


def _weights(text: str) -> list:
    """argparse type: comma-separated finite weights >= 0."""
    try:
        weights = [float(v) for v in text.split(",")]
    except ValueError:
        weights = None
    if not weights or any(not (w >= 0 and w < float("inf")) for w in weights):
        raise argparse.ArgumentTypeError(f"expected finite weights >= 0, comma-separated, got {text!r}")
    return weights


def parse(argv):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--pair", default="pendulum_cartpole", choices=sorted(run.PAIRS))
    p.add_argument("--preset", default="gpu", choices=sorted(run.PRESETS), help="the base configuration")
    p.add_argument("--num-envs", type=cli.positive_ints, default="64,256,1024,4096", help="parallel episodes per seed")
    p.add_argument("--episode-length", type=cli.positive_ints, default="1000,250,500")
    p.add_argument("--seeds", type=cli.positive_ints, default="1,5")
    p.add_argument("--solver", type=_solvers, default="cg,entropic")
    p.add_argument("--solver-iters", type=cli.positive_ints, default="40",
                   help="GW Frank-Wolfe iterations (coarsened solves: 60)")
    p.add_argument("--gw-coarsen", type=cli.positive_ints, default="1",
                   help="gw.solve's coarsen; k > 1 with epsilon 1e-5 and 60 iterations (the GW bar's settings)")
    p.add_argument("--gw-starts", type=cli.positive_ints, default="1",
                   help="gw.solve's starts (the main job's --gw-starts)")
    p.add_argument("--time-alignment", type=_weights, default="0",
                   help="weights of the time-alignment term (`gwil_jax.run --time-alignment`; 0: off)")
    p.add_argument("--updates", type=cli.positive_ints,
                   help="SAC updates per iteration, e.g. 1024,8192 (default: the preset's)")
    p.add_argument("--repeats", type=cli.positive_int, default=3)
    p.add_argument("--devices", type=cli.positive_ints,
                   help="device counts, e.g. 1,2,4,8: a device-scaling sweep instead")
    p.add_argument("--scale-by", choices=["episodes", "seeds"], default="episodes",
                   help="what weak scaling multiplies by the device count")
    p.add_argument("--out", type=cli.output_file, default="benchmarks/results/scaling.json")
    return p.parse_args(argv)


def _main(argv=None):
    args = parse(argv)
    expert_env, agent_env = run.PAIRS[args.pair]
    demo = demos.load(demos.shipped(expert_env))
    # The main job's configuration of this pair and preset, so that e.g. `--pair maze_reflected`
    # times the maze's states-only, ramp-measure iteration.
    base = dict(run.preset_config(args.pair, args.preset), expert_env=expert_env, agent_env=agent_env)
    updates = args.updates or [base["updates_per_iteration"]]
    base["updates_per_iteration"] = updates[0]  # the device sweep's too
    device = jax.devices()[0].device_kind
    print(f"device: {device} ({jax.default_backend()}), jax {jax.__version__}; {args.pair}, preset {args.preset}")
    if args.devices:
        rows = device_sweep(args, base, demo, args.devices)
        _write_json(args.out, dict(device=device, devices_available=len(jax.devices()), pair=args.pair, rows=rows))
        print(f"wrote {args.out}")
        return
    axes = {"num_envs": args.num_envs, "episode_length": args.episode_length, "seeds": args.seeds,
            "solver": args.solver, "solver_iters": args.solver_iters, "gw_coarsen": args.gw_coarsen,
            "gw_starts": args.gw_starts, "time_alignment": args.time_alignment, "updates_per_iteration": updates}
    first = {axis: values[0] for axis, values in axes.items()}
    points = []
    for point in [dict(first)] + [dict(first, **{axis: v}) for axis, values in axes.items() for v in values[1:]]:
        fields = {k: v for k, v in point.items() if k != "seeds"}
        if point["gw_coarsen"] > 1:
            fields.update(COARSE_GW)
        points.append((point, _config(base, **fields)))  # every point's config is checked before any timing
    rows = []
    for point, cfg in points:
        row = dict(point, solver_iters=cfg.solver_iters, updates=cfg.updates_per_iteration, subsample=cfg.subsample,
                   **measure(cfg, demo, point["seeds"], args.repeats))
        rows.append(row)
        # After every point, so that a run cut short (a time limit) keeps the points it finished.
        _write_json(args.out, dict(device=device, backend=jax.default_backend(), jax=jax.__version__,
                                   pair=args.pair, rows=rows,
                                   base=json.loads(json.dumps(base, default=lambda o: dataclasses.asdict(o)))))
        print(f"envs={row['num_envs']:5d} T={row['episode_length']:5d} seeds={row['seeds']} {row['solver']:8s} "
              f"GW steps={row['solver_iters']} coarsen={row['gw_coarsen']} starts={row['gw_starts']} "
              f"time term={row['time_alignment']:g} "
              f"iter {row['iteration_s']:7.3f} s = rollout {row['rollout_s']:.3f} + GW {row['gw_s']:.3f} + "
              f"updates {row['updates_s']:.3f} + other {row['other_s']:.3f}  ({100 * row['gw_fraction']:.1f}% GW), "
              f"{row['env_steps_per_s']:,.0f} env steps/s", flush=True)

    print("\n| envs | T | seeds | solver | GW steps | coarsen | starts | time term | SAC updates | s / iteration "
          "| rollout | GW | updates | other | GW % | env steps/s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['num_envs']} | {r['episode_length']} | {r['seeds']} | {r['solver']} | {r['solver_iters']} | "
              f"{r['gw_coarsen']} | {r['gw_starts']} | {r['time_alignment']:g} | {r['updates']} | "
              f"{r['iteration_s']:.3f} | "
              f"{r['rollout_s']:.3f} | {r['gw_s']:.3f} | {r['updates_s']:.3f} | {r['other_s']:+.3f} | "
              f"{100 * r['gw_fraction']:.1f} | "
              f"{r['env_steps_per_s']:,.0f} |")
    _plot(rows, axes, first, os.path.splitext(args.out)[0] + ".png")
    print(f"wrote {args.out}")


def _write_json(path: str, record: dict) -> None:
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    with open(path + ".tmp", "w") as f:
        json.dump(record, f, indent=1)
    os.replace(path + ".tmp", path)


def _plot(rows, axes, first, path):
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    numeric = [a for a in ("num_envs", "episode_length", "seeds") if len(axes[a]) > 1]
    if not numeric:
        return
    fig, panels = plt.subplots(1, len(numeric), figsize=(5 * len(numeric), 4), squeeze=False)
    for ax, axis in zip(panels[0], numeric):
        pts = sorted((r for r in rows if all(r[k] == first[k] for k in first if k != axis)), key=lambda r: r[axis])
        x = [r[axis] for r in pts]
        for part in ("rollout_s", "gw_s", "updates_s", "iteration_s"):
            ax.plot(x, [r[part] for r in pts], marker="o", label=part[:-2])
        ax.set(xlabel=axis, ylabel="seconds per iteration", xscale="log", yscale="log")
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


main = cli.main(_main, errors=(ValueError,))

if __name__ == "__main__":
    main()
