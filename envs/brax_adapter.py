"""Any domcur-jax environment as a ``brax.envs.base.Env``.

``BraxEnv(envs.make("findbox"))`` can be wrapped by brax's training wrappers
(``brax.envs.wrappers.training.wrap``: episode, vmap and auto-reset) and stepped by
brax-style training loops. xi is sampled in ``reset`` from the environment's own
``sample_domain`` and kept in ``state.info["xi"]``; the domcur ``EnvState`` is the
brax ``pipeline_state``. Costs are reported in ``state.metrics``.

Note on brax's ``AutoResetWrapper``: it resets a finished episode to the *first* state
that ``reset`` produced for that slot, so after an automatic reset an episode repeats
its xi; call ``reset`` again (a fresh rng) for new domains.

Checked on the JAX the project installs (brax 0.14.2 with JAX 0.10.2): ``brax.envs``
and its wrappers import and run; brax's own PPO trainer is not used (DESIGN.md §11).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs import base as brax_base

from envs.base import Env


class BraxEnv(brax_base.Env):
    def __init__(self, env: Env):
        self._env = env

    @property
    def domcur_env(self) -> Env:
        return self._env

    def _state(self, env_state, xi, info=None) -> brax_base.State:
        return brax_base.State(
            pipeline_state=env_state,
            obs=env_state.obs,
            reward=env_state.reward.astype(jnp.float32),
            done=env_state.done.astype(jnp.float32),
            metrics={k: v.astype(jnp.float32) for k, v in env_state.info.items()},
            info={"xi": xi} if info is None else info,
        )

    def reset(self, rng: jax.Array) -> brax_base.State:
        k_xi, k_reset = jax.random.split(rng)
        xi = self._env.sample_domain(k_xi)
        return self._state(self._env.reset(k_reset, xi), xi)

    def step(self, state: brax_base.State, action: jax.Array) -> brax_base.State:
        new = self._env.step(state.pipeline_state, action)
        # Keep the wrappers' bookkeeping in info (steps, truncation, first_obs, ...).
        return self._state(new, new.xi, info=state.info)

    @property
    def observation_size(self) -> int:
        return self._env.obs_size

    @property
    def action_size(self) -> int:
        return self._env.action_size

    @property
    def backend(self) -> str:
        return "mjx" if self._env.name in ("findbox", "fetchslide") else "jax"
