"""Where train_step's arrays live when it runs on several devices (docs/architecture.md,
"Several devices").

One mesh axis, ``"envs"``, spans the devices. The parallel episodes (the rollout's
episode axis), the batches that PPO and the model learn from, and the model's replay
buffer (its pair axis) are split along it; networks, optimiser states, running statistics
and the RNG are replicated. ``Layout`` states that as sharding constraints on the one
Algorithm-1 program, and XLA's SPMD partitioner (GSPMD) splits the program accordingly:
each device steps its own episodes and computes its share of every sum over a batch,
and XLA inserts the all-reduces (e.g. the sum over a minibatch's devices that averages a
gradient). The maths is the single-device program's, so results equal it up to the order
of float sums. With one device (or no mesh) a Layout constrains nothing.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

import jax
from jax.sharding import AxisType, Mesh, NamedSharding, PartitionSpec

AXIS = "envs"


def make_mesh(num_devices: int | None = None) -> Mesh:
    """A one-axis ("envs") mesh over the first ``num_devices`` devices (default: all of
    them, of every process in a multi-host run)."""
    devices = jax.devices()
    count = len(devices) if num_devices is None else num_devices
    if not 1 <= count <= len(devices):
        raise ValueError(f"devices must be between 1 and the {len(devices)} visible, got {count}")
    # Auto axes: shardings are constraints that XLA propagates, not part of array types.
    return jax.make_mesh((count,), (AXIS,), axis_types=(AxisType.Auto,), devices=devices[:count])


def num_envs_error(num_envs: int, num_devices: int) -> str | None:
    """Why ``num_envs`` episodes cannot be split over ``num_devices`` devices, or None."""
    if num_envs % num_devices == 0:
        return None
    step = math.lcm(2, num_devices)  # episodes also come in pairs (num_envs is even)
    below, above = (num_envs // step) * step, (num_envs // step + 1) * step
    allowed = f"{below} or {above}" if below else f"{above}"
    return (f"num_envs {num_envs} does not divide evenly over {num_devices} devices; allowed: a multiple of "
            f"{step} (e.g. {allowed}), or fewer devices (--devices)")


@dataclasses.dataclass(frozen=True)
class Layout:
    """How one train_step's arrays are laid out over ``mesh`` (None: one device)."""

    mesh: Mesh | None = None

    @property
    def num_devices(self) -> int:
        return 1 if self.mesh is None else self.mesh.size

    def _constrain(self, tree: Any, spec_of: Callable[[jax.Array], PartitionSpec]) -> Any:
        if self.num_devices == 1:  # the single-device program, untouched
            return tree
        mesh = self.mesh
        return jax.tree.map(lambda x: jax.lax.with_sharding_constraint(x, NamedSharding(mesh, spec_of(x))), tree)

    def split(self, tree: Any, axis: int = 0) -> Any:
        """``tree`` with every leaf's ``axis`` split over the devices. A leaf whose axis does
        not divide by the device count stays whole (replicated): only slower, never wrong."""
        n = self.num_devices

        def spec(x: jax.Array) -> PartitionSpec:
            if x.ndim <= axis or x.shape[axis] % n:
                return PartitionSpec()
            return PartitionSpec(*([None] * axis), AXIS)

        return self._constrain(tree, spec)

    def replicate(self, tree: Any) -> Any:
        return self._constrain(tree, lambda x: PartitionSpec())

    def state(self, ts: Any) -> Any:
        """A TrainState laid out: the buffer split along its pair axis, the rest replicated."""
        return self.replicate(ts.replace(buffer=None)).replace(buffer=self.split(ts.buffer))
