"""The MJX tasks against dm_control (the reference simulator), the maze's mirror symmetry,
and batching / auto-reset through brax's wrappers. CPU, short rollouts."""

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from brax.envs import training as brax_training

import envs
from envs import maze

suite = pytest.importorskip("dm_control.suite")

# (task, settings, steps checked, max |qpos error| measured there × ~10, reward-sum tolerance).
# MJX in float32 vs MuJoCo in float64. The FAST settings (4 solver / 8 line-search iterations,
# floor-only contacts) cost the walker its trajectory after ~20 contact-rich steps (error 0.04
# at step 25, ~1 at step 50 from a random fall), so for it only the first 10 steps are held
# to the state tolerance; its 50-step reward sum stayed within 2 %. Cheetah as shipped measured
# the same as FAST here (qpos error 2.5e-7 vs 5.5e-7 at step 50), so only FAST (its default) runs;
# the walker as shipped held 50 steps to 5e-3 (`("walker_walk", envs.AS_SHIPPED, 50, 5e-3, 0.02)`,
# left out of the suite for its 35 s compile: the same model as the FAST row, other solver settings).
ROLLOUTS = [
    ("pendulum_swingup", None, 50, 1e-5, 0.02),
    ("cartpole_swingup", None, 50, 1e-5, 0.02),
    ("cheetah_run", envs.FAST, 50, 1e-5, 0.02),
    ("walker_walk", envs.FAST, 10, 1e-4, 0.03),
]

# m: `Task.travelled` against the root's x over the rollout (the walker's measured 0.019 at 50 steps).
TRAVEL_TOL = {"cheetah_run": 1e-5, "walker_walk": 0.03}


def _flat(observation):
    return np.concatenate([np.ravel(v) for v in observation.values()])


@functools.lru_cache(maxsize=None)
def _compiled(name, settings):
    """The task and three jitted functions, each compiled once per task (~10 s each for the
    cheetah and walker): its state at a physics state (qpos, qvel, ctrl), laid out as `reset`
    lays it out (`env.state_at`) so that `step` sees one pytree structure throughout; its step;
    its true reward."""
    env = envs.make(name, **({} if settings is None else {"settings": settings}))
    state_at = jax.jit(lambda qpos, qvel, ctrl: env.state_at(env.pipeline_init(qpos, qvel, ctrl=ctrl)))
    reward = jax.jit(lambda data, action, info: env.reward_terms(data, action, info)[0])
    return env, state_at, jax.jit(env.step), reward


def _state_at(env, state_at, dm, ctrl=None):
    """Our env state at dm_control's current physics state."""
    ctrl = np.zeros(env.action_size) if ctrl is None else ctrl
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    return state_at(f32(dm.physics.data.qpos), f32(dm.physics.data.qvel), f32(ctrl))


@pytest.mark.parametrize("name,settings,steps,qpos_tol,reward_rtol", ROLLOUTS)
def test_dm_control_parity(name, settings, steps, qpos_tol, reward_rtol):
    env, state_at, step, reward_at = _compiled(name, settings)
    dm = suite.load(*envs.DM_CONTROL_NAMES[name], task_kwargs={"random": 1})
    ts = dm.reset()
    state = _state_at(env, state_at, dm)
    np.testing.assert_allclose(state.obs, _flat(ts.observation), atol=1e-4)

    actions = np.random.default_rng(0).uniform(-1, 1, size=(50, env.action_size))
    ours, theirs, errors, obs, qpos = [], [], [], [], []
    for action in actions:
        ts = dm.step(action)
        state = step(state, jnp.asarray(action, jnp.float32))
        ours.append(float(state.reward)), theirs.append(ts.reward)
        errors.append(np.abs(dm.physics.data.qpos - np.asarray(state.pipeline_state.qpos)).max())
        obs.append(np.asarray(state.obs)), qpos.append(np.asarray(state.pipeline_state.qpos))
    assert max(errors[:steps]) < qpos_tol, errors
    assert abs(sum(ours) - sum(theirs)) <= reward_rtol * max(abs(sum(theirs)), 1.0), (sum(ours), sum(theirs))
    # Videos render demonstrations from their observations: that inverse must be exact (angles up
    # to whole turns; the cheetah's unobserved root x is integrated, so only its other joints).
    recovered = env.qpos_from_obs(np.stack(obs))
    if recovered is not None:
        diff = (recovered - np.stack(qpos))[:, 1:] if name == "cheetah_run" else recovered - np.stack(qpos)
        np.testing.assert_allclose((diff + np.pi) % (2 * np.pi) - np.pi, 0.0, atol=1e-5)
    if env.x_velocity_dim is not None:  # a runner: the x it does not observe, from the velocity it does
        x = np.stack(qpos)[:, env.mj_model.joint("rootx").qposadr[0]]
        # Exact for one physics step per env step (the cheetah); the walker takes 10 per env step.
        np.testing.assert_allclose(env.travelled(np.stack(obs)), x - x[0], atol=TRAVEL_TOL[name])
    if steps == 50:  # same observation and reward as dm_control after the same steps
        np.testing.assert_allclose(state.obs, _flat(ts.observation), atol=max(1e-4, 10 * qpos_tol))

    # At one and the same physics state (dm_control's), observation and reward agree to 1e-4.
    same = _state_at(env, state_at, dm, ctrl=actions[-1])
    np.testing.assert_allclose(same.obs, _flat(ts.observation), atol=1e-4)
    reward = reward_at(same.pipeline_state, jnp.asarray(actions[-1], jnp.float32), state.info)
    np.testing.assert_allclose(float(reward), dm.task.get_reward(dm.physics), atol=1e-4)


