"""The main job end to end on CPU with a tiny config, its resume, and its bad-input paths."""

import dataclasses
import json
import os
import signal
import subprocess
import sys

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from gwil_jax import checkpoint, cli, demos, evaluate, policy, run, train_expert, video
from gwil_jax.gwil import GWILConfig

PENDULUM_DEMO = demos.shipped("pendulum_swingup")
SHIPPED_POLICIES = os.path.join(os.path.dirname(__file__), "..", "experiments", "policies")
SHIPPED_MAZE_POLICY = os.path.join(SHIPPED_POLICIES, "maze_reflected-cpu")


@pytest.fixture(scope="module")
def demo_path(tmp_path_factory):
    """A 60-step pendulum demo (a swinging pole) so that the test does not depend on training."""
    t = np.arange(60) * 0.02
    angle = 2.5 * np.cos(2.2 * t)
    obs = np.stack([np.cos(angle), np.sin(angle), np.gradient(angle, 0.02)], 1)
    action = np.clip(np.sin(3 * t), -1, 1)[:, None]
    path = str(tmp_path_factory.mktemp("demo") / "pendulum.npz")
    demos.save(path, demos.Demo(obs, action, np.zeros(60), {"env": "pendulum_swingup"}))
    return path


def tiny(demo_path, run_dir, *extra):
    return ["--pair", "pendulum_cartpole", "--demo", demo_path, "--preset", "cpu", "--iterations", "4",
            "--num-envs", "4", "--episode-length", "60", "--subsample", "2", "--updates-per-iteration", "16",
            "--eval-every", "2", "--checkpoint-every", "2", "--seeds", "2", "--run-dir", str(run_dir), *extra]


def test_main_job_runs_logs_and_resumes(demo_path, tmp_path, capsys, ctrl_c_after_iteration, monkeypatch):
    run_dir = tmp_path / "run"
    summary = run.main(tiny(demo_path, run_dir, "--iterations", "2"))
    assert summary["iterations"] == 2 and summary["env_steps"] == 2 * 2 * 4 * 60
    for name in ("config.json", "metrics.jsonl", "metrics.csv", "curves.png", "tensorboard", "checkpoints",
                 "policy.msgpack"):
        assert os.path.exists(run_dir / name), name
    # The video, or (a machine without OpenGL) one line saying why there is none.
    err = capsys.readouterr().err
    # Under pytest stderr is no terminal, so tqdm draws no bar: each evaluation prints a line instead.
    assert "iteration 1/2 (" in err and "iteration 2/2 (" in err
    assert os.path.getsize(run_dir / "agent_vs_expert.mp4") > 1000 if "no video:" not in err else \
        len([line for line in err.splitlines() if "no video:" in line]) == 1
    rows = [json.loads(line) for line in open(run_dir / "metrics.jsonl")]
    assert all(np.isfinite(r["gw2"]) and r["gw2"] > 0 for r in rows)
    # The live metrics the issue names, as logged: the training episodes' and the evaluation's.
    last = rows[-1]
    assert (f"iteration 2/2 ({last['seconds']:.0f} s): env_steps={last['env_steps']:,} gw2={last['gw2']:.4f} "
            f"pseudo_return={last['pseudo_return']:.2f} eval_gw2={last['eval/gw2']:.4f} "
            f"true={last['eval/true_return']:.1f} sps=") in err
    assert len(rows[-1]["eval/true_return_per_seed"]) == 2
    for r in rows:  # the training episodes' per-seed values, whose mean is the row's
        for k in ("true_return", "episode_length"):
            assert len(r[f"{k}_per_seed"]) == 2
            np.testing.assert_allclose(np.mean(r[f"{k}_per_seed"]), r[k], rtol=1e-6)
    # The seed the run names is the one of lowest last-evaluation objective (chosen without the true reward).
    assert summary["seed_by_objective"] == int(np.argmin(run.eval_objective(rows[-1])))
    np.testing.assert_allclose(np.mean(rows[-1]["eval/gw2_per_seed"]), rows[-1]["eval/gw2"], rtol=1e-6)
    # pseudo-return: the training episodes' summed pseudo-rewards, -T_A × GW² (step_reward='distortion').
    assert rows[-1]["pseudo_return"] < 0
    # Row 1's evaluation ran on another thread, of the initial state: iteration 1 (random actions,
    # no SAC update) must leave the policy as it was, so that this is the evaluation after it.
    cfg = dataclasses.replace(run.config_from(run.parse(tiny(demo_path, run_dir))), num_iterations=1)
    _, layout, init, iteration, evaluate_ = run.compiled(cfg, demo_path, 2, None)  # the run's, cached
    first = init(layout.place(run.seed_keys(0, 2)))
    after, _ = iteration(first)
    chex.assert_trees_all_equal(first.agent.actor, after.agent.actor)
    ev = evaluate_(after, jax.random.split(jax.random.fold_in(jax.random.PRNGKey(1), 1), 2))
    np.testing.assert_allclose(rows[0]["eval/gw2_per_seed"], np.asarray(ev["eval/gw2"]), rtol=1e-6)

    # The learned policy as a plain NumPy function, run in our task and in dm_control's.
    act = policy.load(str(run_dir), seed=1)
    action = act(np.zeros(5))
    assert action.shape == (1,) and np.all(np.abs(action) <= 1)
    np.testing.assert_allclose(act(np.zeros((3, 5)))[0], action, rtol=1e-6)  # a batch of observations
    with pytest.raises(ValueError, match=r"takes observations of shape \(5,\) or \(N, 5\), got \(4,\)"):
        act(np.zeros(4))
    for sim in ("mjx", "dm_control"):
        evaluate.main([str(run_dir), "--sim", sim, "--episodes", "1", "--seed", "1"])
        out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert out["env"] == "cartpole_swingup" and 0.0 <= out["mean"] <= 1000.0
    # In another task of the same spaces (dm_control's: nothing more to compile), or refused in one line.
    evaluate.main([str(run_dir), "--sim", "dm_control", "--episodes", "1", "--env", "cartpole_swingup_sparse"])
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["env"] == "cartpole_swingup_sparse" and 0.0 <= out["mean"] <= 1000.0
    with pytest.raises(SystemExit):
        evaluate.main([str(run_dir), "--env", "pendulum_swingup"])
    assert capsys.readouterr().err.strip() == ("error: pendulum_swingup has observation size 3 and action size 1; "
                                               "the policy's (cartpole_swingup) are 5 and 1")
    with pytest.raises(SystemExit):
        evaluate.main([str(run_dir), "--episodes", "0"])
    assert capsys.readouterr().err.strip() == "error: --episodes must be at least 1, got 0"
    with pytest.raises(ValueError, match="out of range"):
        policy.load(str(run_dir), seed=2)

    # Resuming may ask for more iterations (the same compiled step goes on); any other change is refused.
    # A config written before a field existed resumes as if it held the field's default.
    # Nor had it the run fields added since: the preset and the time budget.
    stored = json.load(open(run_dir / "config.json"))
    assert stored.pop("gw_coarsen") == 1 and stored.pop("preset") == "cpu" and stored.pop("minutes") is None
    (run_dir / "config.json").write_text(json.dumps(stored))
    # A run killed between checkpoints has logged past the last one, its last line maybe cut off:
    # the resumed run logs those iterations again, once, and counts time from the checkpoint's.
    with open(run_dir / "metrics.jsonl", "a") as f:
        f.write(json.dumps({"iteration": 3, "seconds": 1e6}) + '\n{"iteration": 4, "sec')
    summary = run.main(tiny(demo_path, run_dir, "--iterations", "3", "--resume", "--no-video"))
    assert summary["iterations"] == 3 and json.load(open(run_dir / "config.json"))["num_iterations"] == 3
    rows = [json.loads(line) for line in open(run_dir / "metrics.jsonl")]
    assert [r["iteration"] for r in rows] == [1, 2, 3] and summary["seconds"] < 1e5
    # Ctrl-C (raised here after iteration 4's report) ends the run after the iteration in flight,
    # evaluated and saved as a spent --minutes budget leaves it, with no video and status 130.
    ctrl_c_after_iteration(4)
    with pytest.raises(SystemExit) as e:
        run.main(tiny(demo_path, run_dir, "--iterations", "8", "--resume"))
    ctrl_c_after_iteration(None)
    captured = capsys.readouterr()
    assert e.value.code == 130 and "Ctrl-C: stopping after this iteration" in captured.err
    assert "no video" not in captured.err and "video:" not in captured.err
    stopped = json.loads(captured.out.strip().splitlines()[-1])
    assert stopped["interrupted"] and stopped["iterations"] == 5
    rows = [json.loads(line) for line in open(run_dir / "metrics.jsonl")]
    assert [r["iteration"] for r in rows] == [1, 2, 3, 4, 5] and "eval/gw2" in rows[-1]
    assert checkpoint.manager(str(run_dir / "checkpoints")).latest_step() == 5
    # A run killed before its first checkpoint resumes from the start, and says so.
    early = tmp_path / "early"
    early.mkdir()
    for name in ("config.json", "metrics.jsonl"):
        (early / name).write_text((run_dir / name).read_text())
    run.main(tiny(demo_path, early, "--iterations", "1", "--resume", "--no-video"))
    assert f"--resume: {early} holds no checkpoint yet, so training starts over" in capsys.readouterr().err
    assert [json.loads(line)["iteration"] for line in open(early / "metrics.jsonl")] == [1]
    # --no-checkpoint-replay writes all but the replay buffer; resumed, the buffer refills from empty.
    # A checkpoint that lacks leaves marked required (by default, all) is refused.
    # Under --minutes each process's first iteration includes its compile, so it does not count as
    # the next pass's expected time: that would end a short budget after one iteration.
    light = tmp_path / "light"
    next_passes, budget_check = [], cli.out_of_time
    monkeypatch.setattr(cli, "out_of_time", lambda elapsed, next_pass, minutes: next_passes.append(next_pass)
                        or budget_check(elapsed, next_pass, minutes))
    run.main(tiny(demo_path, light, "--iterations", "2", "--no-checkpoint-replay", "--minutes", "60", "--no-video"))
    assert next_passes[0] == 0.0 and next_passes[1] > 0.0 and len(next_passes) == 2
    like = run.compiled(cfg, demo_path, 2, None)[2](run.seed_keys(0, 2))
    mgr = checkpoint.manager(str(light / "checkpoints"))
    with pytest.raises(checkpoint.CheckpointError, match="lacks"):
        checkpoint.restore_latest(mgr, like)
    capsys.readouterr()
    run.main(tiny(demo_path, light, "--iterations", "3", "--resume", "--checkpoint-replay", "--no-video"))
    assert "the checkpoint holds no replay buffer" in capsys.readouterr().err
    assert next_passes[2:] == [0.0]  # the resumed process compiles again
    rows = [json.loads(line) for line in open(light / "metrics.jsonl")]
    assert [r["iteration"] for r in rows] == [1, 2, 3] and np.isfinite(rows[-1]["sac/critic_loss"])
    # A resume keeps the run's budget, and may change what its checkpoints hold: iteration 3's has
    # the buffer again, the one iteration's episodes since the resume.
    assert json.load(open(light / "config.json"))["minutes"] == 60
    best_like = run.BestPolicy(np.zeros(2, np.float32), np.zeros(2, np.int32), jax.device_get(like.agent.actor))
    resumed, _ = checkpoint.restore_latest(checkpoint.manager(str(light / "checkpoints")), (like, best_like))
    np.testing.assert_array_equal(resumed.buffer.size, [4 * 60] * 2)
    np.testing.assert_array_equal(resumed.iteration, [3, 3])
    # A damaged latest checkpoint (a disk filled, say) is removed once the one before reads.
    for path in (run_dir / "checkpoints" / "5").rglob("*"):
        if path.is_file() and path.parent.name == "d":
            path.write_bytes(b"damaged")
    # `--resume --run-dir DIR` alone: the pair, demo, seeds and every setting are the run's own.
    run.main(["--run-dir", str(run_dir), "--resume", "--iterations", "8", "--no-video"])
    assert "removed checkpoint 5; resuming from 4" in capsys.readouterr().err
    assert [json.loads(line)["iteration"] for line in open(run_dir / "metrics.jsonl")] == list(range(1, 9))
    assert checkpoint.manager(str(run_dir / "checkpoints")).all_steps() == [6, 8]
    # Each seed's best policy is of its evaluation of lowest objective in the log, across the resumes
    # (the one from checkpoint 4 kept what checkpoint 4 knew, not what iteration 5 evaluated before).
    evals = [r for r in map(json.loads, open(run_dir / "metrics.jsonl")) if "eval/gw2_per_seed" in r]
    objectives = np.array([run.eval_objective(r) for r in evals])  # [evaluations, seeds]
    kept = json.load(open(run_dir / "policy_best.json"))
    assert kept["iteration_per_seed"] == [evals[i]["iteration"] for i in np.argmin(objectives, 0)]
    np.testing.assert_allclose(kept["objective_per_seed"], objectives.min(0), rtol=1e-6)
    assert policy.load(str(run_dir), seed=1, best=True)(np.zeros(5)).shape == (1,)
    (tmp_path / "unevaluated").mkdir()
    (tmp_path / "unevaluated" / "config.json").write_text((run_dir / "config.json").read_text())
    with pytest.raises(FileNotFoundError, match="policy_best.msgpack not found"):
        policy.load(str(tmp_path / "unevaluated"), best=True)
    with open(run_dir / "metrics.jsonl", "a") as f:  # damage other than a cut-off last line is refused
        f.write("not json\n" + json.dumps({"iteration": 4, "seconds": 1.0}) + "\n")
    with pytest.raises(SystemExit):
        run.main(tiny(demo_path, run_dir, "--iterations", "8", "--resume", "--no-video"))
    assert capsys.readouterr().err.strip().endswith("metrics.jsonl is not a log row")
    assert json.load(open(run_dir / "config.json"))["num_iterations"] == 8
    # A flag that disagrees with the run is refused, naming what differs; --iterations and --minutes may change.
    for flags, changed in [(tiny(demo_path, run_dir, "--iterations", "3", "--num-envs", "2"), "num_envs 4 -> 2"),
                           (["--run-dir", str(run_dir), "--preset", "gpu", "--lr", "1e-3"],
                            "preset 'cpu' -> 'gpu', sac.actor_lr 0.0003 -> 0.001, sac.alpha_lr 0.0003 -> 0.001, "
                            "sac.critic_lr 0.0003 -> 0.001"),
                           (["--run-dir", str(run_dir), "--pair", "maze_reflected"],
                            "agent_env 'cartpole_swingup' -> 'point_mass_maze_reflected', ")]:
        with pytest.raises(SystemExit):
            run.main(flags + ["--resume", "--minutes", "1"])
        assert f"was started with another config ({changed}" in capsys.readouterr().err


