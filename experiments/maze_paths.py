"""Where do a run's point masses go? Per seed: goal reached, corridor progress, closest approach.

GW² says how well a path matches the maze demo, not how far along the U it gets. This rolls out
every seed's deterministic policy of each `--policy` run directory in our MJX
`point_mass_maze_reflected` (the start is fixed, so one episode says it all), for the run's own
episode length, beside the reflected maze's expert demo, and reads the positions: whether the
goal disc was reached and in how many steps, the furthest and the final progress along the
corridor's centre line (`envs.maze.corridor_progress`: 0 at the start, 0.5 at the middle of the
crossing at the far end of the arms, 1 at the goal), and the closest straight-line approach to
the goal (the start is 0.44 away). The last column goes on to the task's own episode length
(1000 steps, what `python -m gwil_jax.evaluate` runs): the step at which the goal is reached
in it, or "no".

    python experiments/maze_paths.py --policy experiments/policies/maze_reflected-h100-4seeds

Prints a table and writes JSON (default experiments/results/maze_paths.json).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import envs  # noqa: E402
from envs import maze  # noqa: E402
from experiments.loop import run_policies  # noqa: E402
from gwil_jax import cli, demos  # noqa: E402
from gwil_jax.evaluate import mjx_episode  # noqa: E402

TASK = "point_mass_maze_reflected"


def path_summary(task: maze.PointMassMaze, positions: np.ndarray, reached: bool) -> dict:
    """Summary of one episode's point-mass positions (T, 2)."""
    progress = np.asarray(jax.vmap(lambda p: maze.corridor_progress(p, task.waypoints))(jnp.asarray(positions)))
    to_goal = np.linalg.norm(positions - np.asarray(task.goal), axis=1)
    return {"goal": bool(reached), "steps": int(len(positions)), "max_progress": float(progress.max()),
            "final_progress": float(progress[-1]), "closest_to_goal": float(to_goal.min()),
            "final_position": [float(v) for v in positions[-1]]}


def run_names(run_dirs: list) -> list:
    """Each run directory's name in the table: its last path component, or as many trailing ones as
    tell it apart from the others' (curriculum runs all end in `first` and `then`)."""
    parts = [os.path.normpath(d).split(os.sep) for d in run_dirs]
    names = []
    for i, own in enumerate(parts):
        k = 1
        while k < len(own) and any(j != i and other[-k:] == own[-k:] for j, other in enumerate(parts)):
            k += 1
        names.append("/".join(own[-k:]))
    return names


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", action="append", default=[], help="a gwil_jax.run directory (repeatable)")
    p.add_argument("--out", type=cli.output_file, default=os.path.join("experiments", "results", "maze_paths.json"))
    args = p.parse_args(argv)
    task = envs.make(TASK)
    d = demos.load(demos.shipped(TASK))
    # obs = (velocity, position, goal); a demo shorter than the task's episodes ended at the goal.
    demo_arrived = len(d.obs) < task.episode_length
    rows = {"reflected maze expert demo": {**path_summary(task, d.obs[:, 2:4], reached=demo_arrived),
                                           "goal_step_in_task_episode": len(d.obs) if demo_arrived else None}}
    if len(set(map(os.path.realpath, args.policy))) < len(args.policy):
        p.error("a --policy directory is given twice")
    for run_dir, name in zip(args.policy, run_names(args.policy)):
        cfg, acts = run_policies(p, run_dir, TASK)
        horizon = cfg["episode_length"]
        for s, act in enumerate(acts):
            ep = mjx_episode(act, TASK, jax.random.PRNGKey(0), task.episode_length)
            arrived = ep.total > 0  # the goal ends the episode, in the task's episode length
            row = path_summary(task, ep.qpos[:horizon, :2], reached=arrived and len(ep.reward) <= horizon)
            row["goal_step_in_task_episode"] = len(ep.reward) if arrived else None
            rows[f"{name} seed {s}"] = row
    print(f"{'point mass':40s} {'goal':>5s} {'steps':>6s} {'furthest':>9s} {'final':>6s} {'closest':>8s} "
          f"{'goal in ' + str(task.episode_length):>12s}")
    for name, r in rows.items():
        late = r["goal_step_in_task_episode"]
        print(f"{name:40s} {'yes' if r['goal'] else 'no':>5s} {r['steps']:6d} {r['max_progress']:9.2f} "
              f"{r['final_progress']:6.2f} {r['closest_to_goal']:8.2f} {late if late else 'no':>12}")
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump({"rows": rows, "device": jax.devices()[0].device_kind}, f, indent=1)


if __name__ == "__main__":
    main()