def test_cartpole_rail_limit_matches_dm_control():
    """The cartpole's default of 4 solver / 8 line-search iterations at its one constraint:
    driven 0.16 past the rail's soft limit and back, it stays on dm_control's trajectory."""
    env, state_at, step, _ = _compiled("cartpole_swingup", None)
    assert env.mj_model.opt.iterations == 4
    dm = suite.load("cartpole", "swingup", task_kwargs={"random": 1})
    dm.reset()
    state = _state_at(env, state_at, dm)
    errors, cart = [], []
    for t in range(200):
        action = np.array([1.0 if t < 120 else -1.0])
        dm.step(action)
        state = step(state, jnp.asarray(action, jnp.float32))
        errors.append(np.abs(dm.physics.data.qpos - np.asarray(state.pipeline_state.qpos)).max())
        cart.append(dm.physics.data.qpos[0])
    assert max(cart) > 1.9  # the limit (1.8) was active
    assert max(errors) < 5e-4, max(errors)  # measured 6.5e-5, the same as with 100 / 50


def test_initial_state_distributions_match_dm_control():
    """Same marginal ranges as dm_control's initialize_episode (pendulum, cartpole)."""
    keys = jax.random.split(jax.random.PRNGKey(0), 256)
    pend = envs.make("pendulum_swingup")
    q = jax.vmap(lambda k: pend.initial_state(k)[0])(keys)
    assert float(q.min()) >= -np.pi and float(q.max()) < np.pi and float(q.std()) > 1.5
    q, v = envs.make("pendulum_swingup", start="down").initial_state(keys[0])
    np.testing.assert_allclose(np.asarray(q), [np.pi], rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(v), [0.0])
    with pytest.raises(ValueError, match="start must be"):
        envs.make("pendulum_swingup", start="up")
    cart = envs.make("cartpole_swingup")
    q, v = jax.vmap(cart.initial_state)(keys)
    np.testing.assert_allclose(q.mean(0), [0.0, np.pi], atol=3e-3)
    np.testing.assert_allclose(q.std(0), [0.01, 0.01], rtol=0.2)
    np.testing.assert_allclose(v.std(0), [0.01, 0.01], rtol=0.2)


@pytest.fixture(scope="module")
def mazes():
    return envs.make("point_mass_maze"), envs.make("point_mass_maze_reflected")


@functools.partial(jax.jit, static_argnums=())
def _steer(obs, waypoints):
    """A scripted controller along the corridor: head for the next waypoint."""
    pos = obs[2:4]
    lengths = jnp.linalg.norm(jnp.diff(waypoints, axis=0), axis=1)
    fractions = jnp.cumsum(lengths) / lengths.sum()
    k = jnp.minimum(jnp.searchsorted(fractions, maze.corridor_progress(pos, waypoints) + 1e-3), len(lengths) - 1)
    return jnp.clip(10.0 * (waypoints[k + 1] - pos) - 2.0 * obs[:2], -1.0, 1.0)


def test_reflected_maze_is_the_mirror_image(mazes):
    plain, mirrored = mazes
    R = jnp.tile(plain.reflection * mirrored.reflection, 3)  # diag(1, -1, 1, -1, 1, -1)
    np.testing.assert_allclose(mirrored.start, plain.start * jnp.array([1, -1]))
    np.testing.assert_allclose(mirrored.goal, plain.goal * jnp.array([1, -1]))
    walls = lambda env: np.asarray(env.mj_model.geom_pos[[env.mj_model.geom(f"wall{i}").id for i in range(5)]])  # noqa: E731
    np.testing.assert_allclose(walls(mirrored), walls(plain) * np.array([1, -1, 1]))

    # Jitted: MJX's reset run op by op takes ~25 s on 2 CPU cores, compiled ~2 s.
    a, b = jax.jit(plain.reset)(jax.random.PRNGKey(0)), jax.jit(mirrored.reset)(jax.random.PRNGKey(1))
    np.testing.assert_allclose(b.obs, a.obs * R, atol=1e-6)

    @jax.jit
    def drive(a, b):
        """600 steps of the scripted path in both mazes (each frozen once done), one scan."""

        def one(carry, _):
            a, b = carry
            action = _steer(a.obs, plain.waypoints)
            new_a, new_b = plain.step(a, action), mirrored.step(b, action * jnp.array([1.0, -1.0]))
            keep = lambda old, new: jax.tree.map(lambda o, n: jnp.where(old.done > 0, o, n), old, new)  # noqa: E731
            a, b = keep(a, new_a), keep(b, new_b)
            return (a, b), (a.obs, b.obs, a.pipeline_state.qpos, a.done, b.done)

        return jax.lax.scan(one, (a, b), None, length=600)

    (a, b), (obs_a, obs_b, qpos, done_a, done_b) = drive(a, b)
    # The scripted path hits walls: contacts are mirrored too.
    np.testing.assert_allclose(obs_b, obs_a * R, atol=1e-4)
    np.testing.assert_allclose(plain.qpos_from_obs(np.asarray(obs_a)), qpos, atol=1e-7)
    # Reaching the goal ends the episode, with the sparse reward, in both mazes at the same step.
    assert float(a.done) == 1.0, "the scripted path did not reach the goal in 600 steps"
    np.testing.assert_array_equal(done_a, done_b)
    assert float(a.metrics["reward/sparse"]) == 1.0 and float(a.reward) == 1.0
    assert float(a.metrics["reward/progress"]) > 0.95