def test_bad_inputs_are_one_line_and_touch_nothing(demo_path, tmp_path, capsys, monkeypatch):
    cases = [
        (["--pair", "pendulum_hopper"], "unknown pair"),
        (["--demo", str(tmp_path / "missing.npz")], "not found"),
        (["--gw-coarsen", "0"], "gw_coarsen must be at least 1"),
        (["--gw-starts", "0"], "gw_starts must be at least 1"),
        (["--episode-length", "2"], "episode_length 2 with subsample 2 compares 1 step of each episode"),
        (["--gw-coarsen", "30"], "gw_coarsen 30 leaves one coarse step of the 30 compared in each episode"),
        (["--agent-obs-dims", "1,1"], "agent_obs_dims must be distinct"),
        (["--agent-obs-dims", "0,5"], "agent_obs_dims of cartpole_swingup [0, 5] must lie in 0..4"),
        (["--expert-env", "cheetah_run"], "pass --pair, or --expert-env with --agent-env, not both"),
        (["--external-reward-weight", "nan"], "external_reward_weight must be finite"),
        (["--run-dir", str(tmp_path / "a_file" / "run")], "a_file is not a writable directory"),
        (["--demo", str(tmp_path / "still.npz")], "single point in its features: GW has no distances to match"),
        (["--agent-obs-dims", "0,1,2,3,4"], "but cartpole_swingup compares 6 and the demo 4"),
    ]
    demos.save(str(tmp_path / "still.npz"), demos.Demo(np.ones((10, 3)), np.zeros((10, 1)), np.zeros(10), {}))
    (tmp_path / "a_file").write_text("")
    wrong_dims = str(tmp_path / "cheetah.npz")
    demos.save(wrong_dims, demos.Demo(np.zeros((10, 3)), np.zeros((10, 1)), np.zeros(10), {}))
    base = tiny(demo_path, tmp_path / "fresh")
    for extra, message in cases:
        with pytest.raises(SystemExit) as e:
            run.main(base + extra)
        err = capsys.readouterr().err.strip()
        assert e.value.code == 2 and message in err and len(err.splitlines()) == 1
    for extra, message in [(["--eval-every", "0"], "argument --eval-every: must be at least 1, got 0"),
                           (["--checkpoint-every", "x"], "argument --checkpoint-every: expected an integer"),
                           (["--minutes", "0"], "argument --minutes: must be a positive number, got 0")]:
        with pytest.raises(SystemExit) as e:  # argparse's: the usage line, then the error
            run.main(base + extra)
        err = capsys.readouterr().err.strip()
        assert e.value.code == 2 and message in err.splitlines()[-1], err
    with pytest.raises(SystemExit):
        run.main(["--expert-env", "cheetah_run", "--agent-env", "walker_walk", "--demo", wrong_dims,
                  "--run-dir", str(tmp_path / "fresh")])
    err = capsys.readouterr().err.strip()
    assert "dims" in err and len(err.splitlines()) == 1
    (tmp_path / "damaged").mkdir()
    (tmp_path / "damaged" / "config.json").write_text("{cut off")
    with pytest.raises(SystemExit):
        run.main(tiny(demo_path, tmp_path / "damaged", "--resume"))
    assert capsys.readouterr().err.strip().startswith(f"error: --resume: {tmp_path / 'damaged'}/config.json is damaged")
    with pytest.raises(SystemExit):  # the default run directory is a new one: nothing to resume there
        run.main(["--pair", "pendulum_cartpole", "--demo", demo_path, "--resume"])
    assert capsys.readouterr().err.strip() == "error: --resume continues the run in --run-dir DIR: pass it"
    assert not os.path.exists(tmp_path / "fresh")
    existing = tmp_path / "exists"
    existing.mkdir()
    with pytest.raises(SystemExit):
        run.main(tiny(demo_path, existing))
    assert "exists" in capsys.readouterr().err and os.listdir(existing) == []
    # Elsewhere than the repository's root the shipped demos are still found (the expert_obs_dims
    # error comes after the demo loads), and a task that ships none is named with what to do.
    monkeypatch.chdir(existing)
    for flags, message in [(["--pair", "pendulum_cartpole", "--expert-obs-dims", "0,5"],
                            "expert_obs_dims of pendulum_swingup [0, 5] must lie in 0..2"),
                           (["--expert-env", "walker_run", "--agent-env", "cartpole_swingup"],
                            "no demo of walker_run ships with gwil_jax")]:
        with pytest.raises(SystemExit) as e:
            run.main(flags + ["--preset", "cpu", "--run-dir", str(tmp_path / "fresh")])
        err = capsys.readouterr().err.strip()
        assert e.value.code == 2 and message in err and len(err.splitlines()) == 1, err
    assert not os.path.exists(tmp_path / "fresh") and os.listdir(existing) == []


def test_running_reward_moments_match_numpy():
    from gwil_jax.gwil import merge_moments

    rng = np.random.default_rng(0)
    chunks = [rng.normal(size=(3, 7)) * s + s for s in (1.0, 5.0, 0.1)]
    masks = [rng.random((3, 7)) < p for p in (0.9, 0.5, 1.0)]
    moments = jnp.zeros(3)
    for x, m in zip(chunks, masks):
        moments = merge_moments(moments, jnp.asarray(x), jnp.asarray(m, jnp.float32))
    valid = np.concatenate([x[m] for x, m in zip(chunks, masks)])
    np.testing.assert_allclose(moments, [valid.size, valid.mean(), valid.var() * valid.size], rtol=1e-5)


