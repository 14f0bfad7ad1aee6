"""How do the maze's seeds that miss the goal end, and do the walls' friction hold them there?

Stop 77 read the seeds that stop at the U's corners as point masses pushing into the wall ahead and
standing still. This rolls out the deterministic policy of every seed of every shipped
`maze_reflected` run (`experiments/policies/maze_reflected-*`, or each `--policy` run directory) in
our MJX `point_mass_maze_reflected` for the task's 1000 steps, and sorts each seed by how it is at
its run's horizon (300 steps for the pair), over the horizon's last `LAST_STEPS` steps:

- "goal": the goal reached within the horizon;
- "still against a wall": mean speed below `STILL_SPEED`, within `WALL_GAP` of a wall. MuJoCo's
  default friction (1) holds a push whose component along the wall is smaller than the one into
  it; `push_into` and `push_along` are the last action's two components for the nearest wall;
- "still in free space": as slow, away from the walls;
- "moving": faster, the goal not reached. `recent_progress`, `recent_path` and `recent_extent` say
  what the horizon's last `RECENT_STEPS` steps did: corridor progress made, metres travelled, and
  the furthest they went from their mean position (a seed going round in one place travels far
  and makes no progress).

Each row also has the step at which the goal is reached in the task's 1000-step episode, and the
same seed rolled out with frictionless contacts (every geom's `condim` 1: walls push back and
never hold), which asks whether friction is what keeps the seeds from the goal.

    python experiments/maze_stalls.py                 # every shipped maze_reflected run
    python experiments/maze_stalls.py --policy runs/maze-2026...

Prints the counts and writes JSON (default experiments/results/maze_stalls.json).
"""

from __future__ import annotations

import argparse
import glob
import os
import sys

import jax
import mujoco
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import envs  # noqa: E402
from envs import maze  # noqa: E402
from experiments.loop import run_policies, write_result  # noqa: E402
from gwil_jax import cli  # noqa: E402
from gwil_jax.evaluate import Episode, task_episode  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TASK = "point_mass_maze_reflected"
STILL_SPEED = 0.02  # m/s; the point mass's top speed is gear / damping = 0.3 m/s
WALL_GAP = 2e-3  # m between the point mass's surface and a wall
LAST_STEPS = 20
RECENT_STEPS = 100
CLASSES = ("goal", "still against a wall", "still in free space", "moving")


def frictionless(spec: mujoco.MjSpec) -> None:
    """Every contact frictionless: a geom pair's condim is the larger of the two geoms'."""
    for geom in spec.geoms:
        geom.condim = 1


def nearest_wall(model: mujoco.MjModel, position: np.ndarray):
    """(gap in m, unit normal out of that wall towards the point mass) for the wall boxes
    (geoms `wall*`) nearest to the point mass at `position` (2,)."""
    radius = float(model.geom_size[model.geom("pointmass").id][0])
    best = (np.inf, np.zeros(2))
    for g in range(model.ngeom):
        if not model.geom(g).name.startswith("wall"):
            continue
        centre, half = model.geom_pos[g][:2], model.geom_size[g][:2]
        offset = position - np.clip(position, centre - half, centre + half)
        distance = float(np.linalg.norm(offset))
        if distance - radius < best[0]:
            best = (distance - radius, offset / max(distance, 1e-12))
    return best


def classify(model: mujoco.MjModel, positions: np.ndarray, velocities: np.ndarray, reached: bool) -> str:
    """One of `CLASSES` for the last steps' positions and velocities (k, 2) of an episode."""
    if reached:
        return "goal"
    if np.linalg.norm(velocities, axis=1).mean() >= STILL_SPEED:
        return "moving"
    gap, _ = nearest_wall(model, positions[-1])
    return "still against a wall" if gap < WALL_GAP else "still in free space"


