"""Expert demonstrations: our `.npz` files and the paper code's pickles.

An `.npz` demo holds `obs` (T × d_obs), `action` (T × d_act), `reward` (T) and `meta`, a JSON
string (env name, return, seed, training steps, wall-clock, device, package versions).
The paper's code stores a pickle of {'obs': T × d_obs, 'action': T × d_act}.
"""

from __future__ import annotations

import json
import os
import pickle
import tempfile
from typing import Any, Dict, NamedTuple

import numpy as np


_REPOSITORY = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def shipped_name(env: str) -> str:
    """`experiments/demos/<env>.npz`: where the demo of task `env` ships, relative to the repository."""
    return os.path.join("experiments", "demos", f"{env}.npz")


def shipped(env: str) -> str:
    """The path of the shipped demo of task `env` in the checkout that holds this package,
    whichever directory the command runs in (the file may not exist)."""
    return os.path.join(_REPOSITORY, shipped_name(env))


class Demo(NamedTuple):
    obs: np.ndarray  # (T, d_obs) float32
    action: np.ndarray  # (T, d_act) float32
    reward: np.ndarray  # (T,) float32; NaN where the source had none (paper pickles)
    meta: Dict[str, Any]


class DemoError(ValueError):
    """A demonstration file that cannot be used; the message is one line for the user."""


def _validated(obs, action, reward, meta, path) -> Demo:
    obs, action = np.asarray(obs, np.float32), np.asarray(action, np.float32)
    if obs.ndim != 2 or action.ndim != 2 or len(obs) != len(action) or len(obs) == 0:
        raise DemoError(f"{path}: expected obs (T, d_obs) and action (T, d_act) with the same T > 0, "
                        f"got {obs.shape} and {action.shape}")
    reward = np.full(len(obs), np.nan, np.float32) if reward is None else np.asarray(reward, np.float32)
    if reward.shape != (len(obs),):
        raise DemoError(f"{path}: reward has shape {reward.shape}, expected ({len(obs)},)")
    if not (np.all(np.isfinite(obs)) and np.all(np.isfinite(action))):
        raise DemoError(f"{path}: obs or action contain NaN or inf")
    return Demo(obs, action, reward, dict(meta))


def load(path: str) -> Demo:
    """Read an `.npz` demo or a paper-code pickle; raises DemoError with a one-line reason."""
    if not os.path.isfile(path):
        raise DemoError(f"demo file not found: {path}")
    try:
        if path.endswith(".npz"):
            with np.load(path, allow_pickle=False) as f:
                meta = json.loads(str(f["meta"])) if "meta" in f else {}
                return _validated(f["obs"], f["action"], f["reward"] if "reward" in f else None, meta, path)
        with open(path, "rb") as f:
            raw = pickle.load(f)
    except DemoError:
        raise
    except Exception as e:  # a corrupt or foreign file: say so in one line
        raise DemoError(f"{path}: not a readable demo ({type(e).__name__}: {e})") from None
    if not isinstance(raw, dict) or "obs" not in raw or "action" not in raw:
        raise DemoError(f"{path}: a pickle demo must be a dict with 'obs' and 'action'")
    return _validated(raw["obs"], raw["action"], raw.get("reward"), {"source": "pickle"}, path)


def save(path: str, demo: Demo) -> None:
    """Write atomically (a temporary file, then rename): a failed write leaves `path` untouched."""
    demo = _validated(*demo, path=path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".npz", dir=os.path.dirname(os.path.abspath(path)))
    os.close(fd)
    try:
        np.savez_compressed(tmp, obs=demo.obs, action=demo.action, reward=demo.reward,
                            meta=np.asarray(json.dumps(demo.meta, sort_keys=True)))
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
