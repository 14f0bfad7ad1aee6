"""The README's Python examples run as written and do what their comments say."""

import os
import re

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run_readme_examples() -> list:
    """Each ```python block of README.md run in a namespace of its own: the namespaces, in order."""
    with open(os.path.join(ROOT, "README.md")) as f:
        blocks = re.findall(r"```python\n(.*?)```", f.read(), re.S)
    spaces = []
    for block in blocks:
        spaces.append({})
        exec(compile(block, "README.md", "exec"), spaces[-1])
    return spaces


def test_readme_examples_run_and_their_comments_hold():
    spaces = run_readme_examples()
    assert len(spaces) == 2, "the README's examples: the GW solver and the tasks"
    solver, tasks = spaces
    assert solver["out"].coupling.shape == (8, 100, 100)
    np.testing.assert_allclose(solver["r"].sum(1), -solver["out"].cost, rtol=1e-4, atol=1e-7)
    assert tasks["state"].obs.shape[0] == 1024
