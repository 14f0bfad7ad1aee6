"""Imports `mujoco.mjx` without the two lines that mujoco-mjx 4.1 prints on stdout when NVIDIA
Warp, an optional backend that we do not use, is absent ("Failed to import warp: …", "Failed to
import mujoco_warp: …"): they would precede every command's output and break those whose stdout
is JSON (`gwil_jax.evaluate`). Anything else the import prints is passed on."""

import contextlib
import io
import sys

with contextlib.redirect_stdout(io.StringIO()) as _output:
    from mujoco import mjx  # noqa: F401

for _line in _output.getvalue().splitlines(keepends=True):
    if not _line.startswith(("Failed to import warp:", "Failed to import mujoco_warp:")):
        sys.stdout.write(_line)
