"""The protocol every domcur-jax environment follows (docs/architecture.md, "The environment protocol").

An environment is a frozen dataclass whose fields are its configuration (so
``envs.make(name, **overrides)`` can replace them) and whose four methods are pure
functions of JAX arrays: ``sample_domain``, ``reset``, ``step`` and the static sizes.
Batching is the caller's job (``jax.vmap`` / ``jax.lax.map``); nothing here is batched.

Environments know nothing about learning: the training code reaches them only through
``EnvState`` and the methods below.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class EnvState:
    """One environment's state after a reset or a step.

    obs:     (obs_size,) the state s that policy and model see.
    xi:      (xi_size,) the domain parameters of this episode.
    reward:  () task reward of the last step (0 after reset).
    done:    () bool, True once ``t == episode_length``.
    t:       () int32 steps taken since the reset.
    info:    dict with at least ``control_cost`` and ``contact_cost`` (both >= 0).
    physics: environment-specific internals (positions, an RNG key, ``mjx.Data``, ...).
    """

    obs: jax.Array
    xi: jax.Array
    reward: jax.Array
    done: jax.Array
    t: jax.Array
    info: dict[str, jax.Array]
    physics: Any

    @classmethod
    def at_reset(
        cls, obs: jax.Array, xi: jax.Array, physics: Any, reward: jax.Array | float = 0.0,
        extra_info: tuple[str, ...] = (),
    ) -> "EnvState":
        """The state right after a reset: t = 0, not done, zero costs.

        ``extra_info`` names further per-step scalars the environment's ``step`` reports in
        ``info`` (zero at reset), so the reset and stepped states have one pytree structure.
        """
        zero = jnp.zeros(())
        return cls(
            obs=obs,
            xi=xi,
            reward=jnp.asarray(reward, jnp.float32),
            done=jnp.zeros((), bool),
            t=jnp.zeros((), jnp.int32),
            info={"control_cost": zero, "contact_cost": zero, **{k: zero for k in extra_info}},
            physics=physics,
        )


class Env:
    """Base class documenting the protocol; subclasses are frozen dataclasses.

    Class attributes / dataclass fields every environment provides:
      name, obs_size, action_size, xi_size, episode_length, dt,
      action_limit: actions are clipped to [-action_limit, action_limit] per component.
    """

    name: str = "env"
    uses_mjx: bool = False  # MuJoCo-MJX physics (domcur_jax.xla_cpu says why that matters on a CPU)
    obs_size: int
    action_size: int
    xi_size: int
    episode_length: int
    dt: float
    action_limit: float

    def sample_domain(self, key: jax.Array) -> jax.Array:  # (xi_size,)
        raise NotImplementedError

    def reset(self, key: jax.Array, xi: jax.Array) -> EnvState:
        raise NotImplementedError

    def step(self, state: EnvState, action: jax.Array) -> EnvState:
        raise NotImplementedError

    def nominal_next_obs(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        """The next observation the env's own controller aims for from ``obs`` under ``action``
        (one environment, unbatched; pure). A model with ``ModelConfig.target="residual"``
        predicts only what this does not explain, s' - nominal_next_obs(s, a). The default,
        ``obs`` itself, makes that residual the plain state change s' - s."""
        del action
        return obs

    @classmethod
    def from_overrides(cls, **overrides: Any) -> "Env":
        """The environment with default configuration and ``overrides`` (what ``envs.make`` builds).

        Environments that cannot be built without some option (the scene env needs its
        scene) override this."""
        env = cls()
        return env.replace(**overrides) if overrides else env

    def replace(self, **overrides: Any) -> "Env":
        """A copy with some configuration fields replaced; unknown fields are an error."""
        known = {f.name for f in dataclasses.fields(self)}  # type: ignore[arg-type]
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ValueError(
                f"{type(self).__name__} has no option(s) {unknown}; allowed: {sorted(known)}"
            )
        return dataclasses.replace(self, **overrides)  # type: ignore[type-var]
