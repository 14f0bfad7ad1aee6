"""Several local devices for one compiled GWIL step: a 1-D mesh and where each array lives.

Two layouts, chosen by `plan(num_devices, seeds, num_envs)`:

* "seeds": with `--seeds K` and K a multiple of the device count, the leading seed axis of the
  (vmapped) training state is split over the devices and each device runs the vmapped step on
  its own seeds (`jax.shard_map`): seeds never interact, so the step has no communication —
  not even the loop-exit votes a partitioned vmap of a `while_loop` would need.
* "episodes": otherwise one group of seeds is replicated, and inside the step the batch of
  parallel episodes (rollout and GW solves) and every sampled SAC batch are split over the
  devices. XLA's partitioner then averages the SAC gradients across devices (the loss is a
  mean over the split batch) and gathers the episodes into the replicated replay buffer.

Either way it is the same `jax.jit` program as on one device; only shardings differ. Several
hosts: call `jax.distributed.initialize()` first, then the mesh spans every process's devices.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple, Optional

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "devices"


class Plan(NamedTuple):
    layout: str  # "single", "seeds" or "episodes"
    mesh: Optional[Mesh]

    @property
    def spec(self) -> PartitionSpec:
        """Where seed-stacked arrays live: split along the seeds, or replicated."""
        return PartitionSpec(AXIS) if self.layout == "seeds" else PartitionSpec()

    def place(self, state: Any) -> Any:
        """Move a seed-stacked state to where this layout keeps it."""
        if self.mesh is None:
            return state
        return jax.device_put(state, NamedSharding(self.mesh, self.spec))

    def jit(self, fn: Callable) -> Callable:
        """`jax.jit` of a seed-vmapped `fn` (every input and output seed-stacked), laid out."""
        if self.mesh is None:
            return jax.jit(fn)
        if self.layout == "seeds":
            # fn jitted inside as well: without that call boundary, jaxlib 0.11.2's Shardy
            # canonicaliser segfaults compiling a shard_map of vmapped mjx.step (0.10 and 0.12 do not).
            return jax.jit(jax.shard_map(jax.jit(fn), mesh=self.mesh, in_specs=self.spec, out_specs=self.spec,
                                         check_vma=False))
        return jax.jit(fn, out_shardings=NamedSharding(self.mesh, self.spec))

    def split_batch(self) -> Optional[Callable[[Any], Any]]:
        """For the "episodes" layout: a function that splits leading batch axes over the devices
        (a sharding constraint, used inside the compiled step); None otherwise."""
        if self.layout != "episodes":
            return None
        sharding = NamedSharding(self.mesh, PartitionSpec(AXIS))
        return lambda tree: jax.tree.map(lambda x: jax.lax.with_sharding_constraint(x, sharding), tree)


def plan(num_devices: Optional[int], seeds: int, *batch_sizes: int) -> Plan:
    """The layout for `num_devices` local devices (None: all of them) of `seeds` seeds whose
    step splits `batch_sizes` (episodes, evaluation episodes, SAC batch); ValueError if neither
    the seeds nor every batch divides over the devices."""
    available = jax.local_devices() if jax.process_count() == 1 else jax.devices()
    n = len(available) if num_devices is None else num_devices
    if not 1 <= n <= len(available):
        raise ValueError(f"--devices must be between 1 and {len(available)} (the devices here), got {n}")
    if n == 1:
        return Plan("single", None)
    mesh = Mesh(np.array(available[:n]), (AXIS,))
    if seeds % n == 0:
        return Plan("seeds", mesh)
    if all(size % n == 0 for size in batch_sizes):
        return Plan("episodes", mesh)
    raise ValueError(f"{n} devices split neither the {seeds} seeds nor the batches {batch_sizes} (episodes, "
                     f"evaluation episodes, SAC batch): use multiples of {n}")
