"""Device-resident ring buffer of whole episodes for training the dynamics model.

Episodes are stored in pairs that share one xi (the model's context and target
episodes, ``domcur_jax.bkf``): slot k holds episodes (k, 0) and (k, 1).
The paper keeps 25 000 episodes (``TrainConfig.buffer_episodes``). ``fit_capacity``
shrinks that to what fits a fraction of the device's memory and says so. Episodes
that are not usable (non-finite physics) are written with ``valid=False`` and never
sampled, so one fixed-size write per iteration keeps the step jittable.
"""
from __future__ import annotations

import os

import jax
import jax.numpy as jnp
from flax import struct

MEMORY_FRACTION = 0.25  # at most this share of device memory goes to the buffer


@struct.dataclass
class EpisodeBuffer:
    obs: jax.Array  # (pairs, 2, T+1, obs_size)
    actions: jax.Array  # (pairs, 2, T, action_size)
    valid: jax.Array  # (pairs,) bool: slot holds a usable pair
    cursor: jax.Array  # () int32: next slot to write

    @classmethod
    def create(cls, pairs: int, episode_length: int, obs_size: int, action_size: int) -> "EpisodeBuffer":
        return cls(
            obs=jnp.zeros((pairs, 2, episode_length + 1, obs_size)),
            actions=jnp.zeros((pairs, 2, episode_length, action_size)),
            valid=jnp.zeros((pairs,), bool),
            cursor=jnp.zeros((), jnp.int32),
        )

    @property
    def capacity(self) -> int:
        """Capacity in pairs of episodes."""
        return self.valid.shape[-1]

    def push(self, obs: jax.Array, actions: jax.Array, valid: jax.Array) -> "EpisodeBuffer":
        """Write B <= capacity pairs (obs (B, 2, T+1, o), actions (B, 2, T, a)) over the oldest."""
        batch = valid.shape[0]
        slots = (self.cursor + jnp.arange(batch)) % self.capacity
        return self.replace(
            obs=self.obs.at[slots].set(obs),
            actions=self.actions.at[slots].set(actions),
            valid=self.valid.at[slots].set(valid),
            cursor=(self.cursor + batch) % self.capacity,
        )

    def num_valid(self) -> jax.Array:
        return jnp.sum(self.valid)

    def sample(self, key: jax.Array, batch: int) -> tuple[jax.Array, jax.Array, jax.Array]:
        """(obs, actions, weights) of ``batch`` pairs drawn uniformly from valid slots.

        With no valid slot yet the weights are all 0, so a loss weighted by them is 0.
        """
        has_any = self.num_valid() > 0
        p = jnp.where(has_any, self.valid, True).astype(jnp.float32)
        idx = jax.random.choice(key, self.capacity, (batch,), p=p / jnp.sum(p))
        weights = (self.valid[idx] & has_any).astype(jnp.float32)
        return self.obs[idx], self.actions[idx], weights


def episode_bytes(episode_length: int, obs_size: int, action_size: int) -> int:
    return 4 * ((episode_length + 1) * obs_size + episode_length * action_size) + 1


def device_memory_bytes(device: jax.Device | None = None) -> int | None:
    """Total memory of ``device`` (accelerator memory, or RAM for the CPU), if known."""
    device = device or jax.devices()[0]
    if device.platform != "cpu":
        try:
            stats = device.memory_stats() or {}
            if "bytes_limit" in stats:
                return int(stats["bytes_limit"])
        except Exception:  # some backends do not report memory
            return None
        return None
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def fit_capacity(
    requested: int, per_episode_bytes: int, memory_bytes: int | None
) -> tuple[int, str | None]:
    """(capacity, message): ``requested`` episodes, or fewer with a message saying why."""
    if memory_bytes is None:
        return requested, None
    fitting = int(MEMORY_FRACTION * memory_bytes // per_episode_bytes)
    if fitting >= requested:
        return requested, None
    return fitting, (
        f"model buffer sized down from {requested} to {fitting} episodes: {requested} episodes "
        f"need {requested * per_episode_bytes / 2**30:.2f} GiB, more than "
        f"{MEMORY_FRACTION:.0%} of the device's {memory_bytes / 2**30:.1f} GiB"
    )
