"""SAC pieces, the replay buffer, the expert CLI end to end, and exact resume (CPU, tiny)."""

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gwil_jax import checkpoint, demos, policy, replay, sac, train_expert

TINY = ["--env", "pendulum_swingup", "--preset", "cpu", "--iterations", "4", "--num-envs", "4",
        "--episode-length", "20", "--eval-every", "2", "--seed", "3"]


def test_replay_ring_buffer_wraps_and_samples_filled_slots():
    buf = replay.init(5, obs_size=2, action_size=1)
    batch = lambda v, n: replay.Transition(jnp.full((n, 2), v), jnp.full((n, 1), v), jnp.full(n, v),  # noqa: E731
                                           jnp.ones(n), jnp.full((n, 2), v), jnp.ones(n))
    buf = replay.insert(buf, batch(1.0, 3))
    assert int(buf.size) == 3 and int(buf.position) == 3
    assert set(np.asarray(replay.sample(buf, jax.random.PRNGKey(0), 64).reward)) == {1.0}
    buf = replay.insert(buf, batch(2.0, 4))  # wraps: slots 3, 4, 0, 1
    assert int(buf.size) == 5 and int(buf.position) == 2
    np.testing.assert_array_equal(buf.data.reward, [2.0, 2.0, 1.0, 2.0, 2.0])
    with pytest.raises(ValueError, match="cannot insert"):
        replay.insert(buf, batch(3.0, 6))


def test_squashed_gaussian_log_prob():
    mean, log_std = jnp.array([[0.3, -1.0]]), jnp.array([[-0.5, 0.2]])
    action, log_prob = sac._squashed_sample(mean, log_std, jax.random.PRNGKey(1))
    u = jnp.arctanh(action)
    std = jnp.exp(log_std)
    ref = jnp.sum(-0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * jnp.log(2 * jnp.pi) - jnp.log(1 - action**2), -1)
    np.testing.assert_allclose(log_prob, ref, rtol=1e-3)
    assert float(jnp.max(jnp.abs(action))) < 1.0


def test_powerlaw_noise_has_unit_variance_and_pink_noise_keeps_its_direction():
    """White (exponent 0) and pink (1) noise along T steps, even and odd: unit variance and mean 0;
    white draws are independent from one step to the next, pink ones are not."""
    lag1 = lambda x: np.mean(x[:, 1:] * x[:, :-1]) / np.mean(x * x)  # noqa: E731
    for T in (300, 301):
        white, pink = (np.asarray(sac.powerlaw_noise(jax.random.PRNGKey(T), (2000, T), e)) for e in (0.0, 1.0))
        for x in (white, pink):
            assert abs(x.var() - 1.0) < 0.02 and abs(x.mean()) < 0.02, (x.var(), x.mean())
        assert abs(lag1(white)) < 0.02 and lag1(pink) > 0.6, (lag1(white), lag1(pink))


def test_act_with_given_draws_is_the_reparameterised_sample():
    """act(..., noise=z) is tanh(mean + std z): z = 0 gives the deterministic action."""
    agent = sac.make_sac(3, 2, sac.SACConfig(hidden=(8,)))
    actor = agent.init(jax.random.PRNGKey(0)).actor
    obs, z = jnp.ones((4, 3)), jax.random.normal(jax.random.PRNGKey(1), (4, 2))
    mean, log_std = sac.Actor(2, (8,)).apply(actor, obs)
    np.testing.assert_allclose(agent.act(actor, obs, noise=z), jnp.tanh(mean + jnp.exp(log_std) * z), rtol=1e-6)
    np.testing.assert_allclose(agent.act(actor, obs, noise=jnp.zeros((4, 2))),
                               agent.act(actor, obs, deterministic=True))


def test_sac_updates_fit_a_fixed_batch():
    agent = sac.make_sac(3, 1, sac.SACConfig(hidden=(32, 32), critic_lr=1e-3))
    state = agent.init(jax.random.PRNGKey(0))
    k = jax.random.split(jax.random.PRNGKey(1), 3)
    obs = jax.random.normal(k[0], (64, 3))
    batch = replay.Transition(obs, jax.random.uniform(k[1], (64, 1), minval=-1, maxval=1), obs[:, 0],
                              jnp.zeros(64), obs, jnp.ones(64))  # terminal steps: Q must equal reward
    update = jax.jit(agent.update)
    state, first = update(state, batch, jax.random.PRNGKey(2))
    for i in range(200):
        state, last = update(state, batch, jax.random.PRNGKey(i))
    assert float(last["sac/critic_loss"]) < 0.1 * float(first["sac/critic_loss"])
    assert int(state.updates) == 201
    a = agent.act(state.actor, obs, deterministic=True)
    assert a.shape == (64, 1) and float(jnp.max(jnp.abs(a))) <= 1.0


