"""The benchmark scripts refuse bad input in one line before they time anything."""

import os
import subprocess
import sys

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
