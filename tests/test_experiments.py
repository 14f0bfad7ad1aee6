"""The experiment scripts behind experiments/README.md reproduce their shipped results, and the
physics their conclusions rest on holds."""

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


def test_maze_goal_discovery_reads_a_training_goal_from_a_shorter_episode():
    discovery = load_script("maze_goal_discovery").discovery
    rows = [{"iteration": 1, "episode_length": 300.0, "eval/terminated": 0.0},
            {"iteration": 2, "episode_length": 290.0},  # an episode ended early: in the goal
            {"iteration": 3, "episode_length": 300.0, "eval/terminated": 0.25},
            {"iteration": 4, "episode_length": 390.0, "horizon": 400}]  # a longer horizon's phase
    found = discovery(rows)
    assert (found["first_training_goal"], found["training_goal_iterations"]) == (2, 2)
    assert (found["first_eval_goal"], found["eval_goal_share"], found["evaluations"]) == (3, 0.5, 2)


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
