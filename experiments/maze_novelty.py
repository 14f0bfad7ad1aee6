"""Does a count-based novelty bonus get SAC's maze seeds to the goal?

The maze's objective has its optimum at the goal (the demo's own actions, reflected, score
GW² = 0), yet in 49 of the 53 maze runs shipped before this script whose evaluations never reached
it no training episode did either (experiments/maze_goal_discovery.py): SAC's episodes do not find it, and
what it does not see it cannot learn. This adds to each step's scaled pseudo-reward (the main
job's) a bonus of the agent's own making,

    β · (1 / √N − 1)  ∈ (−β, 0],

N being how many steps lie in the step's cell of a G × G grid over the arena's positions
(`envs.maze.HALF`). `--count buffer` counts this seed's replay buffer (before the iteration) and its
new episodes: steps in rarely visited cells cost little and those on the beaten path up to β more,
a signal that fades as the buffer fills. `--count episode` counts the step's own episode only: a
path that crosses each cell once pays nothing and one that rests pays almost β a step, a pressure
to cover ground that stays the same all through training. Either is never positive, so that, like
the pseudo-rewards, ending an episode never loses reward. It reads the agent's positions only: no
goal, no true reward. `--bonus 0` is the control (the main job's iteration). Flags after `--` are
the main job's.

    python experiments/maze_novelty.py --bonus 1 --iterations 150 --out-dir runs/novelty \\
        -- --pair maze_reflected --preset cpu --seeds 2
    python experiments/maze_novelty.py --bonus 0.3 --count episode --iterations 150 \\
        --out-dir runs/novelty-episode -- --pair maze_reflected --preset cpu --seeds 2

Writes OUT_DIR/metrics.jsonl (`gwil_jax.run`'s rows, every iteration, `extra_return` the mean
bonus an episode earned; an evaluation's row also has `visited_cells_per_seed`: the grid cells
each seed's replay buffer has been in) and OUT_DIR, a policy directory for
`gwil_jax.policy.load` and `experiments/maze_paths.py`.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from envs import maze  # noqa: E402
from experiments.loop import main_job_config, split_argv, train_and_save  # noqa: E402
from gwil_jax import cli, demos, run  # noqa: E402

POSITION_DIMS = np.array([2, 3])  # the maze's observation: velocity (2), position (2), goal (2)


def cell_of(xy: jax.Array, grid: int) -> jax.Array:
    """(...,) int32 index of the grid × grid cell over [-HALF, HALF]² of positions xy (..., 2)."""
    ij = jnp.clip(jnp.floor((xy + maze.HALF) / (2 * maze.HALF) * grid), 0, grid - 1).astype(jnp.int32)
    return ij[..., 0] * grid + ij[..., 1]


def visit_counts(buffer, grid: int) -> jax.Array:
    """(grid², ) how many of the replay buffer's filled rows lie in each cell."""
    filled = (jnp.arange(buffer.capacity) < buffer.size).astype(jnp.float32)
    return jax.ops.segment_sum(filled, cell_of(buffer.data.obs[:, POSITION_DIMS], grid), grid * grid)


COUNTS = ("buffer", "episode")


def novelty_bonus(beta: float, grid: int, count: str = "buffer"):
    """`make_gwil`'s extra_reward: (buffer, ep) -> (n, T) β (1/√N − 1), N the visits of each
    step's cell by the steps before their episode's end (`ep["alive"]`): those of all n episodes
    and the buffer's (count "buffer"), or those of the step's own episode (count "episode")."""
    if count not in COUNTS:
        raise ValueError(f"count must be one of {COUNTS}, got {count!r}")

    def bonus(buffer, ep):
        cells = cell_of(ep["obs"][..., POSITION_DIMS], grid)  # (n, T)
        if count == "episode":
            own = jax.vmap(lambda c, alive: jax.ops.segment_sum(alive, c, grid * grid))(cells, ep["alive"])
            visits = jnp.take_along_axis(own, cells, axis=1)
        else:
            counts = visit_counts(buffer, grid) + jax.ops.segment_sum(ep["alive"].ravel(), cells.ravel(), grid * grid)
            visits = counts[cells]
        return beta * (jax.lax.rsqrt(jnp.maximum(visits, 1.0)) - 1.0)
    return bonus


def novelty(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    ours, theirs = split_argv(argv)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bonus", type=float, required=True, help="β, in units of the scaled pseudo-rewards; 0: none")
    p.add_argument("--grid", type=cli.positive_int, default=16, help="cells per side over the arena")
    p.add_argument("--count", choices=COUNTS, default="buffer",
                   help="whose steps N counts: the replay buffer's and the iteration's, or the step's own episode's")
    p.add_argument("--iterations", type=cli.positive_int, required=True)
    p.add_argument("--eval-every", type=cli.positive_int, default=5)
    p.add_argument("--out-dir", required=True)
    a = p.parse_args(ours)
    if not (math.isfinite(a.bonus) and a.bonus >= 0):
        p.error(f"--bonus must be finite and >= 0, got {a.bonus}")
    if os.path.exists(a.out_dir):
        p.error(f"{a.out_dir} exists; choose another")
    args, cfg, demo_path = main_job_config(p, theirs, a.iterations)
    if not cfg.agent_env.startswith("point_mass_maze"):
        p.error(f"the bonus counts maze positions; the agent task is {cfg.agent_env}")
    extra = novelty_bonus(a.bonus, a.grid, a.count) if a.bonus > 0 else None
    # This loads the demo: a bad one stops here, before OUT_DIR is made.
    _, _, init, iteration, evaluate = run.compiled(cfg, demo_path, args.seeds, extra_reward=extra)
    visited = jax.jit(jax.vmap(lambda buffer: jnp.sum(visit_counts(buffer, a.grid) > 0)))

    def count_cells(i, state, row):
        row["visited_cells_per_seed"] = np.asarray(visited(state.buffer)).tolist()
        return state

    train_and_save(a.out_dir, cfg, args, (init, iteration, evaluate), a.iterations, a.eval_every, count_cells)


main = cli.main(novelty, errors=(demos.DemoError,))  # a bad demo or config: one line, exit 2

if __name__ == "__main__":
    main()