def test_temperature_moves_towards_the_target_entropy():
    """Above the policy's entropy the temperature rises, below it it falls: a tanh-squashed action
    in [-1, 1] has at most log 2 nats per dimension, and the initial policy (std near 1) about 0.67."""
    obs = jax.random.normal(jax.random.PRNGKey(0), (32, 3))
    batch = replay.Transition(obs, jnp.zeros((32, 1)), jnp.zeros(32), jnp.ones(32), obs, jnp.ones(32))
    alphas = {}
    for target in (-5.0, 2.0):
        agent = sac.make_sac(3, 1, sac.SACConfig(hidden=(16,), target_entropy_per_dim=target))
        state = agent.init(jax.random.PRNGKey(0))
        update = jax.jit(agent.update)
        for i in range(20):
            state, metrics = update(state, batch, jax.random.PRNGKey(i))
        alphas[target] = float(metrics["sac/alpha"])
    assert alphas[-5.0] < 1.0 < alphas[2.0], alphas


def _final_actor(run_dir, cfg):
    init = train_expert.compiled(cfg)[1]  # the run's jitted init, already compiled: eager init takes ~24 s
    like = init(jax.random.PRNGKey(0))
    return checkpoint.restore_latest(checkpoint.manager(os.path.join(run_dir, "checkpoints")), like)