def _frictionless(spec):
    for geom in spec.geoms:
        geom.condim = 1


def test_maze_follows_mujocos_own_step_through_wall_contacts(mazes):
    """The mazes have no dm_control counterpart: their reference is MuJoCo's C `mj_step` on the
    same model. Pushed into the outer walls and the divider (contacts on most steps), MJX at the
    mazes' settings stays within 1e-5 of it (measured 7.6e-7 and 5.4e-6, mujoco 4.2), and so does
    the reflected maze with frictionless contacts (`edit`, as experiments/maze_stalls.py builds
    it: 1.7e-6)."""
    pushes = [(-1, 0), (0, 1), (1, 0), (0, -1), (1, 1), (-1, -1)]
    actions = np.concatenate([np.tile(np.array(p, np.float32), (80, 1)) for p in pushes])
    # Without friction the diagonal pushes slide off along the walls: fewer steps in contact.
    smooth = envs.make("point_mass_maze_reflected", edit=_frictionless)
    for env, least_contact_steps in ((mazes[0], 160), (mazes[1], 160), (smooth, 80)):

        @jax.jit
        def positions(state):
            def one(state, action):
                state = env.step(state, action)
                return state, state.pipeline_state.qpos

            return jax.lax.scan(one, state, jnp.asarray(actions))[1]

        mjx_qpos = np.asarray(positions(jax.jit(env.reset)(jax.random.PRNGKey(0))))
        model = env.mj_model
        data = mujoco.MjData(model)
        data.qpos[:] = np.asarray(env.start)
        c_qpos, contact_steps = [], 0
        for action in actions:
            data.ctrl[:] = action
            mujoco.mj_step(model, data)
            c_qpos.append(data.qpos.copy())
            contact_steps += data.ncon > 0
        assert contact_steps > least_contact_steps, contact_steps
        np.testing.assert_allclose(mjx_qpos, np.array(c_qpos), atol=1e-5)


def test_maze_dense_reward_and_bad_reward_name():
    dense = envs.make("point_mass_maze", reward="dense")
    state = jax.jit(dense.reset)(jax.random.PRNGKey(0))  # jitted, as above
    state = jax.jit(dense.step)(state, jnp.array([0.0, -1.0]))  # into the corridor: progress > 0
    assert -1.0 < float(state.reward) < -0.9
    with pytest.raises(ValueError, match="reward must be"):
        envs.make("point_mass_maze", reward="shaped")
    with pytest.raises(ValueError, match="unknown task"):
        envs.make("hopper_hop")


def test_vmap_step_equals_single_steps_and_auto_reset():
    env, _, single_step, _ = _compiled("cartpole_swingup", None)  # the parity test's compiled step
    wrapped = brax_training.wrap(env, episode_length=5, action_repeat=1)  # Episode+Vmap+AutoReset
    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    state = jax.jit(wrapped.reset)(keys)
    step = jax.jit(wrapped.step)
    actions = jax.random.uniform(jax.random.PRNGKey(1), (5, 4, 1), minval=-1, maxval=1)

    single_reset = jax.jit(env.reset)
    singles = [single_reset(k) for k in keys]
    first_obs = state.obs
    for t in range(5):
        state = step(state, actions[t])
        singles = [single_step(s, actions[t, i]) for i, s in enumerate(singles)]
        if t < 4:
            for i, s in enumerate(singles):
                np.testing.assert_allclose(state.obs[i], s.obs, atol=1e-6)
                np.testing.assert_allclose(state.reward[i], s.reward, atol=1e-6)
    # Step 5 ends the episode: done is set and the state is back at the first observation.
    np.testing.assert_array_equal(np.asarray(state.done), 1.0)
    np.testing.assert_allclose(state.obs, first_obs, atol=1e-6)
    assert sorted(envs.names()) == envs.names() and "walker_run" in envs.names()