def test_video_writer_writes_an_mp4_or_a_gif(tmp_path):
    frames = np.zeros((6, 31, 40, 3), np.uint8)
    frames[:, :, :20] = 255  # odd height: cropped to even for H.264
    path = video.write(str(tmp_path / "v.mp4"), frames, fps=10)
    assert os.path.getsize(path) > 0 and path.endswith((".mp4", ".gif"))


def test_ramp_measure_tells_a_trajectory_from_its_time_reversal():
    """Uniform mass makes GW blind to time order (the swing-up failure mode); the ramp is not."""
    from gwil_jax import gw
    from gwil_jax.gwil import trajectory_measure

    mask = jnp.asarray([True] * 5 + [False] * 3)
    np.testing.assert_allclose(trajectory_measure(mask, "uniform"), [0.2] * 5 + [0] * 3, rtol=1e-6)
    np.testing.assert_allclose(trajectory_measure(mask, "ramp"), [1 / 15, 2 / 15, 3 / 15, 4 / 15, 5 / 15, 0, 0, 0],
                               rtol=1e-6)
    mixed = [0.5 / 5 + 0.5 * k / 15 for k in range(1, 6)] + [0] * 3  # the mean of the two
    np.testing.assert_allclose(trajectory_measure(mask, "mixed"), mixed, rtol=1e-6)
    t = np.linspace(0, 1, 40)
    x = np.stack([np.cos(6 * t) * (1 - t), np.sin(6 * t) * (1 - t)], 1)  # a spiral into its centre
    C, C_rev = gw.pairwise_distances(jnp.asarray(x)), gw.pairwise_distances(jnp.asarray(x[::-1].copy()))
    full = jnp.ones(40, bool)
    cost = jax.jit(lambda w: gw.solve(C, C_rev, a=w, b=w).cost)  # one compile for the three measures
    costs = {kind: float(cost(trajectory_measure(full, kind))) for kind in ("uniform", "ramp", "mixed")}
    assert costs["uniform"] < 1e-4 and min(costs["ramp"], costs["mixed"]) > 100 * max(costs["uniform"], 1e-6), costs

    cfg = run.config_from(run.parse(["--pair", "pendulum_cartpole", "--preset", "cpu", "--measure", "ramp",
                                     "--distance-scale", "expert"]))
    assert (cfg.measure, cfg.distance_scale, cfg.normalize) == ("ramp", "expert", "buffer")
    with pytest.raises(ValueError, match="measure must be"):
        type(cfg)(measure="triangle")


def test_expert_distance_scale_sees_a_shrunk_copy():
    """Own-max scaling makes a shrunk copy of the expert path a perfect match; the expert's does not."""
    from gwil_jax import gw

    x = np.random.default_rng(0).normal(size=(30, 3)).cumsum(0)
    C_e = gw.pairwise_distances(jnp.asarray(x))
    expert_max = jnp.max(gw.pairwise_distances(jnp.asarray(x), scale=1.0))
    shrunk = jnp.asarray(0.3 * x)
    cost = jax.jit(lambda C_a: gw.solve(C_e, C_a).cost)  # one compile for both scalings
    own = cost(gw.pairwise_distances(shrunk))
    by_expert = cost(gw.pairwise_distances(shrunk, scale=expert_max))
    assert float(own) < 1e-4 and float(by_expert) > 0.01, (float(own), float(by_expert))


def test_step_rewards_share_sums_to_minus_gw_and_distortion_prices_every_step_alike(demo_path):
    """'share' is the paper's reward (Σ_j r_j = -GW²); 'distortion' is it over the step's mass, so an
    episode that ends early is not paid more per step for being short; 'episode' pays each step the
    episode's -GW², the mean of its distortion rewards. All ≤ 0, zero after the end."""
    from gwil_jax.gwil import make_gwil

    cfg = GWILConfig(num_envs=2, episode_length=12, subsample=2, replay_capacity=100, step_reward="share")
    rng = np.random.default_rng(0)
    alive = np.ones((2, 12), np.float32)
    alive[1, 8:] = 0.0  # the second episode ends after 8 steps
    ep = {"obs": jnp.asarray(rng.normal(size=(2, 12, 5)), jnp.float32),
          "action": jnp.asarray(rng.uniform(-1, 1, (2, 12, 1)), jnp.float32), "alive": jnp.asarray(alive)}
    demo = demos.load(demo_path)
    # Jitted: run op by op, the solver's loops take ~10 s more on 2 CPU cores.
    share, out = jax.jit(make_gwil(cfg, demo).gw_rewards)(ep)
    distortion, out_d = jax.jit(make_gwil(dataclasses.replace(cfg, step_reward="distortion"), demo).gw_rewards)(ep)
    np.testing.assert_allclose(share.sum(1), -out.cost, rtol=1e-4)
    np.testing.assert_allclose(out_d.cost, out.cost)
    np.testing.assert_allclose(distortion, share * alive.sum(1, keepdims=True), rtol=1e-5, atol=1e-8)
    assert np.all(np.asarray(distortion) <= 0) and np.all(np.asarray(distortion)[1, 8:] == 0)
    episode, out_e = jax.jit(make_gwil(dataclasses.replace(cfg, step_reward="episode"), demo).gw_rewards)(ep)
    np.testing.assert_allclose(out_e.cost, out.cost)
    np.testing.assert_allclose(episode, -np.asarray(out.cost)[:, None] * alive, rtol=1e-6)
    np.testing.assert_allclose(episode.sum(1), distortion.sum(1), rtol=1e-4)  # the same total, spread evenly
    assert np.ptp(np.asarray(distortion)[0]) > 1e-4  # so the even spread above is not a coincidence
    # Every 5th step: the blocks of steps 5-9 (cut by the end at 8) and 10-11 (by the horizon) are short.
    share5, out5 = jax.jit(make_gwil(dataclasses.replace(cfg, subsample=5), demo).gw_rewards)(ep)
    np.testing.assert_allclose(share5.sum(1), -out5.cost, rtol=1e-4)
    with pytest.raises(ValueError, match="step_reward must be"):
        GWILConfig(step_reward="mean")


def pendulum_agent_config(n: int, T: int, **overrides) -> GWILConfig:
    """A GWIL iteration of n pendulum episodes of T steps, one SAC update of a tiny network: the
    pendulum as the agent too, since its iteration compiles in half the cartpole's time."""
    from gwil_jax import sac

    return GWILConfig(**{**dict(agent_env="pendulum_swingup", num_envs=n, episode_length=T, subsample=2,
                                replay_capacity=100, updates_per_iteration=1,
                                sac=sac.SACConfig(batch_size=8, hidden=(8,))), **overrides})


def test_extra_reward_sees_the_buffer_before_the_iteration_and_is_added_to_what_is_inserted(demo_path):
    """`make_gwil`'s extra_reward: called with the buffer as it was before the iteration's episodes,
    its reward is added to their scaled pseudo-rewards (≤ 0) and logged as `extra_return`."""
    from gwil_jax.gwil import make_gwil

    n, T = 2, 12
    cfg = pendulum_agent_config(n, T)
    extra = lambda buffer, ep: jnp.full(ep["alive"].shape, 1000.0) - buffer.size  # noqa: E731
    g = make_gwil(cfg, demos.load(demo_path), extra_reward=extra)
    step = jax.jit(g.iteration)
    state, first = step(g.init(jax.random.PRNGKey(0)))
    state, second = step(state)
    reward = np.asarray(state.buffer.data.reward[: 2 * n * T]).reshape(2, n * T)
    bonus = np.array([[1000.0], [1000.0 - n * T]])  # the pendulum never ends early
    assert np.all(reward <= bonus + 1e-4) and np.all(reward > bonus - 50)
    np.testing.assert_allclose([first["extra_return"], second["extra_return"]], bonus[:, 0] * T)
    assert "extra_return" not in jax.eval_shape(make_gwil(cfg, demos.load(demo_path)).iteration, state)[1]
    per_episode = make_gwil(cfg, demos.load(demo_path), extra_reward=lambda buffer, ep: ep["alive"].sum(1))
    with pytest.raises(AssertionError, match="shape"):
        jax.eval_shape(per_episode.iteration, state)


def test_center_rewards_inserts_the_z_scores_of_the_pseudo_rewards(demo_path):
    """With center_rewards (the paper code's z-score) the inserted rewards of an iteration whose
    scale is its own batch have mean 0 and std 1; without a scale there is no mean to subtract."""
    from gwil_jax.gwil import make_gwil

    n, T = 2, 12
    cfg = pendulum_agent_config(n, T, normalize="batch", center_rewards=True)
    g = make_gwil(cfg, demos.load(demo_path))
    state, _ = jax.jit(g.iteration)(g.init(jax.random.PRNGKey(0)))
    reward = np.asarray(state.buffer.data.reward[: n * T])  # the pendulum never ends early: all valid
    np.testing.assert_allclose([reward.mean(), reward.std()], [0.0, 1.0], atol=1e-4)
    with pytest.raises(ValueError, match="center_rewards needs normalize"):
        GWILConfig(normalize="none", center_rewards=True)


