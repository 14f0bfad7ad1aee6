"""The benchmark scripts refuse bad input in one line before they time anything."""

import json
import os
import subprocess
import sys

import pytest

BENCHMARKS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks")


def test_scaling_checks_every_point_before_timing_the_first(tmp_path):
    out = tmp_path / "scaling.json"
    # The first point is fine; the second (episode length 1) is not: nothing may be timed or written.
    cmd = [sys.executable, os.path.join(BENCHMARKS, "scaling.py"), "--preset", "cpu", "--num-envs", "4",
           "--episode-length", "100,1", "--seeds", "1", "--solver", "cg", "--time-alignment", "0,1", "--repeats", "1",
           "--out", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "error: episode_length 1 with subsample 10 compares 1 step of each episode: GW needs at least 2"]
    assert not out.exists() and os.listdir(tmp_path) == []


@pytest.mark.parametrize("script", ["scaling.py", "env_throughput.py", "gw_solvers.py", "sac_throughput.py",
                                    "time_to_threshold.py"])
def test_results_that_cannot_be_written_are_refused_when_the_flags_are_read(script, tmp_path):
    done = subprocess.run([sys.executable, os.path.join(BENCHMARKS, script), "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.strip().splitlines()[-1] == (
        f"{script}: error: argument --out: cannot write the output {tmp_path}: it is a directory")


def test_time_to_threshold_finds_the_first_evaluation_of_the_mean_or_median_and_of_each_seed(tmp_path):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "config.json").write_text(json.dumps({"agent_env": "walker_walk", "num_envs": 64, "seeds": 2}))
    rows = [{"iteration": 1, "env_steps": 100, "seconds": 10.0},  # not evaluated
            {"iteration": 2, "env_steps": 200, "seconds": 20.0, "eval/speed": 0.0, "eval/speed_per_seed": [1.2, -1.2]},
            {"iteration": 3, "env_steps": 300, "seconds": 30.0, "eval/speed": -0.5, "eval/speed_per_seed": [0.1, -1.1]},
            {"iteration": 4, "env_steps": 400, "seconds": 40.0, "eval/speed": 1.0, "eval/speed_per_seed": [0.9, 1.1]}]
    (run_dir / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows) + '{"iteration": 5, "se')
    out = tmp_path / "t.json"
    script = os.path.join(BENCHMARKS, "time_to_threshold.py")
    for absolute, mean_at, seed_at in [(True, 2, [2, 2]), (False, 4, [2, 4])]:
        done = subprocess.run([sys.executable, script, str(run_dir), "--metric", "eval/speed", "--threshold", "1",
                               "--out", str(out)] + (["--absolute"] if absolute else []),
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr
        (result,) = json.loads(out.read_text())["runs"]
        # |speed|: seeds going opposite ways do not cancel in the mean (1.2 at iteration 2).
        assert result["mean_reached"]["iteration"] == mean_at and result["evaluations"] == 3
        assert [hit["iteration"] for hit in result["seed_reached"]] == seed_at and result["seeds_reaching"] == 2
        assert result["config"] == {"agent_env": "walker_walk", "num_envs": 64, "seeds": 2}
    # The median of three seeds: 0.9 at iteration 3, then 1.0 (the mean gets to 1 at iteration 2).
    rows = [{"iteration": i, "env_steps": 100 * i, "seconds": 10.0 * i, "eval/true_return": sum(seeds) / 3,
             "eval/true_return_per_seed": seeds} for i, seeds in [(2, [3.0, 0.0, 0.0]), (3, [0.0, 0.9, 2.0]),
                                                                 (4, [1.0, 1.0, 0.0])]]
    (run_dir / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    for flags, reached in [([], ("mean_reached", 2)), (["--median"], ("median_reached", 4))]:
        done = subprocess.run([sys.executable, script, str(run_dir), "--threshold", "1", "--out", str(out)] + flags,
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr
        (result,) = json.loads(out.read_text())["runs"]
        assert result[reached[0]]["iteration"] == reached[1]
    assert result["best"] == {"iteration": 4, "seconds": 40.0, "value": 1.0}  # the best median
    done = subprocess.run([sys.executable, script, str(run_dir), "--metric", "eval/gw2", "--threshold", "1",
                           "--out", str(tmp_path / "never.json")], capture_output=True, text=True, timeout=300)
    assert done.returncode == 2 and done.stderr.strip() == f"error: {run_dir}: no row logs 'eval/gw2'"
    assert not (tmp_path / "never.json").exists()
