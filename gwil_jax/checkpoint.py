"""Orbax checkpoints of a training state pytree (train state, buffer, PRNG key, iteration).

The state is saved as its flat list of leaves: MJX data holds zero-size arrays, which orbax
refuses to write, and restoring needs a state of the same structure anyway (`like`). Leaves
may be left out on purpose (`save`'s `keep`, e.g. a replay buffer of a gigabyte), and then come
back as `like` has them where `restore_latest` is told they need not be there (`required`).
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
    # The handler named, so that a fresh manager can read a checkpoint's metadata (`_saved_keys`).
    return ocp.CheckpointManager(os.path.abspath(directory),
                                 options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep),
                                 item_handlers=ocp.StandardCheckpointHandler())


def _pack(state: Any, keep: Optional[Any] = None) -> dict:
    """state's leaves by name, those of zero size and those `keep` (bools of state's structure,
    None: all True) marks False left out."""
    leaves = jax.tree.leaves(state)
    flags = [True] * len(leaves) if keep is None else [bool(f) for f in jax.tree.leaves(keep)]
    if len(flags) != len(leaves):
        raise ValueError(f"the mask has {len(flags)} leaves, the state {len(leaves)}")
    return {f"leaf{i:05d}": x for i, (x, k) in enumerate(zip(leaves, flags)) if k and x.size > 0}


def save(mgr: ocp.CheckpointManager, step: int, state: Any, keep: Optional[Any] = None) -> None:
    """Write `state` as checkpoint `step`; `keep`, a pytree of bools of state's structure, leaves
    out the leaves marked False (None: all are written)."""
    mgr.save(int(step), args=ocp.args.StandardSave(_pack(state, keep)))
    mgr.wait_until_finished()


def _saved_keys(mgr: ocp.CheckpointManager, step: int) -> Optional[set]:
    """The leaf names checkpoint `step` holds, from its metadata; None if that cannot be read
    (then a restore asks for every leaf, and fails there if one is missing)."""
    try:
        return set(mgr.item_metadata(step).keys())
    except Exception:  # an older orbax, or damaged metadata: the restore itself says what is wrong
        return None


class CheckpointError(Exception):
    """No checkpoint of a run could be read; the message is one line for the user."""


def restore_latest(mgr: ocp.CheckpointManager, like: Any, required: Optional[Any] = None) -> Optional[Any]:
    """The latest readable checkpoint, restored into the structure (and shapes) of `like`; None
    if there is none. Those that cannot be read (damaged: a disk filled, a copy cut short) are
    skipped for an older one, and removed once it is read, saying so on stderr;
    `CheckpointError` if none can be read. `required`, a pytree of bools of like's structure
    (None: all True), marks True the leaves a checkpoint must hold; those marked False
    (`save`'s `keep`) it may lack, and they come back as in `like`.

    Leaves come back on the default device uncommitted, like the outputs of a jitted init: orbax's
    own arrays are committed to a device, and jit keys its cache on that, so a resumed run would
    compile its step again (tens of seconds). A multi-device layout re-places the state after."""
    steps = sorted(mgr.all_steps(), reverse=True)
    if not steps:
        return None
    host = jax.tree.map(lambda x: np.empty(x.shape, x.dtype), _pack(like))  # a numpy target: numpy back
    required_keys = set(_pack(like, required))
    unreadable = []
    for step in steps:
        try:
            saved = _saved_keys(mgr, step)
            if saved is not None and not required_keys <= saved:
                raise KeyError(f"it lacks {len(required_keys - saved)} of the state's leaves")
            target = host if saved is None else {k: v for k, v in host.items() if k in saved}
            packed = mgr.restore(step, args=ocp.args.StandardRestore(target))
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