def test_observe_time_shows_sac_the_step_and_ends_returns_at_the_horizon(demo_path, tmp_path):
    """With observe_time, SAC's transitions carry t / T (next: (t + 1) / T) after the task's obs,
    the last step does not bootstrap, and the saved policy asks for the step and sees it."""
    from gwil_jax.gwil import make_gwil

    T = 12
    cfg = GWILConfig(num_envs=2, episode_length=T, replay_capacity=100, observe_time=True)
    g = make_gwil(cfg, demos.load(demo_path))
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(2, T + 1, 5)).astype(np.float32)
    ep = {"obs": obs[:, :-1], "next_obs": obs[:, 1:], "action": rng.uniform(-1, 1, (2, T, 1)).astype(np.float32),
          "done": np.zeros((2, T), np.float32), "alive": np.ones((2, T), np.float32)}
    rows = jax.tree.map(lambda x: np.asarray(x).reshape((2, T) + x.shape[1:]), g.transitions(ep, -np.ones((2, T))))
    np.testing.assert_allclose(rows.obs[..., -1], np.tile(np.arange(T) / T, (2, 1)), rtol=1e-6)
    np.testing.assert_allclose(rows.next_obs[..., -1], np.tile(np.arange(1, T + 1) / T, (2, 1)), rtol=1e-6)
    np.testing.assert_array_equal(rows.obs[..., :-1], ep["obs"])  # the task's obs, unchanged
    assert np.all(rows.discount[:, -1] == 0) and np.all(rows.discount[:, :-1] == 1)
    plain = make_gwil(dataclasses.replace(cfg, observe_time=False), demos.load(demo_path))
    assert np.all(np.asarray(plain.transitions(ep, -np.ones((2, T))).discount) == 1)

    actor = g.agent.init(jax.random.PRNGKey(0)).actor
    (tmp_path / "config.json").write_text(json.dumps(dict(dataclasses.asdict(cfg), seeds=1)))
    policy.save(str(tmp_path), jax.tree.map(lambda x: x[None], actor))
    act = policy.load(str(tmp_path))
    assert act.horizon == T
    with pytest.raises(ValueError, match="observes time"):
        act(np.zeros(5))
    expected = g.agent.act(actor, jnp.append(jnp.zeros(5), (T - 1) / T), deterministic=True)
    np.testing.assert_allclose(act(np.zeros(5), step=T - 1), np.asarray(expected), rtol=1e-5, atol=1e-6)
    ep = evaluate.mjx_episode(act, cfg.agent_env, jax.random.PRNGKey(0), 3)
    assert ep.obs.shape == (3, 5)
    # The task's reward terms step by step; the cartpole's reward is the product of its four factors.
    assert set(ep.terms) == {"upright", "centered", "small_control", "small_velocity", "smooth"}
    factors = ep.terms["upright"] * ep.terms["centered"] * ep.terms["small_control"] * ep.terms["small_velocity"]
    np.testing.assert_allclose(factors, ep.reward, rtol=1e-5)


