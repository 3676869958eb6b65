"""SpotsAndHoneypots: the paper's toy environment made concrete.

An agent moves in the arena [-10, 10]^2 by commanding a velocity. Its state is
s = (x, y, alpha). Inside spot i (radius rho, three spots on a circle of radius 6),
alpha is a low-noise measurement of the domain parameter xi_i scaled by closeness to
the spot's centre; inside the honeypot alpha is loud noise carrying no information;
elsewhere alpha is near zero. A domain-curious agent should visit the three spots and
ignore the honeypot.

Choices where the spec is silent: alpha at reset is drawn by the same rule as after a
step (at the start position, which lies outside every region); the task reward is 0
(there is no task); ``contact_cost`` is 0.
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from envs.base import Env, EnvState

NOT_IN_REGION = -1


@dataclasses.dataclass(frozen=True)
class SpotsAndHoneypots(Env):
    name: str = "spots"
    episode_length: int = 100
    dt: float = 0.05
    arena_half_width: float = 10.0
    action_limit: float = 25.0
    spot_radius: float = 2.0
    spot_distance: float = 6.0
    spot_angles_deg: tuple[float, float, float] = (90.0, 210.0, 330.0)
    honeypot_radius: float = 2.0
    honeypot_distance: float = 4.0
    honeypot_angle_deg: float = 30.0
    spot_noise_var: float = 1e-4
    honeypot_noise_var: float = 25.0
    background_noise_var: float = 1e-4
    xi_low: float = -8.0
    xi_high: float = 8.0

    obs_size: int = 3
    action_size: int = 2
    xi_size: int = 3

    # --- geometry -----------------------------------------------------------------
    @property
    def spot_centres(self) -> jax.Array:
        """(3, 2) centres of the spots."""
        angles = [math.radians(a) for a in self.spot_angles_deg]
        return jnp.array([[math.cos(a), math.sin(a)] for a in angles]) * self.spot_distance

    @property
    def honeypot_centre(self) -> jax.Array:
        a = math.radians(self.honeypot_angle_deg)
        return jnp.array([math.cos(a), math.sin(a)]) * self.honeypot_distance

    def region(self, position: jax.Array) -> jax.Array:
        """Index of the spot containing ``position`` (0..2), 3 for the honeypot, else -1."""
        spot_d = jnp.linalg.norm(position - self.spot_centres, axis=-1)
        honey_d = jnp.linalg.norm(position - self.honeypot_centre)
        in_spot = spot_d < self.spot_radius
        spot_index = jnp.argmax(in_spot)
        return jnp.where(
            jnp.any(in_spot), spot_index, jnp.where(honey_d < self.honeypot_radius, 3, NOT_IN_REGION)
        )

    def alpha_mean_and_var(self, position: jax.Array, xi: jax.Array) -> tuple[jax.Array, jax.Array]:
        """The Gaussian alpha is drawn from at ``position``: (mean, variance).

        In spot i: N((1 - d/rho) xi_i, spot_noise_var); in the honeypot:
        (1 - d/r) * N(0, honeypot_noise_var); elsewhere N(0, background_noise_var).
        Exposed because the exact Bayes posterior of the evaluation uses the same law.
        """
        spot_d = jnp.linalg.norm(position - self.spot_centres, axis=-1)
        honey_d = jnp.linalg.norm(position - self.honeypot_centre)
        region = self.region(position)
        spot_closeness = 1.0 - spot_d / self.spot_radius
        honey_closeness = 1.0 - honey_d / self.honeypot_radius
        safe_index = jnp.clip(region, 0, 2)
        in_spot = (region >= 0) & (region <= 2)
        mean = jnp.where(in_spot, spot_closeness[safe_index] * xi[safe_index], 0.0)
        var = jnp.where(
            region == 3,
            honey_closeness**2 * self.honeypot_noise_var,
            jnp.where(region == NOT_IN_REGION, self.background_noise_var, self.spot_noise_var),
        )
        return mean, var

    # --- protocol -------------------------------------------------------------------
    def sample_domain(self, key: jax.Array) -> jax.Array:
        return jax.random.uniform(key, (self.xi_size,), minval=self.xi_low, maxval=self.xi_high)

    def _observe(self, key: jax.Array, position: jax.Array, xi: jax.Array) -> jax.Array:
        mean, var = self.alpha_mean_and_var(position, xi)
        alpha = mean + jnp.sqrt(var) * jax.random.normal(key)
        return jnp.concatenate([position, alpha[None]])

    def reset(self, key: jax.Array, xi: jax.Array) -> EnvState:
        key, obs_key = jax.random.split(key)
        obs = self._observe(obs_key, jnp.zeros(2), xi)
        return EnvState.at_reset(obs, xi, physics=key)

    def next_position(self, position: jax.Array, action: jax.Array) -> jax.Array:
        """Where a step from ``position`` with ``action`` ends: deterministic, clipped by the
        action limit and the arena's wall (exposed for the Bayes-optimal next-state predictor)."""
        action = jnp.clip(action, -self.action_limit, self.action_limit)
        return jnp.clip(position + self.dt * action, -self.arena_half_width, self.arena_half_width)

    def step(self, state: EnvState, action: jax.Array) -> EnvState:
        action = jnp.clip(action, -self.action_limit, self.action_limit)
        position = self.next_position(state.obs[:2], action)
        key, obs_key = jax.random.split(state.physics)
        obs = self._observe(obs_key, position, state.xi)
        t = state.t + 1
        return state.replace(
            obs=obs,
            reward=jnp.zeros(()),
            done=t >= self.episode_length,
            t=t,
            info={"control_cost": jnp.sum(action**2), "contact_cost": jnp.zeros(())},
            physics=key,
        )
