"""Intrinsic rewards (DESIGN.md §6; paper Eqs. 4-5).

eps_pre / eps_post are the model's squared prediction errors of the same transition
before and after the belief update that observed it (``BKF.prediction_error``).
The costs are penalties >= 0 and enter with a minus sign.
"""
from __future__ import annotations

import jax


def cost_penalty(
    control_cost: jax.Array,
    contact_cost: jax.Array | float = 0.0,
    control_coef: float = 1.0,
    contact_coef: float = 1.0,
) -> jax.Array:
    """r_control = -c * control_cost - c_f * contact_cost (the paper's regulariser)."""
    return -control_coef * control_cost - contact_coef * contact_cost


def domain_curiosity(
    eps_pre: jax.Array,
    eps_post: jax.Array,
    control_cost: jax.Array,
    lam: float,
    contact_cost: jax.Array | float = 0.0,
    control_coef: float = 1.0,
    contact_coef: float = 1.0,
) -> jax.Array:
    """r = r_control + lam * (eps_pre - eps_post): reward for what the update explained."""
    return cost_penalty(control_cost, contact_cost, control_coef, contact_coef) + lam * (eps_pre - eps_post)


def curiosity(
    eps_pre: jax.Array,
    control_cost: jax.Array,
    lam: float,
    contact_cost: jax.Array | float = 0.0,
    control_coef: float = 1.0,
    contact_coef: float = 1.0,
) -> jax.Array:
    """The 'standard curious' baseline: r = r_control + lam * eps_pre."""
    return cost_penalty(control_cost, contact_cost, control_coef, contact_coef) + lam * eps_pre
