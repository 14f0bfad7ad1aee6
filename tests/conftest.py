"""Tests compile afresh: no persistent compilation cache shared with users' runs
(`cli.use_compile_cache`). One for this session only, removed at its end, lets tests that
build the same program (the same task's step, say) compile it once; pytest-xdist's workers
inherit it from the controller, which sets it before they start, and share it."""

import os
import shutil
import signal
import tempfile

import pytest

# Compiling, not running, is most of the suite's time on a CPU: with LLVM's optimisations off
# (jax's own flag) the suite took 514 s instead of 697 s, run back to back on one clean clone on
# 2 cores. Set here, before jax is imported, so that xdist's workers and the tests'
# subprocesses inherit it.
os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")
# The suite is CI's, written for CPU jax: on a machine with a GPU it runs on the CPU too, unless
# told otherwise (JAX_PLATFORMS=cuda; then also XLA_PYTHON_CLIENT_PREALLOCATE=false, since each
# xdist worker would otherwise claim 75 % of the GPU's memory).
os.environ.setdefault("JAX_PLATFORMS", "cpu")
# On a GPU, XLA's Triton GEMM fusion aborts the process while compiling the tests' tiny GWIL
# iteration (jax 0.11.2, H200: triton_tiling_propagation.cc "Check failed: src_fragment_it !=
# src_fragments_order.end()"); with it off those tests pass. Our GPU runs' sizes compile with it.
if os.environ["JAX_PLATFORMS"] != "cpu" and "xla_gpu_enable_triton_gemm" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} --xla_gpu_enable_triton_gemm=false".strip()

if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _SESSION_CACHE = tempfile.mkdtemp(prefix="gwil_jax-test-jax-cache-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _SESSION_CACHE
else:
    _SESSION_CACHE = None


def pytest_sessionfinish(session, exitstatus):
    if _SESSION_CACHE is not None:
        shutil.rmtree(_SESSION_CACHE, ignore_errors=True)


@pytest.fixture
def ctrl_c_after_iteration(monkeypatch):
    """`ctrl_c_after_iteration(n)`: a Ctrl-C (SIGINT) arrives as a run reports iteration n's line
    (`cli.report`, called on evaluated iterations), so it is asked to stop during that iteration;
    `ctrl_c_after_iteration(None)`: no more."""
    from gwil_jax import cli

    report = cli.report

    def arm(iteration) -> None:
        def report_then_ctrl_c(bar, done, *args, **kwargs):
            report(bar, done, *args, **kwargs)
            if done == iteration:
                signal.raise_signal(signal.SIGINT)

        monkeypatch.setattr(cli, "report", report_then_ctrl_c)

    return arm