def summary(task, ep: Episode, horizon: int) -> dict:
    """A row of the table for one episode (`evaluate.task_episode`: the states each step acted in),
    read at its run's `horizon`."""
    goal_step = len(ep.reward) if ep.total > 0 else None  # the goal ends the episode, paying 1
    reached = goal_step is not None and goal_step <= horizon
    positions, velocities = ep.obs[:, 2:4].astype(np.float64), ep.obs[:, :2].astype(np.float64)
    end = min(horizon, len(positions))
    last = slice(max(end - LAST_STEPS, 0), end)
    progress = np.asarray(jax.vmap(lambda p: maze.corridor_progress(p, task.waypoints))(positions[:end]))
    kind = classify(task.mj_model, positions[last], velocities[last], reached)
    recent = positions[max(end - RECENT_STEPS, 0):end]
    row = {"class": kind, "furthest": float(progress.max()), "final": float(progress[-1]),
           "final_position": [round(float(v), 4) for v in positions[end - 1]],
           "final_speed": float(np.linalg.norm(velocities[last], axis=1).mean()),
           # What the horizon's last RECENT_STEPS steps did: progress made along the corridor, the
           # distance travelled (m), and how far from their mean position they went (m).
           "recent_progress": float(progress[-1] - progress[max(end - RECENT_STEPS, 0)]),
           "recent_path": float(np.linalg.norm(np.diff(recent, axis=0), axis=1).sum()),
           "recent_extent": float(np.linalg.norm(recent - recent.mean(0), axis=1).max()),
           "goal_step_in_task_episode": goal_step}
    if kind == "still against a wall":
        _, normal = nearest_wall(task.mj_model, positions[end - 1])
        action = ep.action[end - 1].astype(np.float64)
        into = float(-action @ normal)
        row.update(push_into=into, push_along=float(np.linalg.norm(action + into * normal)))
    return row


def run_dirs(given: list) -> list:
    """The run directories to read: `given`, or every shipped maze_reflected run's."""
    if given:
        return given
    found = sorted(glob.glob(os.path.join(ROOT, "experiments", "policies", "maze_reflected-*")))
    return [d for d in found if os.path.isfile(os.path.join(d, "config.json"))]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", action="append", default=[], help="a gwil_jax.run directory (repeatable; "
                   "default: every experiments/policies/maze_reflected-* run)")
    p.add_argument("--out", type=cli.output_file, default=os.path.join("experiments", "results", "maze_stalls.json"))
    args = p.parse_args(argv)
    tasks = {name: (t, jax.jit(t.reset), jax.jit(t.step))  # as `evaluate.task_episode` takes them
             for name, t in (("as built", envs.make(TASK)), ("frictionless", envs.make(TASK, edit=frictionless)))}
    rows = {}
    for run_dir in run_dirs(args.policy):
        cfg, acts = run_policies(p, run_dir, TASK)
        for s, act in enumerate(acts):
            row = {}
            for name, jitted in tasks.items():
                ep = task_episode(act, jitted, jax.random.PRNGKey(0), action_repeat=act.action_repeat)
                row[name] = summary(jitted[0], ep, cfg["episode_length"])
            rows[f"{os.path.basename(os.path.normpath(run_dir))} seed {s}"] = row
    built = [r["as built"] for r in rows.values()]
    smooth = [r["frictionless"] for r in rows.values()]
    counts = {name: {c: sum(r["class"] == c for r in side) for c in CLASSES}
              for name, side in (("as built", built), ("frictionless", smooth))}
    result = {
        "seeds": len(rows), "counts": counts,
        "goal_in_task_episode": {"as built": sum(r["goal_step_in_task_episode"] is not None for r in built),
                                 "frictionless": sum(r["goal_step_in_task_episode"] is not None for r in smooth)},
        # Of the seeds that miss the goal as built: how many go more than 0.05 of the corridor
        # further, or less far, without friction.
        "frictionless_further": sum(f["furthest"] > b["furthest"] + 0.05 for b, f in zip(built, smooth)
                                    if b["class"] != "goal"),
        "frictionless_less_far": sum(f["furthest"] < b["furthest"] - 0.05 for b, f in zip(built, smooth)
                                     if b["class"] != "goal"),
        "rows": rows, "device": jax.devices()[0].device_kind,
    }
    print(f"{len(rows)} seeds, at their run's horizon  " + "  ".join(f"{c:>20s}" for c in CLASSES))
    for name, c in counts.items():
        print(f"{name:36s}" + "  ".join(f"{c[k]:20d}" for k in CLASSES))
    print(f"goal within the task's 1000 steps: {result['goal_in_task_episode']}; without friction, of the seeds "
          f"that miss it, {result['frictionless_further']} go > 0.05 further and {result['frictionless_less_far']} "
          "less far")
    write_result(args.out, result)


if __name__ == "__main__":
    main()
