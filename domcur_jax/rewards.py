"""Intrinsic rewards (paper Eqs. 4-5).

eps_pre / eps_post are the model's squared prediction errors of the same transition
before and after the belief update that observed it (``BKF.prediction_error``).
The costs are penalties >= 0 and enter with a minus sign. ``RewardWeights`` holds the
coefficients (a pytree, so that they can differ between vmapped runs). ``METHODS`` names
what each training method is (``Method``): its reward signal and whether it learns a policy.
"""
from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class RewardTerms:
    """A method's per-step reward split into its signal and its two cost terms (T, B)."""

    signal: jax.Array  # lam * r_cur (domain curiosity), lam * eps_pre (curiosity), task reward
    control: jax.Array  # -c * control_cost
    contact: jax.Array  # -c_f * contact_cost

    @property
    def total(self) -> jax.Array:
        return (self.control + self.contact) + self.signal

    def cost_shares(self, weights: jax.Array) -> dict[str, jax.Array]:
        """The control and contact terms' shares of sum |term| over the weighted steps."""
        magnitude = lambda x: jnp.sum(jnp.abs(x) * weights)  # noqa: E731
        control, contact = magnitude(self.control), magnitude(self.contact)
        whole = jnp.maximum(control + contact + magnitude(self.signal), 1e-30)
        return {"control_cost_share": control / whole, "contact_cost_share": contact / whole}


@struct.dataclass
class RewardWeights:
    """lambda, c and c_f of Eq. 5, and the lower bound of a step's r_cur (None: none, the paper's)."""

    lam: float | jax.Array
    control: float | jax.Array
    contact: float | jax.Array
    r_cur_min: float | jax.Array | None = None


def domain_curiosity_signal(eps_pre: jax.Array, eps_post: jax.Array, task_reward: jax.Array, w: RewardWeights):
    r_cur = eps_pre - eps_post
    return w.lam * (r_cur if w.r_cur_min is None else jnp.maximum(r_cur, w.r_cur_min))


def curiosity_signal(eps_pre: jax.Array, eps_post: jax.Array, task_reward: jax.Array, w: RewardWeights):
    return w.lam * eps_pre


def task_signal(eps_pre: jax.Array, eps_post: jax.Array, task_reward: jax.Array, w: RewardWeights):
    return task_reward


@dataclasses.dataclass(frozen=True)
class Method:
    """What a training method is: its reward signal, and whether a policy acts and learns."""

    name: str
    signal: Callable[[jax.Array, jax.Array, jax.Array, RewardWeights], jax.Array]
    learns_policy: bool = True  # False: the non-learned random collector (the model still trains)

    def reward_terms(self, eps_pre, eps_post, task_reward, control_cost, contact_cost,
                     weights: RewardWeights) -> RewardTerms:
        return RewardTerms(
            signal=self.signal(eps_pre, eps_post, task_reward, weights),
            control=-weights.control * control_cost,
            contact=-weights.contact * contact_cost,
        )


METHODS: dict[str, Method] = {
    "domain_curiosity": Method("domain_curiosity", domain_curiosity_signal),
    "curiosity": Method("curiosity", curiosity_signal),
    "random": Method("random", domain_curiosity_signal, learns_policy=False),
    "task": Method("task", task_signal),  # PPO on the env's own reward (e.g. FetchSlide's task policy)
}


def method(name: str) -> Method:
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; allowed: {', '.join(METHODS)}")
    return METHODS[name]
