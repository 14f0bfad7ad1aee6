"""The benchmark scripts refuse bad input in one line before they time anything."""

import os
import subprocess
import sys

import pytest

BENCHMARKS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks")


def test_scaling_checks_every_point_before_timing_the_first(tmp_path):
    out = tmp_path / "scaling.json"
    # The first point is fine; the second (episode length 1) is not: nothing may be timed or written.
    cmd = [sys.executable, os.path.join(BENCHMARKS, "scaling.py"), "--preset", "cpu", "--num-envs", "4",
           "--episode-length", "100,1", "--seeds", "1", "--solver", "cg", "--repeats", "1", "--out", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "error: episode_length 1 with subsample 10 compares 1 step of each episode: GW needs at least 2"]
    assert not out.exists() and os.listdir(tmp_path) == []


@pytest.mark.parametrize("script", ["scaling.py", "env_throughput.py", "gw_solvers.py", "sac_throughput.py"])
def test_results_that_cannot_be_written_are_refused_when_the_flags_are_read(script, tmp_path):
    done = subprocess.run([sys.executable, os.path.join(BENCHMARKS, script), "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.strip().splitlines()[-1] == (
        f"{script}: error: argument --out: cannot write the output {tmp_path}: it is a directory")
