"""The tasks of the paper's domain pairs, as batched MJX environments with the Brax API.

    import envs
    env = envs.make("cartpole_swingup")        # a brax.envs.Env on the MJX pipeline
    envs.names()                                # every registered task

A new task: one file per family defining a `base.Task` subclass, one line in `_REGISTRY`.
"""

from __future__ import annotations

import ctypes.util
import functools
import os
from typing import Callable, Dict, List, Tuple

# MuJoCo picks its OpenGL backend when first imported: without a display, offscreen rendering
# (the videos) needs EGL, a GPU driver's or Mesa's. Asking for EGL where libEGL is missing
# would make `import mujoco` itself fail, so it is only chosen when found. A user's own MUJOCO_GL wins.
if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY") and ctypes.util.find_library("EGL"):
    os.environ["MUJOCO_GL"] = "egl"

from envs import quiet_mjx  # noqa: F401  (before anything else imports mujoco.mjx)
from envs import base
from envs.base import AS_SHIPPED, FAST, FEW_ITERATIONS, MJXSettings, Task
from envs.cartpole import CartpoleSwingup
from envs.cheetah import CheetahRun
from envs.maze import PointMassMaze
from envs.pendulum import PendulumSwingup
from envs.walker import Walker

_REGISTRY: Dict[str, Callable[..., Task]] = {
    "pendulum_swingup": PendulumSwingup,
    "cartpole_swingup": CartpoleSwingup,
    "cartpole_swingup_sparse": functools.partial(CartpoleSwingup, sparse=True),
    "cheetah_run": CheetahRun,
    "walker_walk": functools.partial(Walker, move_speed=1.0),
    "walker_run": functools.partial(Walker, move_speed=8.0),
    "point_mass_maze": PointMassMaze,
    "point_mass_maze_reflected": functools.partial(PointMassMaze, reflected=True),
}


# Our task → dm_control's (domain, task): the reference each DMC task is tested against.
DM_CONTROL_NAMES: Dict[str, Tuple[str, str]] = {
    "pendulum_swingup": ("pendulum", "swingup"),
    "cartpole_swingup": ("cartpole", "swingup"),
    "cartpole_swingup_sparse": ("cartpole", "swingup_sparse"),
    "cheetah_run": ("cheetah", "run"),
    "walker_walk": ("walker", "walk"),
    "walker_run": ("walker", "run"),
}


def names() -> List[str]:
    return sorted(_REGISTRY)


def make(name: str, **kwargs) -> Task:
    """A fresh task by registry name; keyword arguments go to its constructor."""
    if name not in _REGISTRY:
        raise ValueError(f"unknown task {name!r}; known tasks: {', '.join(names())}")
    return _REGISTRY[name](**kwargs)


__all__ = ["AS_SHIPPED", "DM_CONTROL_NAMES", "FAST", "FEW_ITERATIONS", "MJXSettings", "Task", "base", "make", "names"]
