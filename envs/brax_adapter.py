"""Any domcur-jax environment as a ``brax.envs.base.Env``.

``BraxEnv(envs.make("findbox"))`` can be wrapped by brax's training wrappers
(``brax.envs.wrappers.training.wrap``: episode, vmap and auto-reset) and trained by
brax's own PPO (``brax.training.agents.ppo.train``; call ``install_jax_compat()`` first).
xi is sampled in ``reset`` from the environment's own ``sample_domain`` and kept in
``state.info["xi"]``; the domcur ``EnvState`` is the brax ``pipeline_state``. Costs are
reported in ``state.metrics``.

Note on brax's ``AutoResetWrapper``: it resets a finished episode to the *first* state
that ``reset`` produced for that slot, so after an automatic reset an episode repeats
its xi; call ``reset`` again (a fresh rng) for new domains.

Checked with brax 0.14.2 on JAX 0.10.2: the wrappers, ``ppo.train`` with evaluations
(tests/test_brax_adapter.py) and benchmarks/peers.py.
"""
from __future__ import annotations

from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs import base as brax_base

from envs.base import Env


class BraxEnv(brax_base.Env):
    def __init__(self, env: Env):
        self._env = env

    @property
    def domcur_env(self) -> Env:
        return self._env

    @staticmethod
    def _metrics(env_state) -> dict[str, jax.Array]:
        return {k: v.astype(jnp.float32) for k, v in env_state.info.items()}

    def reset(self, rng: jax.Array) -> brax_base.State:
        k_xi, k_reset = jax.random.split(rng)
        xi = self._env.sample_domain(k_xi)
        env_state = self._env.reset(k_reset, xi)
        return brax_base.State(
            pipeline_state=env_state,
            obs=env_state.obs,
            reward=env_state.reward.astype(jnp.float32),
            done=env_state.done.astype(jnp.float32),
            metrics=self._metrics(env_state),
            info={"xi": xi},
        )

    def step(self, state: brax_base.State, action: jax.Array) -> brax_base.State:
        new = self._env.step(state.pipeline_state, action)
        # Update the env's metrics inside the incoming dict: wrappers add their own keys
        # (EvalWrapper: "reward"), and a trainer's scan carry must keep its structure.
        # info is the wrappers' bookkeeping (steps, truncation, first_obs, ...): kept as is.
        return state.replace(
            pipeline_state=new,
            obs=new.obs,
            reward=new.reward.astype(jnp.float32),
            done=new.done.astype(jnp.float32),
            metrics={**state.metrics, **self._metrics(new)},
        )

    @property
    def observation_size(self) -> int:
        return self._env.obs_size

    @property
    def action_size(self) -> int:
        return self._env.action_size

    @property
    def backend(self) -> str:
        return "mjx" if self._env.name in ("findbox", "fetchslide") else "jax"


# The axis name of every brax trainer's pmap (``_PMAP_AXIS_NAME`` in brax.training.agents).
# pmap's outputs live on a mesh of that name; inputs on another mesh compile the pmapped
# training epoch a second time (its first call gets the replicated state, later ones its output).
BRAX_PMAP_AXIS = "i"


def _device_put_replicated(x: Any, devices: Sequence[jax.Device]) -> Any:
    """``x`` (a pytree) stacked along a new leading axis, one full copy on each device."""
    devices = list(devices)
    if not devices:
        raise ValueError("device_put_replicated needs a non-empty sequence of devices")
    sharding = jax.sharding.NamedSharding(
        jax.sharding.Mesh(np.array(devices), (BRAX_PMAP_AXIS,)), jax.sharding.PartitionSpec(BRAX_PMAP_AXIS)
    )

    def put(leaf):
        leaf = jnp.asarray(leaf)
        return jax.device_put(jnp.broadcast_to(leaf[None], (len(devices),) + leaf.shape), sharding)

    return jax.tree.map(put, x)


def install_jax_compat() -> bool:
    """Give JAX back ``jax.device_put_replicated`` if it lacks it; True if installed now.

    brax 0.14.2's trainers (``ppo.train``) call it; JAX removed it in 0.10. The stand-in is
    JAX's documented drop-in replacement (``jax.device_put`` of the stacked copies with a
    sharding over the devices, its mesh axis named as brax's pmap axis). The one place this
    project patches a library.
    """
    try:
        jax.device_put_replicated  # noqa: B018  (raises AttributeError once removed)
        return False
    except AttributeError:
        jax.device_put_replicated = _device_put_replicated
        return True