def test_expert_cli_trains_records_and_resumes_exactly(tmp_path, capsys, ctrl_c_after_iteration):
    whole, parts, demo = str(tmp_path / "whole"), str(tmp_path / "parts"), str(tmp_path / "demo.npz")
    summary = train_expert.main(TINY + ["--run-dir", whole, "--demo-out", demo])
    err = capsys.readouterr().err  # no terminal under pytest: a progress line per evaluation
    assert "iteration 2/4 (" in err and "iteration 4/4 (" in err and "ret=" in err
    # The pendulum's expert holds each action for 4 task steps: 4 iterations x 4 envs x 4.
    assert summary["iterations"] == 4 and summary["env_steps"] == 64

    d = demos.load(demo)
    assert d.obs.shape == (20, 3) and d.action.shape == (20, 1) and d.reward.shape == (20,)
    assert d.meta["env"] == "pendulum_swingup" and d.meta["training_env_steps"] == 64
    np.testing.assert_allclose(d.obs[0], [-1.0, 0.0, 0.0], atol=1e-6)  # the demo starts hanging down
    # The saved expert loads as a plain policy that re-acts the demo's decisions (every 4th step).
    act = policy.load(whole)
    assert act.env_name == "pendulum_swingup" and act.action_repeat == 4
    np.testing.assert_allclose(act(d.obs[::4]), d.action[::4], atol=1e-5)
    held = d.action.reshape(5, 4)  # every task step is recorded, each action held 4 steps
    np.testing.assert_array_equal(held, np.repeat(held[:, :1], 4, axis=1))
    assert len(np.unique(held[:, 0])) > 1
    np.testing.assert_allclose(d.meta["return"], d.reward.sum(), rtol=1e-6)
    assert len(open(os.path.join(whole, "metrics.jsonl")).readlines()) == 2

    # Interrupted after the first iteration (a budget of 60 µs), then resumed to the end.
    train_expert.main(TINY + ["--run-dir", parts, "--minutes", "1e-6", "--no-demo"])
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["iterations"] == 1
    # `--resume --run-dir DIR` alone: the task, seed, schedules, --no-demo and the budget are the
    # run's own; the budget counts across resumes, so, spent, it stops after one more iteration.
    train_expert.main(["--run-dir", parts, "--resume"])
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["iterations"] == 2 and summary.get("demo") is None
    # As if killed later, before the next checkpoint: a row past it and a line cut off mid-write.
    with open(os.path.join(parts, "metrics.jsonl"), "a") as f:
        f.write(json.dumps({"iteration": 3, "seconds": 1e6}) + '\n{"iteration": 4, "sec')
    train_expert.main(["--run-dir", parts, "--resume", "--minutes", "60"])  # a resume may change the budget
    with pytest.raises(SystemExit):  # a flag that disagrees with the run is refused, naming what differs
        train_expert.main(["--run-dir", parts, "--resume", "--seed", "4"])
    assert "was started with another config (seed 3 -> 4);" in capsys.readouterr().err
    rows = [json.loads(line) for line in open(os.path.join(parts, "metrics.jsonl"))]
    assert [r["iteration"] for r in rows] == [2, 4] and all(r["seconds"] < 1e5 for r in rows)
    cfg = train_expert.config_from(train_expert.parse(TINY))
    a, b = _final_actor(whole, cfg), _final_actor(parts, cfg)
    assert int(a.iteration) == int(b.iteration) == 4
    for x, y in zip(jax.tree.leaves(a.agent), jax.tree.leaves(b.agent)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    np.testing.assert_array_equal(np.asarray(a.key), np.asarray(b.key))

    # Ctrl-C (raised here after iteration 2's report) ends the run after that iteration, saved,
    # with no demo (a half-trained expert's must not replace one) and a shell's status 130.
    ctrl_c_after_iteration(2)
    stopped = str(tmp_path / "stopped")
    with pytest.raises(SystemExit) as exit_info:
        train_expert.main(TINY + ["--run-dir", stopped, "--demo-out", str(tmp_path / "half.npz")])
    assert exit_info.value.code == 130 and "Ctrl-C: stopping after this iteration" in capsys.readouterr().err
    assert checkpoint.manager(os.path.join(stopped, "checkpoints")).latest_step() == 2
    assert policy.load(stopped).env_name == "pendulum_swingup" and not os.path.exists(tmp_path / "half.npz")


def test_the_demo_is_recorded_at_full_float32_matmul_precision():
    """The recorded demo's actions come from the actor at HIGHEST precision, as `policy.load`'s
    do: a GPU's default (TF32) put them 1e-4 from the loaded policy's. On a CPU the values are the
    same either way, so the lowered program is what shows it."""
    from gwil_jax import train

    trainer = train.make_trainer(train_expert.config_from(train_expert.parse(TINY)))
    state = jax.eval_shape(trainer.init, jax.random.PRNGKey(0))
    program = jax.jit(trainer.record).lower(state, jax.random.PRNGKey(1)).as_text()
    kernels = {f"tensor<{a}x{b}xf32>" for a, b in
               (leaf.shape for leaf in jax.tree.leaves(state.agent.actor) if leaf.ndim == 2)}
    actor_matmuls = [line for line in program.splitlines()
                     if "dot_general" in line and any(k in line for k in kernels)]
    assert len(actor_matmuls) == len(kernels) >= 2
    assert all("precision = [HIGHEST, HIGHEST]" in line for line in actor_matmuls), actor_matmuls


@pytest.mark.parametrize(
    "extra,message",
    [
        (["--env", "hopper_hop"], "unknown task"),
        (["--num-envs", "0"], "num_envs must be at least 1"),
        (["--updates-per-iteration", "0"], "updates_per_iteration must be at least 1"),
        (["--episode-length", "0"], "episode_length must be at least 1"),
        (["--resume"], "no run to resume"),
        (["--demo-out", "."], "cannot write the demo .: it is a directory"),
    ],
)
def test_expert_cli_bad_input_is_one_line(tmp_path, capsys, extra, message):
    with pytest.raises(SystemExit) as exit_info:
        train_expert.main(TINY + ["--run-dir", str(tmp_path / "r")] + extra)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_expert_resume_needs_the_run_dir(capsys):
    with pytest.raises(SystemExit) as exit_info:
        train_expert.main(TINY + ["--resume"])
    assert exit_info.value.code == 2
    assert capsys.readouterr().err.strip() == "error: --resume continues the run in --run-dir DIR: pass it"
    with pytest.raises(SystemExit):  # a new run names its task
        train_expert.main(TINY[2:])
    assert capsys.readouterr().err.strip() == "error: pass --env TASK, the task to train on"


def test_existing_run_dir_without_resume_is_refused_and_untouched(tmp_path, capsys):
    run_dir = tmp_path / "r"
    run_dir.mkdir()
    (run_dir / "keep.txt").write_text("mine")
    with pytest.raises(SystemExit):
        train_expert.main(TINY + ["--run-dir", str(run_dir)])
    assert "exists" in capsys.readouterr().err
    assert sorted(os.listdir(run_dir)) == ["keep.txt"]


def test_demo_loader_rejects_bad_files(tmp_path):
    with pytest.raises(demos.DemoError, match="not found"):
        demos.load(str(tmp_path / "missing.npz"))
    bad = tmp_path / "nan.npz"
    np.savez(bad, obs=np.full((3, 2), np.nan), action=np.zeros((3, 1)), reward=np.zeros(3))
    with pytest.raises(demos.DemoError, match="NaN"):
        demos.load(str(bad))
    pkl = tmp_path / "paper.pkl"
    import pickle

    pickle.dump({"obs": np.ones((4, 3)), "action": np.zeros((4, 1))}, open(pkl, "wb"))
    d = demos.load(str(pkl))
    assert d.obs.shape == (4, 3) and np.all(np.isnan(d.reward))


def test_a_restored_state_reuses_the_compiled_step(tmp_path):
    """orbax hands back device-committed arrays, which jit caches apart from a jitted init's: a
    resumed run would compile its step again. restore_latest returns them as init made them."""
    init = jax.jit(lambda key: {"w": jax.random.normal(key, (3,)), "n": jnp.zeros((), jnp.int32)})
    step = jax.jit(lambda s: {"w": s["w"] * 2.0, "n": s["n"] + 1})
    state = step(init(jax.random.PRNGKey(0)))
    mgr = checkpoint.manager(str(tmp_path))
    checkpoint.save(mgr, 1, state)
    restored = checkpoint.restore_latest(mgr, state)
    np.testing.assert_array_equal(restored["w"], state["w"])
    assert int(restored["n"]) == 1 and restored["n"].dtype == jnp.int32
    compiles = []
    listener = lambda event, seconds, **kw: compiles.append(event) if "backend_compile" in event else None  # noqa: E731
    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        jax.block_until_ready(step(restored))
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    assert compiles == []