def test_time_feature_sees_the_order_of_steps_and_keeps_an_isometric_copy_at_zero(demo_path):
    """Plain GW compares point clouds: the demo's states replayed in another order (second half
    first) score GW² = 0. With elapsed time a feature of both sides they do not, while a reflected
    copy at the demo's own pace still does, and so does its reversal (t → T - t keeps time's
    distances; the ramp measure is what tells that one apart)."""
    from gwil_jax import gw
    from gwil_jax.gwil import agent_side, expert_side, with_time

    demo = demos.load(demo_path)
    T = len(demo.obs)
    reflected = demo.obs * np.array([1.0, -1.0, -1.0], np.float32)  # angle → -angle: an isometry
    episodes = np.stack([reflected, np.roll(reflected, T // 2, axis=0), reflected[::-1]])
    ep = {"obs": jnp.asarray(episodes), "alive": jnp.ones((3, T)), "action": jnp.zeros((3, T, 1))}
    cfg = GWILConfig(expert_env="pendulum_swingup", agent_env="pendulum_swingup", episode_length=T, subsample=2,
                     state_only=True)
    task = envs.make("pendulum_swingup")
    # One compile for both weights: the GW problems keep their shapes.
    solve = jax.jit(jax.vmap(lambda C_e, a, C_a, b: gw.solve(C_e, C_a, a=a, b=b).cost, in_axes=(None, None, 0, 0)))
    costs = {}
    for w in (0.0, 1.0):
        side = expert_side(dataclasses.replace(cfg, time_feature=w), demo, task)
        costs[w] = np.asarray(solve(side.C_e, side.a, *agent_side(dataclasses.replace(cfg, time_feature=w), task,
                                                                   ep, side)))
    assert max(costs[0.0][:2]) < 1e-6 and costs[1.0][0] < 1e-6 and costs[1.0][1] > 0.01, costs
    assert costs[1.0][2] < 1e-3, costs

    x = jnp.ones((3, 2))
    np.testing.assert_allclose(with_time(x, dataclasses.replace(cfg, time_feature=0.5, episode_length=12), 2.0),
                               [[1, 1, 0], [1, 1, 1 / 6], [1, 1, 1 / 3]], rtol=1e-6)  # 0.5 × 2 × (0, 2, 4) / 12
    assert with_time(x, cfg, 2.0) is x
    with pytest.raises(cli.UsageError, match="time_feature must be"):
        run.config_from(run.parse(["--pair", "maze_reflected", "--time-feature", "-1"]))


def reflected_and_reversed(demo_path, **fused):
    """The demo, its obs reflected in the pole's xz and velocity (an isometry; (T, 3)), the batch of
    that copy and the copy reversed (2 episodes of T steps), and a config comparing them step by
    step on states with the `fused` terms' weights."""
    demo = demos.load(demo_path)
    T = len(demo.obs)
    reflected = demo.obs * np.array([1.0, -1.0, -1.0], np.float32)
    ep = {"obs": jnp.asarray(np.stack([reflected, reflected[::-1]])), "alive": jnp.ones((2, T)),
          "action": jnp.zeros((2, T, 1))}
    cfg = GWILConfig(expert_env="pendulum_swingup", agent_env="pendulum_swingup", num_envs=2, episode_length=T,
                     subsample=1, state_only=True, step_reward="share", replay_capacity=2 * T, **fused)
    return demo, reflected, ep, cfg


def fused_costs(cfg, demo, ep):
    """Each episode's GWIL objective, GW² plus the config's fused terms ((n,), checked to be what its
    pseudo-rewards share out), and the names of one iteration's metrics."""
    from gwil_jax.gwil import make_gwil

    g = make_gwil(cfg, demo)
    reward, out = jax.jit(g.gw_rewards)(ep)
    np.testing.assert_allclose(reward.sum(1), -out.cost, rtol=1e-4, atol=1e-7)
    return np.asarray(out.cost), jax.eval_shape(g.iteration, g.init(jax.random.PRNGKey(0)))[1].keys()


def test_time_alignment_prices_the_reversal_that_gw_cannot_see(demo_path):
    """The demo reflected (an isometry) and reflected and reversed: GW² is 0 for both, the second
    along the anti-diagonal plan. With the time-alignment term (fused GW) the forward copy still
    costs ~0 and the reversed one does not; the rewards share out the whole objective."""
    from gwil_jax import gw
    from gwil_jax.gwil import agent_side, expert_side

    demo, reflected, ep, cfg = reflected_and_reversed(demo_path, time_alignment=1.0)
    side = expert_side(cfg, demo, envs.make("pendulum_swingup"))
    C_a, b = agent_side(cfg, envs.make("pendulum_swingup"), ep, side)
    m = b.shape[1]
    anti_diagonal = jnp.eye(m)[::-1] / m
    assert float(gw.gw_cost(side.C_e, C_a[1], anti_diagonal)) < 1e-6
    np.testing.assert_allclose(jnp.sum(gw.time_alignment_cost(side.a, b[1]) * anti_diagonal),
                               (m + 1) / (3 * (m - 1)), rtol=1e-5)  # Σ_i (2i / (m - 1) - 1)² / m

    (forward, backward), metrics = fused_costs(cfg, demo, ep)
    assert forward < 1e-4 and backward > 0.02, (forward, backward)
    assert "time_term" in metrics and "gw2" in metrics
    assert run.config_from(run.parse(["--pair", "pendulum_cartpole", "--time-alignment", "0.5"])).time_alignment == 0.5
    with pytest.raises(cli.UsageError, match="time_alignment must be"):
        run.config_from(run.parse(["--pair", "pendulum_cartpole", "--time-alignment", "nan"]))


def test_start_anchor_prices_a_copy_that_starts_elsewhere(demo_path):
    """The demo reflected (an isometry from its own start) and reflected and reversed, which starts
    where the demo ends: GW² is 0 for both. With the start anchor (fused GW on each step's distance
    from its trajectory's first step) the copy still costs ~0 and the reversed one does not; the
    rewards share out the whole objective, and the anchor's value is a metric of its own."""
    from gwil_jax import gw

    demo, reflected, ep, cfg = reflected_and_reversed(demo_path, start_anchor=1.0)
    T = len(reflected)
    C = gw.pairwise_distances(jnp.asarray(reflected))
    uniform = jnp.full(T, 1.0 / T)
    L = gw.start_anchor_cost(C[:, 0], C[::-1, ::-1][:, 0], uniform, uniform.at[-1].set(0.0))
    np.testing.assert_allclose(L[:, :-1], (C[:, :1] - C[-1, ::-1][None, :-1]) ** 2, rtol=1e-6)
    assert float(jnp.abs(L[:, -1]).max()) == 0.0  # a zero-mass step costs nothing

    (forward, backward), metrics = fused_costs(cfg, demo, ep)
    assert forward < 1e-4 and backward > 0.01, (forward, backward)
    assert "anchor_term" in metrics and "time_term" not in metrics
    assert run.config_from(run.parse(["--pair", "pendulum_cartpole", "--start-anchor", "4"])).start_anchor == 4.0
    with pytest.raises(cli.UsageError, match="start_anchor must be"):
        run.config_from(run.parse(["--pair", "pendulum_cartpole", "--start-anchor", "-1"]))

def test_demo_curriculum_compares_the_first_share_of_the_demo_and_of_each_episode(demo_path):
    """Under demo_curriculum the compared share grows linearly from its start to 1. An iteration
    inserts its episodes' first share with pseudo-rewards and the rest with reward 0 and no critic
    target (mask 0), and counts every env step. The demo's prefix, in its own max's units, is matched
    by the same prefix of an isometric copy at GW² 0 (Theorem 1); the whole demo's units are not."""
    from gwil_jax import gw
    from gwil_jax.gwil import agent_side, compared_share, demo_prefix, expert_side, first_steps, make_gwil

    n, T = 2, 12
    cfg = pendulum_agent_config(n, T, demo_curriculum=2, demo_curriculum_start=0.5)
    np.testing.assert_allclose([compared_share(cfg, i) for i in (0, 1, 2, 5)], [0.5, 0.75, 1.0, 1.0])
    assert float(compared_share(pendulum_agent_config(n, T), 0)) == 1.0  # no curriculum: the whole of both
    g = make_gwil(cfg, demos.load(demo_path))
    step = jax.jit(g.iteration)
    state, first = step(g.init(jax.random.PRNGKey(0)))
    mask, reward = (np.asarray(x[: n * T]).reshape(n, T) for x in (state.buffer.data.mask, state.buffer.data.reward))
    assert mask[:, : T // 2].all() and not mask[:, T // 2:].any()
    assert np.all(reward[:, T // 2:] == 0) and np.all(reward[:, : T // 2] <= 0) and reward.min() < 0
    assert float(first["compared_share"]) == 0.5 and int(state.env_steps) == n * T
    for _ in range(2):
        state, last = step(state)
    assert float(last["compared_share"]) == 1.0 and np.asarray(state.buffer.data.mask[2 * n * T: 3 * n * T]).all()
    plain = make_gwil(pendulum_agent_config(n, T), demos.load(demo_path))
    assert "compared_share" not in jax.eval_shape(plain.iteration, state)[1]

    demo, reflected, ep, whole = reflected_and_reversed(demo_path)  # distances in each one's own max
    pendulum = envs.make("pendulum_swingup")
    side = expert_side(whole, demo, pendulum)
    cut = dict(ep, alive=ep["alive"] * first_steps(len(reflected), 0.25))
    C_a, b = agent_side(whole, pendulum, cut, side)
    C_e, a = demo_prefix(whole, side, 0.25)
    assert int((a > 0).sum()) == int((b[0] > 0).sum()) == -(-len(reflected) // 4)
    assert float(gw.solve(C_e, C_a[0], a=a, b=b[0]).cost) < 1e-5
    assert float(gw.solve(side.C_e, C_a[0], a=a, b=b[0]).cost) > 1e-3
    assert run.config_from(run.parse(["--pair", "maze_reflected", "--demo-curriculum", "150"])).demo_curriculum == 150
    with pytest.raises(cli.UsageError, match="demo_curriculum_start must lie"):
        run.config_from(run.parse(["--pair", "maze_reflected", "--demo-curriculum", "9",
                                   "--demo-curriculum-start", "0"]))


def test_pink_exploration_noise_correlates_training_actions_in_time_and_leaves_evaluation_alone(demo_path):
    """exploration_noise "pink": the draws behind a training episode's sampled actions (what moves
    them off the policy's mean) keep their direction from one step to the next, white ones do not;
    the deterministic policy is the same under both."""
    from gwil_jax import sac
    from gwil_jax.gwil import make_gwil

    lag1 = lambda z: float(np.mean(z[:, 1:] * z[:, :-1]) / np.mean(z * z))  # noqa: E731
    draws, deterministic = {}, {}
    for noise in ("white", "pink"):
        cfg = pendulum_agent_config(8, 200, exploration_noise=noise, replay_capacity=1600)
        g = make_gwil(cfg, demos.load(demo_path))
        actor = g.init(jax.random.PRNGKey(0)).agent.actor
        rollout = jax.jit(g.rollout, static_argnums=(2, 3))
        ep = rollout(actor, jax.random.PRNGKey(1), 8, False)
        mean, log_std = sac.Actor(1, cfg.sac.hidden).apply(actor, ep["obs"])
        draws[noise] = np.asarray((jnp.arctanh(ep["action"]) - mean) / jnp.exp(log_std))[..., 0]
        deterministic[noise] = np.asarray(rollout(actor, jax.random.PRNGKey(1), 8, True)["action"])
    assert abs(lag1(draws["white"])) < 0.1 and lag1(draws["pink"]) > 0.6, {k: lag1(v) for k, v in draws.items()}
    np.testing.assert_array_equal(deterministic["white"], deterministic["pink"])
    pink = run.config_from(run.parse(["--pair", "maze_reflected", "--exploration-noise", "pink"]))
    assert pink.exploration_noise == "pink"
    with pytest.raises(ValueError, match="exploration_noise must be one of"):
        GWILConfig(exploration_noise="blue")


def test_obs_dims_leave_the_other_dimensions_out_of_gw(demo_path):
    """The demo's path with its angular velocity replaced scores GW² > 0 on every dimension and 0 on
    the two that `expert_obs_dims` / `agent_obs_dims` keep, the pole's (cos, sin)."""
    from gwil_jax import gw
    from gwil_jax.gwil import agent_side, expert_side

    demo = demos.load(demo_path)
    T = len(demo.obs)
    obs = demo.obs.copy()
    obs[:, 2] = np.random.default_rng(0).normal(size=T)
    ep = {"obs": jnp.asarray(obs[None]), "alive": jnp.ones((1, T)), "action": jnp.zeros((1, T, 1))}
    cfg = GWILConfig(expert_env="pendulum_swingup", agent_env="pendulum_swingup", episode_length=T, subsample=2,
                     state_only=True)
    task = envs.make("pendulum_swingup")
    solve = jax.jit(lambda C_e, a, C_a, b: gw.solve(C_e, C_a[0], a=a, b=b[0]).cost)
    costs = {}
    for dims in (None, (0, 1)):
        c = dataclasses.replace(cfg, expert_obs_dims=dims, agent_obs_dims=dims)
        side = expert_side(c, demo, task)
        costs[dims] = float(solve(side.C_e, side.a, *agent_side(c, task, ep, side)))
    assert costs[None] > 0.01 and costs[(0, 1)] < 1e-6, costs
    cfg = run.config_from(run.parse(["--pair", "maze_reflected", "--expert-obs-dims", "2,3",
                                     "--agent-obs-dims", "2,3"]))
    assert (cfg.expert_obs_dims, cfg.agent_obs_dims) == ((2, 3), (2, 3))


def test_agent_only_dims_price_motion_the_demo_has_no_counterpart_for(demo_path):
    """A cartpole whose pole follows the pendulum demo exactly: with the cart's x as an agent-only
    dimension its GW² stays 0 while the cart stands still, and a cart that drifts costs, more for
    a heavier weight."""
    from gwil_jax import gw
    from gwil_jax.gwil import agent_side, expert_side, make_gwil

    demo = demos.load(demo_path)
    T = len(demo.obs)
    pole = np.stack([np.zeros(T), demo.obs[:, 0], demo.obs[:, 1], np.zeros(T), demo.obs[:, 2]], -1)
    drift = pole.copy()
    drift[:, 0] = np.linspace(0.0, 1.5, T)  # the cart slides 1.5 m along the rail
    pendulum, cartpole = envs.make("pendulum_swingup"), envs.make("cartpole_swingup")
    cfg = GWILConfig(expert_env="pendulum_swingup", agent_env="cartpole_swingup", episode_length=T, subsample=4,
                     state_only=True, agent_obs_dims=(1, 2, 4), distance_scale="expert", feature_scale="demo_std")
    solve = jax.jit(lambda C_e, a, C_a, b: gw.solve(C_e, C_a[0], a=a, b=b[0]).cost)
    costs = {}
    for name, obs in (("still", pole), ("drift", drift)):
        ep = {"obs": jnp.asarray(obs[None], jnp.float32), "alive": jnp.ones((1, T)), "action": jnp.zeros((1, T, 1))}
        for dims, w in (((), 1.0), ((0,), 1.0), ((0,), 3.0)):
            c = dataclasses.replace(cfg, agent_only_dims=dims, agent_only_weight=w)
            side = expert_side(c, demo, pendulum)
            costs[name, dims, w] = float(solve(side.C_e, side.a, *agent_side(c, cartpole, ep, side)))
    assert max(costs["still", (), 1.0], costs["still", (0,), 1.0], costs["drift", (), 1.0]) < 1e-6, costs
    assert 1e-4 < costs["drift", (0,), 1.0] < costs["drift", (0,), 3.0], costs
    cfg = run.config_from(run.parse(["--pair", "pendulum_cartpole", "--agent-only-dims", "0",
                                     "--agent-only-weight", "2"]))
    assert (cfg.agent_only_dims, cfg.agent_only_weight) == ((0,), 2.0)
    with pytest.raises(ValueError, match="agent_only_weight must be finite and > 0"):
        GWILConfig(agent_only_dims=(0,), agent_only_weight=0.0)
    with pytest.raises(ValueError, match=r"agent_only_dims of cartpole_swingup \[5\] must lie in 0..4"):
        make_gwil(dataclasses.replace(cfg, agent_only_dims=(5,)), demo)


def test_agent_only_scope_anchor_charges_a_parked_cart_in_the_start_anchor_alone(demo_path):
    """A cartpole whose pole follows the pendulum demo exactly, its cart still or parked 1.5 m out
    after the first tenth: under agent_only_scope "anchor" the cart's x enters the start anchor's
    distances from the first step but not GW's, so both carts have the pole's C_a and GW² 0, the
    still one costs ~0 in all and the parked one pays in the anchor term alone; under "gw" its
    GW² pays too. The scope needs agent_only_dims and a start anchor."""
    from gwil_jax.gwil import agent_side, distances_from_start, expert_side, make_gwil

    demo = demos.load(demo_path)
    T = len(demo.obs)
    still = np.stack([np.zeros(T), demo.obs[:, 0], demo.obs[:, 1], np.zeros(T), demo.obs[:, 2]], -1)
    parked = still.copy()
    parked[:, 0] = np.minimum(np.arange(T) / (0.1 * T), 1.0) * 1.5
    ep = {"obs": jnp.asarray(np.stack([still, parked]), jnp.float32), "alive": jnp.ones((2, T)),
          "action": jnp.zeros((2, T, 1))}
    cfg = GWILConfig(expert_env="pendulum_swingup", agent_env="cartpole_swingup", num_envs=2, episode_length=T,
                     subsample=4, state_only=True, agent_obs_dims=(1, 2, 4), distance_scale="expert",
                     feature_scale="demo_std", start_anchor=1.0, agent_only_dims=(0,), agent_only_weight=2.0,
                     agent_only_scope="anchor", replay_capacity=2 * T)
    side = expert_side(cfg, demo, envs.make("pendulum_swingup"))
    C_a, _ = agent_side(cfg, envs.make("cartpole_swingup"), ep, side)
    from_start = np.asarray(distances_from_start(cfg, envs.make("cartpole_swingup"), ep, side, C_a))
    np.testing.assert_allclose(C_a[0], C_a[1], atol=1e-6)  # GW sees the pole alone
    np.testing.assert_allclose(from_start[0], C_a[0, :, 0], atol=1e-6)  # a still cart adds nothing
    assert from_start[1, -1] > float(C_a[1, -1, 0]) + 0.1  # a parked one stands further from its start

    g = make_gwil(cfg, demo)
    _, out = jax.jit(g.gw_rewards)(ep)
    gw2 = np.asarray(out.cost - out.linear_term)
    assert float(out.cost[0]) < 1e-4 and float(gw2[1]) < 1e-4 and float(out.linear_term[1]) > 1e-3, out
    _, out_gw = jax.jit(make_gwil(dataclasses.replace(cfg, agent_only_scope="gw"), demo).gw_rewards)(ep)
    assert float(out_gw.cost[0]) < 1e-4 and float((out_gw.cost - out_gw.linear_term)[1]) > 1e-3, out_gw

    parsed = run.config_from(run.parse(["--pair", "pendulum_cartpole", "--start-anchor", "19", "--agent-only-dims",
                                        "0", "--agent-only-scope", "anchor"]))
    assert (parsed.agent_only_scope, parsed.agent_only_dims) == ("anchor", (0,))
    with pytest.raises(ValueError, match="agent_only_scope 'anchor' .* needs agent_only_dims and start_anchor > 0"):
        dataclasses.replace(cfg, start_anchor=0.0)
    with pytest.raises(ValueError, match="agent_only_scope must be one of"):
        dataclasses.replace(cfg, agent_only_scope="both")


def test_agent_only_scope_rest_charges_a_cart_parked_at_the_demos_rest_and_not_one_that_moved_before():
    """A pendulum demo that swings up over 40 steps and rests upright for 40, and a cartpole whose
    pole follows it exactly, its cart still, parked 1.5 m out from step 8, or out to 1.5 m and back
    by step 36, before the demo's rest: under agent_only_scope "rest" GW sees the pole alone (GW²
    0 for all three), and the rest term charges the parked cart, its offset squared on the demo's
    rest steps, and neither of the others; the start anchor's distances under "anchor" charge the
    cart that moved and came back. The scope needs agent_only_dims; rest_tolerance lies in (0, 1]."""
    from gwil_jax import gw
    from gwil_jax.gwil import (agent_only_offsets, agent_side, demo_at_rest, distances_from_start, expert_side,
                               make_gwil)

    T, dt = 80, 0.02
    steps = np.arange(T)
    rise = np.clip(steps / 40, 0.0, 1.0)
    angle = np.pi * (1.0 - rise * rise * (3.0 - 2.0 * rise))  # hanging (π) to upright (0), then still
    demo = demos.Demo(np.stack([np.cos(angle), np.sin(angle), np.gradient(angle, dt)], 1),
                      np.zeros((T, 1)), np.zeros(T), {"env": "pendulum_swingup"})
    still = np.stack([np.zeros(T), demo.obs[:, 0], demo.obs[:, 1], np.zeros(T), demo.obs[:, 2]], -1)
    parked, back = still.copy(), still.copy()
    parked[:, 0] = np.minimum(steps / 8, 1.0) * 1.5
    back[:, 0] = 1.5 * np.sin(np.pi * np.minimum(steps / 36, 1.0))
    ep = {"obs": jnp.asarray(np.stack([still, parked, back]), jnp.float32), "alive": jnp.ones((3, T)),
          "action": jnp.zeros((3, T, 1))}
    cfg = GWILConfig(expert_env="pendulum_swingup", agent_env="cartpole_swingup", num_envs=3, episode_length=T,
                     subsample=2, state_only=True, agent_obs_dims=(1, 2, 4), distance_scale="expert",
                     feature_scale="demo_std", agent_only_dims=(0,), agent_only_weight=2.0,
                     agent_only_scope="rest", replay_capacity=3 * T)
    cartpole = envs.make("cartpole_swingup")
    side = expert_side(cfg, demo, envs.make("pendulum_swingup"))
    at_rest = np.asarray(demo_at_rest(side.C_e, cfg.rest_tolerance))
    first_rest = int(np.argmax(at_rest))
    assert at_rest[first_rest:].all() and 36 < first_rest * cfg.subsample <= 40, at_rest  # the upright rest
    C_a, b = agent_side(cfg, cartpole, ep, side)
    np.testing.assert_allclose(C_a[0], C_a[1], atol=1e-6)  # GW sees the pole alone
    np.testing.assert_allclose(C_a[0], C_a[2], atol=1e-6)
    offsets = np.asarray(agent_only_offsets(cfg, cartpole, ep, side))
    np.testing.assert_allclose(offsets[1, -1], 2.0 * 1.5 / float(side.agent_scale), rtol=1e-5)  # weight × m / unit
    L = np.asarray(gw.rest_offset_cost(jnp.asarray(at_rest), jnp.asarray(offsets[1]), side.a, b[1]))
    np.testing.assert_allclose(L, at_rest[:, None] * offsets[1][None] ** 2, rtol=1e-6)

    _, out = jax.jit(make_gwil(cfg, demo).gw_rewards)(ep)
    gw2, rest_term = np.asarray(out.cost - out.linear_term), np.asarray(out.linear_term)
    assert gw2.max() < 1e-4, gw2
    on_diagonal = at_rest.mean() * offsets[1, -1] ** 2  # the parked cart's rest term on the identity plan
    assert rest_term[0] < 1e-6 and rest_term[2] < 1e-6 and 0.5 * on_diagonal < rest_term[1] < 1.01 * on_diagonal, (
        rest_term, on_diagonal)
    anchored = dataclasses.replace(cfg, agent_only_scope="anchor", start_anchor=1.0)
    from_start = np.asarray(distances_from_start(anchored, cartpole, ep, side, C_a))
    assert (from_start[2] - np.asarray(C_a[2, :, 0])).max() > 0.1  # the anchor charges the moves before the rest

    parsed = run.config_from(run.parse(["--pair", "pendulum_cartpole", "--agent-only-dims", "0",
                                        "--agent-only-scope", "rest", "--rest-tolerance", "0.1"]))
    assert (parsed.agent_only_scope, parsed.rest_tolerance) == ("rest", 0.1)
    with pytest.raises(ValueError, match="agent_only_scope 'rest' .* needs agent_only_dims"):
        dataclasses.replace(cfg, agent_only_dims=())
    with pytest.raises(ValueError, match=r"rest_tolerance must lie in \(0, 1\]"):
        dataclasses.replace(cfg, rest_tolerance=0.0)


def test_rest_pose_charges_the_mirror_image_that_gw_cannot_see():
    """The swing-up-then-rest demo of the test above, a cartpole whose pole copies it and one whose
    pole copies its mirror image (cos θ negated: hanging where the demo stands up). Every distance
    of the two is the same, so GW² is 0 for both; with rest_pose the mirror pays for resting where
    the demo does not (its squared distance from the demo's rest in the demo's std units over its
    spread), the copy nothing. rest_pose needs feature_scale "demo_std"."""
    from gwil_jax import gw
    from gwil_jax.gwil import demo_at_rest, expert_side, make_gwil, shared_features

    T, dt = 80, 0.02
    rise = np.clip(np.arange(T) / 40, 0.0, 1.0)
    angle = np.pi * (1.0 - rise * rise * (3.0 - 2.0 * rise))
    demo = demos.Demo(np.stack([np.cos(angle), np.sin(angle), np.gradient(angle, dt)], 1),
                      np.zeros((T, 1)), np.zeros(T), {"env": "pendulum_swingup"})
    copy = np.stack([np.zeros(T), demo.obs[:, 0], demo.obs[:, 1], np.zeros(T), demo.obs[:, 2]], -1)
    mirror = copy.copy()
    mirror[:, 1] *= -1.0
    ep = {"obs": jnp.asarray(np.stack([copy, mirror]), jnp.float32), "alive": jnp.ones((2, T)),
          "action": jnp.zeros((2, T, 1))}
    cfg = GWILConfig(expert_env="pendulum_swingup", agent_env="cartpole_swingup", num_envs=2, episode_length=T,
                     subsample=2, state_only=True, agent_obs_dims=(1, 2, 4), distance_scale="expert",
                     feature_scale="demo_std", replay_capacity=2 * T)
    _, plain = jax.jit(make_gwil(cfg, demo).gw_rewards)(ep)
    assert float(plain.cost.max()) < 1e-4, plain.cost  # GW cannot tell the mirror from the copy

    posed = dataclasses.replace(cfg, rest_pose=1.0)
    _, out = jax.jit(make_gwil(posed, demo).gw_rewards)(ep)
    pose = np.asarray(out.linear_term)
    side = expert_side(posed, demo, envs.make("pendulum_swingup"))
    at_rest = np.asarray(demo_at_rest(side.C_e, posed.rest_tolerance))
    x_a = np.asarray(shared_features(posed, envs.make("cartpole_swingup"), ep, side))
    upright_gap = ((np.asarray(side.features)[at_rest] - x_a[1][at_rest]) ** 2).sum(-1).mean()  # mirror vs demo
    on_diagonal = at_rest.mean() * upright_gap / float(side.spread) ** 2
    assert pose[0] < 1e-6 and float(out.cost[0]) < 1e-4, out
    assert float(out.cost[1]) > 0.5 * on_diagonal > 1e-2, (out.cost, on_diagonal)  # paid in GW² or in the term
    L = np.asarray(gw.feature_cost(side.features, jnp.asarray(x_a[1]), side.a, side.a))
    np.testing.assert_allclose(np.diag(L)[at_rest].mean(), upright_gap, rtol=1e-5)

    assert run.config_from(run.parse(["--pair", "pendulum_cartpole", "--feature-scale", "demo_std",
                                      "--rest-pose", "3"])).rest_pose == 3.0
    with pytest.raises(ValueError, match="rest_pose compares the two sides' features one by one"):
        dataclasses.replace(cfg, rest_pose=1.0, feature_scale="none")
    with pytest.raises(ValueError, match="rest_pose must be finite and >= 0"):
        dataclasses.replace(cfg, rest_pose=-1.0)


def test_travel_feature_makes_a_steady_speed_visible(demo_path):
    """The walker expert's demo and the same demo 1 m/s faster throughout have the same GW
    distances (a constant added to a feature of every step), and different ones once the distance
    travelled is a feature of both sides; the demo's travel then spans travel_feature × its other
    features' largest distance. Non-runners are refused before anything is traced."""
    from gwil_jax.gwil import agent_side, expert_side, feature_spread, make_gwil

    cheetah, walker = envs.make("cheetah_run"), envs.make("walker_walk")
    demo, walk = demos.load(demos.shipped("cheetah_run")), demos.load(demos.shipped("walker_walk"))
    faster = walk.obs.copy()
    faster[:, walker.x_velocity_dim] += 1.0
    cfg = GWILConfig(expert_env="cheetah_run", agent_env="walker_walk", episode_length=len(walk.obs), subsample=10)
    distances = {}
    for w in (0.0, 2.0):
        c = dataclasses.replace(cfg, travel_feature=w)
        side = expert_side(c, demo, cheetah)
        for name, obs in (("walk", walk.obs), ("faster", faster)):
            ep = {"obs": jnp.asarray(obs[None]), "action": jnp.asarray(walk.action[None]),
                  "alive": jnp.ones((1, len(obs)))}
            distances[name, w] = np.asarray(agent_side(c, walker, ep, side)[0][0])
        if w:
            travel = np.asarray(cheetah.travelled(demo.obs))[:: c.subsample]
            plain = jnp.asarray(cheetah.features(jnp.asarray(demo.obs), jnp.asarray(demo.action)))[:: c.subsample]
            np.testing.assert_allclose(float(side.travel_weight) * np.ptp(travel), w * float(feature_spread(plain)),
                                       rtol=1e-5)
    np.testing.assert_allclose(distances["walk", 0.0], distances["faster", 0.0], atol=1e-6)
    assert np.abs(distances["walk", 2.0] - distances["faster", 2.0]).max() > 0.1
    assert not np.allclose(distances["walk", 2.0], distances["walk", 0.0], atol=1e-2)
    cfg = run.config_from(run.parse(["--pair", "cheetah_walker", "--travel-feature", "3"]))
    assert cfg.travel_feature == 3.0
    with pytest.raises(ValueError, match="travel_feature must be finite and >= 0"):
        GWILConfig(travel_feature=-1.0)
    with pytest.raises(ValueError, match="pendulum_swingup and cartpole_swingup observe no horizontal velocity"):
        make_gwil(GWILConfig(travel_feature=1.0), demos.load(demo_path))


def test_demo_std_feature_scale_weighs_every_dimension_by_the_demos_spread(demo_path):
    """Under feature_scale 'demo_std' a dimension stretched 10× on both sides (the demo's angular
    velocity and the agent's) leaves both distance matrices as they were; raw, it does not."""
    from gwil_jax.gwil import agent_side, expert_side

    demo = demos.load(demo_path)
    T = len(demo.obs)
    stretch = np.array([1.0, 1.0, 10.0], np.float32)
    demo10 = demos.Demo(demo.obs * stretch, demo.action, demo.reward, demo.meta)
    obs = np.roll(demo.obs, 7, axis=0)  # another path in the same space
    ep, ep10 = ({"obs": jnp.asarray(o[None]), "alive": jnp.ones((1, T)), "action": jnp.zeros((1, T, 1))}
                for o in (obs, obs * stretch))
    task = envs.make("pendulum_swingup")
    matrices = {}
    for scale in ("demo_std", "none"):
        cfg = GWILConfig(expert_env="pendulum_swingup", agent_env="pendulum_swingup", episode_length=T,
                         subsample=4, state_only=True, distance_scale="expert", feature_scale=scale)
        for name, d, e in (("raw", demo, ep), ("stretched", demo10, ep10)):
            side = expert_side(cfg, d, task)
            matrices[scale, name] = (np.asarray(side.C_e), np.asarray(agent_side(cfg, task, e, side)[0][0]))
    for i in range(2):  # the demo's, then the agent's
        np.testing.assert_allclose(matrices["demo_std", "raw"][i], matrices["demo_std", "stretched"][i], atol=1e-5)
        assert np.abs(matrices["none", "raw"][i] - matrices["none", "stretched"][i]).max() > 0.1
    x = demo.obs[::4] / demo.obs[::4].std(0)
    C = np.linalg.norm(x[:, None] - x[None], axis=-1)
    np.testing.assert_allclose(matrices["demo_std", "raw"][0], C / C.max(), atol=1e-5)
    assert run.config_from(run.parse(["--pair", "pendulum_cartpole", "--agent-obs-dims", "1,2,4",
                                      "--feature-scale", "demo_std"])).feature_scale == "demo_std"
    with pytest.raises(ValueError, match="feature_scale must be one of"):
        GWILConfig(feature_scale="std")


def test_agent_i_of_a_seed_has_one_key_whatever_the_number_of_seeds():
    """What experiments/README's seed labels rest on: agent i of `--seed S --seeds K` is (S, i)."""
    np.testing.assert_array_equal(run.seed_keys(3, 4)[:2], run.seed_keys(3, 2))
    np.testing.assert_array_equal(run.seed_keys(3, 4)[0], jax.random.split(jax.random.PRNGKey(3), 1)[0])
    assert not np.array_equal(run.seed_keys(3, 4)[1], run.seed_keys(4, 1)[0])  # not "seed 4"
    assert run.seed_keys(0, 5).shape == (5, 2)


def test_pair_settings_apply_under_flags():
    """A pair brings its settings (the maze's, the cartpole's); explicit flags win; --expert-env/--agent-env
    keep the paper's."""
    cfg = run.config_from(run.parse(["--pair", "maze_reflected", "--preset", "cpu"]))
    assert (cfg.state_only, cfg.measure, cfg.distance_scale, cfg.episode_length) == (True, "ramp", "expert", 300)
    assert (cfg.num_envs, cfg.subsample, cfg.updates_per_iteration) == (4, 4, 600)
    cfg = run.config_from(run.parse(["--pair", "maze_reflected", "--preset", "gpu", "--no-state-only",
                                     "--measure", "uniform", "--episode-length", "1000"]))
    assert (cfg.state_only, cfg.measure, cfg.episode_length) == (False, "uniform", 1000)
    assert (cfg.num_envs, cfg.sac.batch_size, cfg.num_iterations, cfg.num_eval_envs) == (4, 256, 600, 16)
    cfg = run.config_from(run.parse(["--pair", "pendulum_cartpole", "--preset", "cpu", "--rest-pose", "0"]))
    assert (cfg.agent_obs_dims, cfg.agent_only_scope, cfg.rest_pose, cfg.updates_per_iteration) == ((1, 2, 4), "rest",
                                                                                                  0.0, 128)
    cfg = run.config_from(run.parse(["--expert-env", "pendulum_swingup", "--agent-env", "cartpole_swingup",
                                     "--preset", "cpu"]))
    assert (cfg.agent_obs_dims, cfg.distance_scale, cfg.feature_scale, cfg.start_anchor) == (None, "own", "none", 0.0)


def test_eval_objective_adds_each_fused_term_to_gw2_seed_by_seed():
    row = {"eval/gw2_per_seed": [0.01, 0.02, 0.03], "eval/anchor_term_per_seed": [0.5, 0.1, 0.2],
           "eval/rest_term_per_seed": [0.0, 0.05, 0.0], "eval/true_return_per_seed": [1.0, 2.0, 3.0]}
    np.testing.assert_allclose(run.eval_objective(row), [0.51, 0.17, 0.23])
    assert run.eval_objective({"eval/gw2_per_seed": [0.2, 0.1]}) == [0.2, 0.1]  # plain GW: GW² alone


@pytest.mark.parametrize("name", ["pendulum_cartpole-h100-pole-demo-std-4096-updates-cart-x-rest-2-pose-3",
                                  "pendulum_cartpole-h100-pole-demo-std-4096-updates-cart-x-rest-2-pose-3-seed-1"])
def test_the_pairs_gpu_command_is_the_shipped_bar_run(name):
    """`--pair pendulum_cartpole --preset gpu --seeds 5 --minutes 10` (with the run's --seed) is the
    config of the shipped H100 runs the README's results table reports against the bar: every field
    they wrote, and the defaults (the paper's behaviour) for fields added since."""
    with open(os.path.join(SHIPPED_POLICIES, name, "config.json")) as f:
        shipped = json.load(f)
    args = run.parse(["--pair", "pendulum_cartpole", "--preset", "gpu", "--seeds", "5", "--minutes", "10",
                      "--seed", str(shipped["seed"])])
    ours = json.loads(run.config_json(run.config_from(args), args))
    assert {field: ours[field] for field in shipped} == shipped
    assert cli.config_of(GWILConfig, shipped) == run.config_from(args)


def test_sac_flags_override_the_preset_and_reject_bad_values():
    cfg = run.config_from(run.parse(["--pair", "maze_reflected", "--preset", "gpu", "--hidden", "1024,1024",
                                     "--lr", "1e-4", "--init-alpha", "0.1", "--discount", "0.98",
                                     "--target-entropy", "-0.5"]))
    assert (cfg.sac.hidden, cfg.sac.init_alpha, cfg.sac.discount) == ((1024, 1024), 0.1, 0.98)
    assert cfg.sac.target_entropy_per_dim == -0.5
    assert cfg.sac.actor_lr == cfg.sac.critic_lr == cfg.sac.alpha_lr == 1e-4
    assert cfg.sac.batch_size == 256  # the pair's preset, untouched
    for flags, message in ((["--hidden", "256,x"], "comma-separated"), (["--hidden", "0"], "hidden"),
                           (["--lr", "0"], "--lr must be positive"), (["--discount", "1"], "discount"),
                           (["--batch-size", "0"], "batch_size"), (["--target-entropy", "nan"], "finite")):
        with pytest.raises(cli.UsageError, match=message):
            run.config_from(run.parse(["--pair", "maze_reflected", *flags]))
    # The experts' CLI takes the same flags.
    expert_cfg = train_expert.config_from(train_expert.parse(["--env", "cartpole_swingup", "--preset", "gpu",
                                                              "--init-alpha", "0.5"]))
    assert (expert_cfg.sac.init_alpha, expert_cfg.sac.actor_lr, expert_cfg.sac.batch_size) == (0.5, 1e-3, 1024)


def test_shipped_maze_policy_reaches_the_goal():
    """The GWIL policy learned on the CPU with the maze's pair settings (experiments/README.md),
    in our MJX task."""
    act = policy.load(SHIPPED_MAZE_POLICY)
    ep = evaluate.mjx_episode(act, "point_mass_maze_reflected", jax.random.PRNGKey(0), 300)
    assert ep.total == 1.0 and len(ep.reward) < 300, (ep.total, len(ep.reward))


def test_a_loaded_policy_acts_at_full_float32_matmul_precision():
    """`policy.load`'s actor runs at HIGHEST precision, as the recorded demos' does: a GPU's
    default (TF32) moves actions by ~1e-4. On a CPU the values are the same either way, so the
    lowered program is what shows it."""
    act = policy.load(SHIPPED_MAZE_POLICY)
    obs = np.zeros((3, act.observation_size), np.float32)
    np.testing.assert_array_equal(act(obs), np.asarray(act.jax_act(obs)))
    matmuls = [line for line in act.jax_act.lower(obs).as_text().splitlines() if "dot_general" in line]
    assert len(matmuls) >= 2 and all("precision = [HIGHEST, HIGHEST]" in line for line in matmuls), matmuls


def test_resume_counts_fields_an_older_config_lacks_as_their_defaults(tmp_path):
    cfg = cli.json_fields(GWILConfig())
    older = {k: v for k, v in cfg.items() if k != "gw_coarsen"}  # written before the field existed
    older["sac"] = {k: v for k, v in cfg["sac"].items() if k != "target_entropy_per_dim"}  # nested too
    (tmp_path / "config.json").write_text(json.dumps(older))
    stored = cli.stored_config(str(tmp_path))
    cli.check_run_dir(str(tmp_path), json.dumps(cfg), stored, defaults=cfg)
    with pytest.raises(cli.UsageError, match="another config"):
        cli.check_run_dir(str(tmp_path), json.dumps(dict(cfg, gw_coarsen=2)), stored, defaults=cfg)
    with pytest.raises(cli.UsageError, match="another config"):
        new_sac = dict(cfg["sac"], target_entropy_per_dim=0.0)
        cli.check_run_dir(str(tmp_path), json.dumps(dict(cfg, sac=new_sac)), stored, defaults=cfg)
    with pytest.raises(cli.UsageError, match="another config"):  # without defaults, a missing field differs
        cli.check_run_dir(str(tmp_path), json.dumps(cfg), stored)


def test_a_config_json_gives_back_its_config():
    cfg = run.config_from(run.parse(["--pair", "maze_reflected", "--preset", "cpu", "--agent-obs-dims", "2,3",
                                     "--hidden", "64,32", "--gw-epsilon", "1e-3"]))
    assert cli.config_of(GWILConfig, json.loads(run.config_json(cfg, run.parse(["--pair", "maze_reflected"])))) == cfg
    assert cli.config_of(GWILConfig, {"num_envs": 8}) == GWILConfig(num_envs=8)  # the rest: the defaults
    with pytest.raises(cli.UsageError, match=r"^DIR/config.json is damaged \(num_envs must be at least 1, got -1\)$"):
        cli.config_of(GWILConfig, {"num_envs": -1}, "DIR/config.json")
    with pytest.raises(cli.UsageError, match="is damaged"):
        cli.config_of(GWILConfig, {"sac": {"hidden": "wide"}})


def test_minutes_budget_stops_on_the_last_pass_that_fits():
    assert not cli.out_of_time(498.0, 11.0, minutes=8.5)  # the next pass would end at 509 s ≤ 510 s
    assert cli.out_of_time(500.0, 11.0, minutes=8.3)  # the next pass would end at 511 s > 498 s
    assert not cli.out_of_time(1e9, 1e9, minutes=None)
    assert cli.out_of_time(0.0, 0.1, minutes=0)


def test_a_first_ctrl_c_asks_to_stop_and_a_second_interrupts(capsys):
    before = signal.signal(signal.SIGINT, signal.default_int_handler)  # whatever the test runner set
    try:
        with cli.StopRequest() as stop:
            assert not stop.requested
            signal.raise_signal(signal.SIGINT)
            assert stop.requested and "Ctrl-C again stops at once" in capsys.readouterr().err
            with pytest.raises(KeyboardInterrupt):
                signal.raise_signal(signal.SIGINT)
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, before)


def test_creatable_paths_are_checked_and_nothing_is_made(tmp_path):
    cli.check_creatable(str(tmp_path / "new" / "deeper" / "x.npz"), "the demo")  # parents are made on writing
    assert os.listdir(tmp_path) == []
    (tmp_path / "file").write_text("")
    with pytest.raises(cli.UsageError, match="file is not a writable directory"):
        cli.check_creatable(str(tmp_path / "file" / "x.npz"), "the demo")
    with pytest.raises(cli.UsageError, match="it is a directory"):
        cli.check_creatable(str(tmp_path), "the demo")
    locked = tmp_path / "locked.npz"
    locked.write_text("")
    locked.chmod(0o444)
    if not os.access(locked, os.W_OK):  # root may write it regardless
        with pytest.raises(cli.UsageError, match="it is read-only"):
            cli.check_creatable(str(locked), "the demo")


def test_a_command_prints_only_its_own_output(tmp_path):
    """Its stdout is its result (evaluate's: one JSON line), so nothing an import prints reaches
    it (mujoco-mjx 4.1 prints two lines when NVIDIA Warp is absent); bad input: one stderr line."""
    out = subprocess.run([sys.executable, "-m", "gwil_jax.evaluate", str(tmp_path / "no-run")],
                         capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert out.returncode == 2 and out.stdout == ""
    assert out.stderr.strip().splitlines() == [f"error: {tmp_path / 'no-run' / 'config.json'} not found: "
                                               f"is {tmp_path / 'no-run'} a gwil_jax.run or train_expert directory?"]
    (tmp_path / "unfinished").mkdir()
    (tmp_path / "unfinished" / "config.json").write_text("{}")
    with pytest.raises(FileNotFoundError, match="the run writes it at each checkpoint and at its end"):
        policy.load(str(tmp_path / "unfinished"))
    (tmp_path / "unfinished" / "policy.msgpack").write_bytes(b"garbage")
    with pytest.raises(ValueError, match=r"config.json is not the config of a gwil_jax.run .*KeyError: 'env'"):
        policy.load(str(tmp_path / "unfinished"))
    (tmp_path / "unfinished" / "config.json").write_text(json.dumps({"env": "pendulum_swingup",
                                                                     "sac": {"hidden": [8]}}))
    with pytest.raises(ValueError, match="policy.msgpack does not hold this run's policy"):
        policy.load(str(tmp_path / "unfinished"))


def test_compile_cache_goes_under_the_user_cache_unless_jax_is_told_otherwise(tmp_path, monkeypatch):
    import jax

    before = jax.config.jax_compilation_cache_dir
    try:
        monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", "")
        assert cli.use_compile_cache() is None  # empty: the user turned it off
        monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "mine"))
        assert cli.use_compile_cache() == str(tmp_path / "mine")
        monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR")
        monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
        assert cli.use_compile_cache() == str(tmp_path / "gwil_jax" / "jax") == jax.config.jax_compilation_cache_dir
    finally:
        jax.config.update("jax_compilation_cache_dir", before)


def test_resume_log_cuts_back_to_the_checkpoint(tmp_path):
    """A run killed between checkpoints: its log is cut to the restored iteration, a last line cut
    off mid-write goes, and a kept last row missing its newline gets one (the next row appends)."""
    log = tmp_path / cli.LOG_FILE
    assert cli.resume_log(str(tmp_path), 5) == [] and not log.exists()
    row = lambda i: json.dumps({"iteration": i, "seconds": float(i)})  # noqa: E731
    log.write_text(row(1) + "\n" + row(2) + "\n" + row(3) + "\n" + '{"iteration": 4, "sec')
    assert [r["iteration"] for r in cli.resume_log(str(tmp_path), 2)] == [1, 2]
    assert log.read_text() == row(1) + "\n" + row(2) + "\n"
    log.write_text(row(1) + "\n" + row(2))
    assert len(cli.resume_log(str(tmp_path), 2)) == 2 and log.read_text() == row(1) + "\n" + row(2) + "\n"
    log.write_text("".join(row(i) + "\n" for i in (1, 2, 3, 2, 3)))  # iterations twice, by an older resume
    assert [r["iteration"] for r in cli.resume_log(str(tmp_path), 2)] == [1, 2]
    assert log.read_text() == row(1) + "\n" + row(2) + "\n"
    before = row(1) + "\n[]\n" + row(2) + "\n"
    log.write_text(before)
    with pytest.raises(cli.UsageError, match="line 2 of .* is not a log row"):
        cli.resume_log(str(tmp_path), 2)
    assert log.read_text() == before
