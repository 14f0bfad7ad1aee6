"""Orbax checkpoints of a training state pytree (train state, buffer, PRNG key, iteration).

The state is saved as its flat list of leaves: MJX data holds zero-size arrays, which orbax
refuses to write, and restoring needs a state of the same structure anyway (`like`).
"""

from __future__ import annotations

import os
import sys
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


class CheckpointError(Exception):
    """No checkpoint of a run could be read; the message is one line for the user."""


def restore_latest(mgr: ocp.CheckpointManager, like: Any) -> Optional[Any]:
    """The latest readable checkpoint, restored into the structure (and shapes) of `like`; None
    if there is none. Those that cannot be read (damaged: a disk filled, a copy cut short) are
    skipped for an older one, and removed once it is read, saying so on stderr;
    `CheckpointError` if none can be read.

    Leaves come back on the default device uncommitted, like the outputs of a jitted init: orbax's
    own arrays are committed to a device, and jit keys its cache on that, so a resumed run would
    compile its step again (tens of seconds). A multi-device layout re-places the state after."""
    steps = sorted(mgr.all_steps(), reverse=True)
    if not steps:
        return None
    host = jax.tree.map(lambda x: np.empty(x.shape, x.dtype), _pack(like))  # a numpy target: numpy back
    unreadable = []
    for step in steps:
        try:
            packed = mgr.restore(step, args=ocp.args.StandardRestore(host))
            break
        except Exception as e:  # orbax's and tensorstore's errors share no base class
            reason = f"{type(e).__name__}: {str(e).splitlines()[0][:200] if str(e) else ''}"
            print(f"checkpoint {step} in {mgr.directory} cannot be read ({reason})", file=sys.stderr)
            unreadable.append(step)
    else:  # none is read: nothing is removed (a state of another structure, say, fails them all)
        raise CheckpointError(f"no checkpoint in {mgr.directory} can be read (the last error: {reason})")
    for bad in unreadable:  # damaged, as an older one reads: removed, or the resumed run could not
        mgr.delete(bad)     # save that step again (orbax skips a step it holds)
        print(f"removed checkpoint {bad}; resuming from {step}", file=sys.stderr)
    leaves, treedef = jax.tree.flatten(like)
    return treedef.unflatten([jnp.asarray(packed[f"leaf{i:05d}"]) if f"leaf{i:05d}" in packed else x
                              for i, x in enumerate(leaves)])
