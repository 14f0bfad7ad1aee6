"""Orbax checkpoints of a training state pytree (train state, buffer, PRNG key, iteration).

The state is saved as its flat list of leaves: MJX data holds zero-size arrays, which orbax
refuses to write, and restoring needs a state of the same structure anyway (`like`).
"""

from __future__ import annotations

import os
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp


def manager(directory: str, max_to_keep: int = 2) -> ocp.CheckpointManager:
    return ocp.CheckpointManager(os.path.abspath(directory),
                                 options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep))


def _pack(state: Any) -> dict:
    return {f"leaf{i:05d}": x for i, x in enumerate(jax.tree.leaves(state)) if x.size > 0}


def save(mgr: ocp.CheckpointManager, step: int, state: Any) -> None:
    mgr.save(int(step), args=ocp.args.StandardSave(_pack(state)))
    mgr.wait_until_finished()


def restore_latest(mgr: ocp.CheckpointManager, like: Any) -> Optional[Any]:
    """The latest checkpoint, restored into the structure (and shapes) of `like`; None if none.

    Leaves come back on the default device uncommitted, like the outputs of a jitted init: orbax's
    own arrays are committed to a device, and jit keys its cache on that, so a resumed run would
    compile its step again (tens of seconds). A multi-device layout re-places the state after."""
    step = mgr.latest_step()
    if step is None:
        return None
    host = jax.tree.map(lambda x: np.empty(x.shape, x.dtype), _pack(like))  # a numpy target: numpy back
    packed = mgr.restore(step, args=ocp.args.StandardRestore(host))
    leaves, treedef = jax.tree.flatten(like)
    return treedef.unflatten([jnp.asarray(packed[f"leaf{i:05d}"]) if f"leaf{i:05d}" in packed else x
                              for i, x in enumerate(leaves)])
