"""The experiment scripts behind experiments/README.md reproduce their shipped results, and the
physics their conclusions rest on holds."""

import argparse
import glob
import importlib.util
import json
import os

import numpy as np
import pytest

import envs

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def load_script(name):
    """An experiments/ script as a module (the folder is not a package)."""
    spec = importlib.util.spec_from_file_location(name, os.path.join(ROOT, "experiments", f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def demo_ceiling():
    return load_script("demo_ceiling")


@pytest.fixture(scope="module")
def cartpole():
    return envs.make("cartpole_swingup")


def test_a_pole_at_rest_earns_the_whole_reward_upright_and_none_hanging(demo_ceiling, cartpole):
    steps = 50
    upright = demo_ceiling.pole_returns(cartpole, np.zeros(steps), np.zeros(steps))
    hanging = demo_ceiling.pole_returns(cartpole, np.full(steps, np.pi), np.zeros(steps))
    assert upright["smooth"] == pytest.approx(steps, rel=1e-5)
    assert hanging["smooth"] == pytest.approx(0.0, abs=1e-5)


def test_the_cart_force_cannot_turn_a_horizontal_pole(demo_ceiling, cartpole):
    # The premise of the ceiling's reachability check: the force acts on the pole through cos θ.
    angle = np.array([np.pi / 2, -np.pi / 2, np.pi / 4, 3 * np.pi / 4])
    lo, hi = demo_ceiling.pole_acceleration_range(cartpole, angle, np.zeros(4)).T
    assert np.allclose(lo[:2], hi[:2], atol=1e-6)
    assert np.all(hi[2:] - lo[2:] > 1.0)
    # Gravity alone then pulls a horizontal pole down: away from upright (angle 0) on either side.
    assert lo[0] > 0 and hi[1] < 0


def test_demo_ceiling_reproduces_its_shipped_result(demo_ceiling, tmp_path):
    out = tmp_path / "ceiling.json"
    demo_ceiling.main(["--out", str(out)])
    with open(os.path.join(ROOT, "experiments", "results", "demo_ceiling_pendulum_cartpole.json")) as f:
        shipped = json.load(f)
    got = json.loads(out.read_text())
    assert got.keys() == shipped.keys()
    for name, row in shipped["table"].items():
        assert got["table"][name] == pytest.approx(row, rel=1e-4), name
    got, shipped = got["horizontal"], shipped["horizontal"]
    assert got["steps"] == shipped["steps"]
    assert got["out_of_reach"] == shipped["out_of_reach"] == len(shipped["steps"])  # every one of them
    for k in ("needed_rad_s2", "reachable_rad_s2"):
        assert np.allclose(got[k], shipped[k], rtol=1e-4), k


def test_the_reflected_demo_is_an_isometric_copy_at_zero_gw():
    # Theorem 1 on the maze pair, as gw_alignment.py poses it: the expert demo's actions, reflected,
    # retrace the demo's mirror image in the reflected maze (candidates() drops a copy that does not)
    # and reach the goal at GW² 0 under the pair's settings, where random actions do not.
    from gwil_jax import demos, run
    from gwil_jax.gwil import GWILConfig, make_gwil

    alignment = load_script("gw_alignment")
    expert_env, agent_env = run.PAIRS["maze_reflected"]
    demo = demos.load(demos.shipped(expert_env))
    settings = run.PAIR_SETTINGS["maze_reflected"]
    length = settings["episode_length"]
    trajectories = alignment.candidates(agent_env, [], 0, length, expert_env, demo)
    assert trajectories[alignment.MIRROR][2] > 0  # the goal's sparse reward
    for state_only in (False, True):
        cfg = GWILConfig(expert_env=expert_env, agent_env=agent_env, subsample=4,
                         **{**settings, "state_only": state_only})
        gwil = make_gwil(cfg, demo)
        gw2 = {name: float(gwil.gw_rewards(alignment.as_episode(obs, action, length))[1].cost[0])
               for name, (obs, action, _) in trajectories.items() if name in (alignment.MIRROR, "random actions")}
        assert abs(gw2[alignment.MIRROR]) < 1e-6 and gw2["random actions"] > 0.01, (state_only, gw2)


def test_maze_goal_discovery_reproduces_its_shipped_result(tmp_path):
    out = tmp_path / "discovery.json"
    load_script("maze_goal_discovery").main(["--out", str(out)])
    with open(os.path.join(ROOT, "experiments", "results", "maze_goal_discovery.json")) as f:
        shipped = json.load(f)
    table = json.loads(out.read_text())
    assert table == shipped  # a maze log shipped since the JSON was written would show here
    # The README's claim: no run whose evaluations never reached the goal had a training episode reach it.
    never = [run for run in table.values() if run["first_eval_goal"] is None]
    assert never and all(run["first_training_goal"] is None for run in never)
    # And its tally of seeds at the goal in an evaluation, on the 2-core CPU and on GPUs (H100, H200).
    for device, tally in (("-cpu-", (6, 129)), ("-h", (9, 210))):
        runs = [run for name, run in table.items() if name.startswith("gwil-maze_reflected" + device)]
        assert (sum(r["seeds_at_goal"] for r in runs), sum(r["seeds"] for r in runs)) == tally, device


def test_maze_corners_counts_each_seed_once_and_reproduces_its_shipped_result(tmp_path):
    corners = load_script("maze_corners")
    np.testing.assert_allclose(corners.corners(), [0.52 / 1.48, 0.96 / 1.48], rtol=1e-5)

    def row(furthest, final, goal):
        return {"goal": goal, "max_progress": furthest, "final_progress": final, "final_position": [0.1, 0.2]}

    first, second, out = tmp_path / "a.json", tmp_path / "b.json", tmp_path / "out.json"
    first.write_text(json.dumps({"rows": {"reflected maze expert demo": row(0.97, 0.97, True),
                                          "run seed 0": row(0.36, 0.36, False)}}))
    second.write_text(json.dumps({"rows": {"the same seed again": row(0.36, 0.36, False),
                                           "run seed 1": row(0.97, 0.97, True), "run seed 2": row(0.5, 0.1, False)}}))
    corners.main([str(first), str(second), "--out", str(out)])
    table = json.loads(out.read_text())
    assert (table["seeds"], table["missed"]) == (3, 2)
    assert table["near_corners"] == {"furthest": [1, 0], "final": [1, 0]}
    corners.main(["--out", str(out)])
    with open(os.path.join(ROOT, "experiments", "results", "maze_corners.json")) as f:
        assert json.loads(out.read_text()) == json.load(f)  # a maze_paths result shipped since would show here


def test_maze_objective_rank_ranks_seeds_by_gw2_against_progress_and_reproduces_its_shipped_result(tmp_path):
    rank = load_script("maze_objective_rank")

    def log(name, gw2_per_seed, last_eval=2, iterations=2):
        rows = [{"iteration": i, **({"eval/gw2_per_seed": gw2_per_seed} if i == last_eval else {})}
                for i in range(1, iterations + 1)]
        path = tmp_path / f"gwil-{name}.jsonl"
        path.write_text("".join(json.dumps(r) + "\n" for r in rows))
        return str(path)

    progress, goal = [0.1, 0.9, 0.5, 0.0], [False, True, False, False]
    paths = tmp_path / "paths.json"
    paths.write_text(json.dumps({"rows": {f"four seed {s}": {"max_progress": p, "goal": g}
                                          for s, (p, g) in enumerate(zip(progress, goal))}}))
    logs = [log("four", [0.3, 0.1, 0.2, 0.4]), log("two", [0.1, 0.2]),
            log("four-stale", [0.3, 0.1, 0.2, 0.4], last_eval=1), log("unmeasured", [0.3, 0.1, 0.2, 0.4])]
    out = tmp_path / "rank.json"
    rank.main([*logs, "--paths", str(paths), "--out", str(out)])
    table = json.loads(out.read_text())
    assert table["gwil-four.jsonl"] == {"seeds": 4, "iteration": 2, "spearman": pytest.approx(-1.0),
                                        "seed_by_objective": 1, "its_progress": 0.9, "its_progress_rank": 1,
                                        "it_reaches_goal": True, "seeds_at_goal": 1}
    assert [table[f"gwil-{n}.jsonl"]["skipped"] for n in ("two", "four-stale", "unmeasured")] == [
        "2 seed(s)", "last evaluation at iteration 1, the final policy's is 2", "no maze_paths rows for its seeds"]
    rank.main(["--out", str(out)])
    with open(os.path.join(ROOT, "experiments", "results", "maze_objective_rank.json")) as f:
        assert json.loads(out.read_text()) == json.load(f)  # a maze log or paths result shipped since would show
    # --alignment pools the seeds a gw_alignment.py table scores across runs, beside the own expert's score,
    # found by the row name gw_alignment.py gives it.
    assert rank.AGENT_EXPERT == load_script("gw_alignment").AGENT_EXPERT
    alignment = tmp_path / "alignment.json"
    scores = {f"four seed {s}": {"ramp/state": v} for s, v in enumerate([0.3, 0.1, 0.2, 0.4])}
    alignment.write_text(json.dumps({"table": {**scores, "unplaced seed 0": {"ramp/state": 0.0},
                                               rank.AGENT_EXPERT: {"ramp/state": 0.25}}}))
    rank.main(["--alignment", str(alignment), "--paths", str(paths), "--out", str(out)])
    assert json.loads(out.read_text())["alignment.json"] == {
        "column": "ramp/state", "seeds": 4, "spearman": pytest.approx(-1.0), "seeds_at_goal": 1,
        "goal_seed_ranks": [1], "seeds_below_agent_expert": 2, "furthest_of_lowest_10": [0.9, 0.5, 0.1, 0.0]}
    with pytest.raises(SystemExit):
        rank.main(["--alignment", str(alignment), "--paths", str(paths), "--column", "mixed/state", "--out", str(out)])
    results = os.path.join(ROOT, "experiments", "results")
    anchored = sorted(glob.glob(os.path.join(results, "gw_alignment_maze_reflected_start_anchor_*.json")))
    rank.main(["--alignment", *anchored, "--out", str(out)])
    with open(os.path.join(results, "maze_objective_rank_pooled.json")) as f:
        assert json.loads(out.read_text()) == json.load(f)


def test_maze_walls_hold_a_push_that_leans_on_them_and_frictionless_ones_let_it_slide():
    """maze_stalls.py's reading of a still seed against a wall, in MuJoCo's own step: a push into
    the left wall (0.9) and up along it (0.5) is held all but still by the walls' friction (1), and
    slides up once contacts are frictionless; its classes and nearest wall agree."""
    import mujoco

    stalls = load_script("maze_stalls")
    built = envs.make("point_mass_maze_reflected")
    smooth = envs.make("point_mass_maze_reflected", edit=stalls.frictionless)
    walls = [g for g in range(built.mj_model.ngeom) if built.mj_model.geom(g).name.startswith("wall")]
    assert (built.mj_model.geom_condim[walls] == 3).all() and (smooth.mj_model.geom_condim == 1).all()
    ends = {}
    for name, task in (("built", built), ("smooth", smooth)):
        model, data = task.mj_model, mujoco.MjData(task.mj_model)
        data.qpos[:] = np.asarray(task.start)
        positions, velocities = [], []
        for _ in range(100):
            data.ctrl[:] = (-0.9, 0.5)
            mujoco.mj_step(model, data)
            positions.append(data.qpos[:2].copy())
            velocities.append(data.qvel[:2].copy())
        last = slice(-stalls.LAST_STEPS, None)
        ends[name] = (np.array(positions)[last], np.array(velocities)[last])
        gap, normal = stalls.nearest_wall(model, ends[name][0][-1])
        assert gap < stalls.WALL_GAP and np.allclose(normal, [1.0, 0.0], atol=1e-6), (name, gap, normal)
    assert stalls.classify(built.mj_model, *ends["built"], reached=False) == "still against a wall"
    assert np.ptp(ends["built"][0][:, 1]) < 2e-3  # soft contacts creep: 2.4 mm/s
    assert stalls.classify(smooth.mj_model, *ends["smooth"], reached=False) == "moving"
    assert np.ptp(ends["smooth"][0][:, 1]) > 0.05  # up the wall at about 0.5 × 0.3 m/s
    assert stalls.classify(built.mj_model, *ends["built"], reached=True) == "goal"
    away = np.tile([[0.2, 0.25]], (stalls.LAST_STEPS, 1))  # the reflected maze's crossing, clear of walls
    assert stalls.classify(built.mj_model, away, np.zeros_like(away), reached=False) == "still in free space"


def test_maze_stalls_reproduces_its_shipped_rows_and_counts(tmp_path):
    """One shipped run's two seeds (one still against the top wall, one moving) as the shipped
    result has them, and the shipped counts are those of its rows."""
    stalls = load_script("maze_stalls")
    out = tmp_path / "stalls.json"
    stalls.main(["--policy", os.path.join(ROOT, "experiments", "policies", "maze_reflected-cpu-pair-settings-seeds0-1"),
                 "--out", str(out)])
    with open(os.path.join(ROOT, "experiments", "results", "maze_stalls.json")) as f:
        shipped = json.load(f)
    got = json.loads(out.read_text())["rows"]
    assert len(got) == 2
    for name, row in got.items():
        for side, summary in row.items():
            want = shipped["rows"][name][side]
            assert summary["class"] == want["class"] and summary["goal_step_in_task_episode"] is None
            assert summary.keys() == want.keys()
            for k in summary.keys() - {"class", "goal_step_in_task_episode"}:
                np.testing.assert_allclose(summary[k], want[k], rtol=1e-3, atol=1e-4, err_msg=f"{name} {side} {k}")
    assert [r["as built"]["class"] for r in got.values()] == ["still against a wall", "moving"]
    for side, counts in shipped["counts"].items():
        assert counts == {c: sum(r[side]["class"] == c for r in shipped["rows"].values()) for c in stalls.CLASSES}
    assert sum(shipped["counts"]["as built"].values()) == shipped["seeds"] == len(shipped["rows"])


def test_objective_tracking_reproduces_its_shipped_result(tmp_path):
    out = tmp_path / "tracking.json"
    load_script("objective_tracking").main(["--out", str(out)])
    with open(os.path.join(ROOT, "experiments", "results", "objective_tracking_pendulum_cartpole.json")) as f:
        assert json.loads(out.read_text()) == json.load(f)  # a pole-only log shipped since would show here


def test_objective_tracking_adds_the_fused_terms_each_seed_was_trained_with():
    tracking = load_script("objective_tracking").tracking
    # Two seeds, four evaluations; the first (untrained) is left out of the correlations. The GW²
    # alone rises with the return, the anchor's cost falls faster: the objective falls with it.
    returns = [[90.0, 80.0], [10.0, 20.0], [50.0, 60.0], [100.0, 200.0]]
    gw2 = [[0.5, 0.5], [0.01, 0.02], [0.03, 0.04], [0.05, 0.06]]
    anchor = [[0.0, 0.0], [1.0, 0.9], [0.5, 0.4], [0.1, 0.0]]
    rows = [{"iteration": 5 * i + 1, "eval/true_return_per_seed": ret, "eval/gw2_per_seed": g,
             "eval/anchor_term": sum(a) / 2, "eval/anchor_term_per_seed": a}
            for i, (ret, g, a) in enumerate(zip(returns, gw2, anchor))]
    found = tracking(rows)
    assert (found["points"], found["seeds"], found["fused_terms"]) == (6, 2, ["anchor_term"])
    assert found["spearman_gw2"][0] == pytest.approx(1.0) and found["spearman_objective"][0] == pytest.approx(-1.0)
    assert found["best_median_return"] == [16, 150.0] and found["last_median_return"] == [16, 150.0]
    rows[2]["eval/true_return_per_seed"] = [500.0, 500.0]
    assert tracking(rows)["best_median_return"] == [11, 500.0]
    # A term logged without its per-seed values cannot be added per seed: no objective, not a wrong one.
    assert tracking([{k: v for k, v in r.items() if k != "eval/anchor_term_per_seed"} for r in rows]
                    )["spearman_objective"] is None
    never = [dict(r, **{"eval/true_return_per_seed": [0.0, 0.0]}) for r in rows]  # a maze that never arrives
    assert tracking(never)["spearman_gw2"] is None and tracking(never)["spearman_objective"] is None
    with pytest.raises(ValueError, match="at least 3 evaluations"):
        tracking(rows[:2])


def test_read_logs_keeps_two_runs_of_the_same_file_name_and_refuses_a_file_that_is_no_log(tmp_path):
    read_logs = load_script("loop").read_logs
    for run, iterations in (("a", 2), ("b", 3)):
        (tmp_path / run).mkdir()
        (tmp_path / run / "metrics.jsonl").write_text("".join(f'{{"iteration": {i}}}\n' for i in range(iterations)))
    paths = [str(tmp_path / run / "metrics.jsonl") for run in "ab"]
    assert {name: len(rows) for name, rows in read_logs(argparse.ArgumentParser(), paths).items()} == dict(
        zip(paths, (2, 3)))
    (tmp_path / "notes.jsonl").write_text("not json\n{}\n")
    with pytest.raises(SystemExit):
        read_logs(argparse.ArgumentParser(), [str(tmp_path / "notes.jsonl")])


def test_run_policies_loads_every_seed_and_refuses_a_directory_that_is_no_run_or_of_another_task(tmp_path, capsys):
    loop = load_script("loop")
    run_dir = os.path.join(ROOT, "experiments", "policies", "maze_reflected-cpu-start-anchor-4-seeds0-1")
    cfg, acts = loop.run_policies(argparse.ArgumentParser(), run_dir, "point_mass_maze_reflected")
    assert cfg["seeds"] == len(acts) == 2 and not np.allclose(acts[0](np.zeros(6)), acts[1](np.zeros(6)))
    for given, task, why in ((str(tmp_path), None, "config.json not found"),
                             (run_dir, "walker_walk", "trained point_mass_maze_reflected, not walker_walk")):
        with pytest.raises(SystemExit):
            loop.run_policies(argparse.ArgumentParser(), given, task)
        assert why in capsys.readouterr().err


def test_maze_goal_discovery_reads_a_training_goal_from_a_shorter_episode():
    discovery = load_script("maze_goal_discovery").discovery
    rows = [{"iteration": 1, "episode_length": 300.0, "eval/terminated": 0.0, "eval/terminated_per_seed": [0, 0, 0]},
            {"iteration": 2, "episode_length": 290.0},  # an episode ended early: in the goal
            {"iteration": 3, "episode_length": 300.0, "eval/terminated": 0.25,
             "eval/terminated_per_seed": [0, 0.75, 0]},
            {"iteration": 4, "episode_length": 390.0, "horizon": 400,  # a longer horizon's phase
             "eval/terminated": 0.0, "eval/terminated_per_seed": [0, 0, 0]}]
    found = discovery(rows)
    assert (found["first_training_goal"], found["training_goal_iterations"]) == (2, 2)
    assert (found["first_eval_goal"], found["eval_goal_share"], found["evaluations"]) == (3, 1 / 3, 3)
    assert (found["seeds_at_goal"], found["seeds"]) == (1, 3)  # seed 1 arrived once, then lost it
    no_seeds = discovery([{k: v for k, v in r.items() if k != "eval/terminated_per_seed"} for r in rows])
    assert (no_seeds["seeds_at_goal"], no_seeds["seeds"]) == (None, None)
    assert found["seeds_at_training_goal"] is None  # a log from before per-seed training rows
    per_seed = [[300.0] * 3, [300.0, 270.0, 300.0], [300.0] * 3, [400.0, 400.0, 370.0]]  # means as above
    found = discovery([dict(r, episode_length_per_seed=lengths) for r, lengths in zip(rows, per_seed)])
    assert found["seeds_at_training_goal"] == 2  # seed 1 at 300 steps, seed 2 only at the longer horizon
    # An episode that reaches the goal on the horizon's last step lasts the horizon: its reward tells.
    last_step = [dict(r, true_return=0.0, true_return_per_seed=[0.0] * 3,
                      episode_length_per_seed=lengths) for r, lengths in zip(rows, per_seed)]
    last_step[0].update(true_return=0.25, true_return_per_seed=[0.75, 0.0, 0.0])  # seed 0, at step 300
    found = discovery(last_step)
    assert (found["first_training_goal"], found["training_goal_iterations"]) == (1, 3)
    assert found["seeds_at_training_goal"] == 3


def test_seed_selection_copies_the_lowest_gw2_seed_over_the_highest_and_keeps_every_key():
    import flax
    import jax.numpy as jnp

    selection = load_script("seed_selection")
    gw2 = [0.3, 0.1, 0.5, 0.2]
    assert selection.copy_sources(gw2, 1).tolist() == [0, 1, 1, 3]
    assert selection.copy_sources(gw2, 2).tolist() == [1, 1, 1, 3]
    assert selection.copy_sources(gw2, 10).tolist() == [1, 1, 1, 1]  # the best seed is never replaced

    @flax.struct.dataclass
    class State:
        params: jnp.ndarray
        key: jnp.ndarray

    state = State(params=jnp.arange(8.0).reshape(4, 2), key=jnp.arange(4))
    taken = selection.take_seeds(state, jnp.asarray(selection.copy_sources(gw2, 1)))
    np.testing.assert_array_equal(taken.params, [[0, 1], [2, 3], [2, 3], [6, 7]])
    np.testing.assert_array_equal(taken.key, [0, 1, 2, 3])


def test_maze_novelty_bonus_counts_the_buffer_and_the_new_episodes_per_cell():
    import jax.numpy as jnp

    from envs import maze
    from gwil_jax import replay

    novelty = load_script("maze_novelty")
    grid = 4
    corners = jnp.array([[-maze.HALF, -maze.HALF], [maze.HALF, maze.HALF], [-0.05, 0.05], [0.3, -0.3]])
    np.testing.assert_array_equal(novelty.cell_of(corners, grid), [0, 15, 6, 12])

    def obs_at(xy):  # the maze's observation: velocity, position, goal
        xy = np.asarray(xy, np.float32)
        return np.concatenate([np.zeros_like(xy), xy, np.zeros_like(xy)], -1)

    buffer = replay.init(10, 6, 2)  # 3 filled rows: two in cell 0, one in cell 15; 7 empty rows at (0, 0)
    rows = obs_at([[-0.35, -0.35], [-0.3, -0.3], [0.35, 0.35]])
    buffer = replay.insert(buffer, replay.Transition(rows, np.zeros((3, 2)), np.zeros(3), np.ones(3), rows,
                                                     np.ones(3)))
    np.testing.assert_array_equal(np.asarray(novelty.visit_counts(buffer, grid))[[0, 15, 10]], [2, 1, 0])
    # One episode: cell 0, cell 15, cell 10 twice, then a step after its end in cell 10.
    ep = {"obs": jnp.asarray(obs_at([[[-0.35, -0.35], [0.35, 0.35], [0.1, 0.1], [0.1, 0.1], [0.1, 0.1]]])),
          "alive": jnp.array([[1.0, 1.0, 1.0, 1.0, 0.0]])}
    beta = 2.0
    counts = np.array([3, 2, 2, 2, 2])  # the buffer's and the episode's own steps before its end
    np.testing.assert_allclose(novelty.novelty_bonus(beta, grid)(buffer, ep)[0], beta * (counts ** -0.5 - 1),
                               rtol=1e-6)
    # Counting each episode's own steps: a second episode rests in cell 10 and leaves the first's counts alone.
    two = {"obs": jnp.concatenate([ep["obs"], jnp.asarray(obs_at([[[0.1, 0.1]] * 5]))]),
           "alive": jnp.concatenate([ep["alive"], jnp.ones((1, 5))])}
    own = np.array([[1, 1, 2, 2, 2], [5, 5, 5, 5, 5]])
    np.testing.assert_allclose(novelty.novelty_bonus(beta, grid, "episode")(buffer, two), beta * (own ** -0.5 - 1),
                               rtol=1e-6)
    with pytest.raises(ValueError, match="count must be one of"):
        novelty.novelty_bonus(beta, grid, "seed")


def test_experiment_loop_evaluates_on_schedule_and_lets_a_hook_change_the_state(tmp_path):
    import collections

    loop = load_script("loop")
    State = collections.namedtuple("State", "iteration env_steps value")

    def iteration(state):
        return State(state.iteration + 1, state.env_steps + 10, state.value), {"gw2": state.value * 0.5}

    def evaluate(state, keys):
        assert keys.shape[0] == 2
        return {"eval/gw2": state.value, "eval/terminated": np.zeros(2)}

    def halve(i, state, row):
        row["halved"] = i
        return state._replace(value=state.value / 2)

    assert loop.split_argv(["--a", "1", "--", "--pair", "x"]) == (["--a", "1"], ["--pair", "x"])
    assert loop.split_argv(["--a"]) == (["--a"], [])
    log_path = tmp_path / "metrics.jsonl"
    with open(log_path, "w") as log:
        state = loop.train(iteration, evaluate, State(np.zeros(2, int), np.zeros(2, int), np.array([4.0, 8.0])), 7,
                           3, np.zeros(2, np.uint32), log, 0.0, fields={"phase": "p"}, first_eval=True,
                           on_eval=halve)
    rows = [json.loads(line) for line in log_path.read_text().splitlines()]
    assert [r["iteration"] for r in rows] == list(range(1, 8)) and rows[-1]["env_steps"] == 140
    assert [r["iteration"] for r in rows if "eval/gw2" in r] == [1, 3, 6, 7]
    assert [r.get("halved") for r in rows] == [1, None, 3, None, None, 6, 7]
    assert list(rows[0])[0] == "phase" and rows[3]["gw2"] == 0.75  # half the mean of [1, 2], halved twice
    np.testing.assert_allclose(state.value, [0.25, 0.5])


def test_reward_terms_prices_each_factor_of_the_cartpole_reward():
    from gwil_jax.evaluate import Episode

    breakdown = load_script("reward_terms").breakdown
    # Three steps acted in states whose pole hangs, is horizontal, then up (cos -1, 0, 1), the cart
    # at 0.5 m and a force of 0.4 in the last; each step's reward is the product of its factors.
    terms = {"upright": np.array([0.5, 1.0, 1.0]), "centered": np.array([1.0, 0.8, 0.8]),
             "small_control": np.array([1.0, 1.0, 0.9]), "small_velocity": np.array([1.0, 1.0, 0.5])}
    reward = terms["upright"] * terms["centered"] * terms["small_control"] * terms["small_velocity"]
    obs = np.array([[0.0, -1.0, 0, 0, 0], [0.0, 0.0, 1, 0, 0], [0.5, 1.0, 0, 0, 0]])
    ep = Episode(np.zeros((3, 2)), obs, np.array([[0.0], [0.0], [0.4]]), reward, terms)
    row = breakdown(ep)
    assert row["return"] == pytest.approx(0.5 + 0.8 + 0.36)
    # Each factor set to 1 alone: upright at step 0 adds 0.5; centered at steps 1 and 2, 0.2 + 0.09.
    assert row["lost_to"] == pytest.approx({"upright": 0.5, "centered": 0.29, "small_control": 0.04,
                                            "small_velocity": 0.36})
    assert (row["first_upright_step"], row["upright_fraction"]) == (2, pytest.approx(1 / 3))
    assert row["mean_abs_cart_x_upright_m"] == pytest.approx(0.5)
    assert row["mean_abs_force_upright"] == pytest.approx(0.4)
    with pytest.raises(AssertionError):  # factors that are not the reward
        breakdown(ep._replace(reward=reward + 0.1))
