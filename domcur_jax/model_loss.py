"""Paper Eq. 6, the BKF's training loss: beliefs built from *context* transitions, scored
on *target* transitions that share no transition (and no noise draw) with them.

``pair_loss`` takes the two from two episodes of the same xi, ``gapped_loss`` from one
episode interleaved with gaps, ``causal_loss`` scores each target with the beliefs from
its own past; ``batch_loss`` applies the one ``ModelConfig.context`` names to a batch of
episode pairs. An L2 term beta * ||mu_t||^2 regularises the belief.
docs/architecture.md#eq-6-and-the-contexttarget-split says why each split is leak-free.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from domcur_jax.bkf import BKF, Belief, ModelConfig, ModelParams


def _score(
    model: BKF, params: ModelParams, beliefs: Belief, s: jax.Array, a: jax.Array, s_next: jax.Array,
    belief_l2: float, key: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """Eq. 6 terms over every pair of ``beliefs`` (K, latent) and targets (N, ...)."""
    error = model.head.mean_pair_error(
        params.nets["predict"], model._inputs(params.stats, s, a), model._target(params, s, a, s_next),
        beliefs.mean, jnp.log(beliefs.var), key, s.shape[0],
    )
    return error, _belief_penalty(beliefs.mean, belief_l2)


def _subsample(key: jax.Array, n: int, k: int) -> jax.Array:
    """``k`` distinct indices of ``range(n)`` drawn at random; all of them, in order and with no
    draw, when ``k >= n`` (every sum over them is then the same)."""
    return jnp.arange(n) if k >= n else jax.random.permutation(key, n)[:k]


def _belief_penalty(means: jax.Array, belief_l2: float) -> jax.Array:
    """The L2 term beta * mean_k ||mu_k||^2 on the scored beliefs."""
    return belief_l2 * jnp.mean(jnp.sum(means**2, axis=-1))


def pair_loss(
    model: BKF,
    params: ModelParams,
    context_obs: jax.Array,
    context_actions: jax.Array,
    target_obs: jax.Array,
    target_actions: jax.Array,
    key: jax.Array,
    num_beliefs: int,
    num_targets: int,
    belief_l2: float,
) -> tuple[jax.Array, jax.Array]:
    """Eq. 6 with the context and the targets taken from two episodes of the same xi.

    Beliefs phi_0..phi_T are built from the whole context episode and scored on the
    target episode's transitions, so context and targets share no transition and no
    noise draw.
    """
    steps = context_actions.shape[0]
    num_beliefs = min(num_beliefs, steps + 1)
    num_targets = min(num_targets, target_actions.shape[0])
    k_belief, k_target = jax.random.split(key)
    beliefs = model.filter_sequence(params, context_obs[:-1], context_actions, context_obs[1:])
    chosen_beliefs = _subsample(k_belief, steps + 1, num_beliefs)
    chosen = _subsample(k_target, target_actions.shape[0], num_targets)
    ts, ta, tn = target_obs[:-1][chosen], target_actions[chosen], target_obs[1:][chosen]
    return _score(model, params, _take(beliefs, chosen_beliefs), ts, ta, tn, belief_l2, jax.random.fold_in(key, 2))


def gapped_loss(
    model: BKF, params: ModelParams, obs: jax.Array, actions: jax.Array, key: jax.Array, belief_l2: float
) -> tuple[jax.Array, jax.Array]:
    """Eq. 6 within one episode, context and targets interleaved with gaps.

    Transitions are taken in blocks of 4 from a random offset: [context, gap, target,
    gap]. No target is adjacent to a context transition, so no target starts at a
    context transition's s' (or ends at its s) - the leak that made plain
    interleaving learn to carry the last noise draw. Every (belief, target) pair of
    the episode is scored.
    """
    steps = actions.shape[0]
    blocks = steps // 4
    offset = jax.random.randint(key, (), 0, 4)
    context = (4 * jnp.arange(blocks) + offset) % steps
    target = (context + 2) % steps
    s, s_next = obs[:-1], obs[1:]
    beliefs = model.filter_sequence(params, s[context], actions[context], s_next[context])
    return _score(model, params, beliefs, s[target], actions[target], s_next[target], belief_l2,
                  jax.random.fold_in(key, 1))


def causal_loss(
    model: BKF, params: ModelParams, obs: jax.Array, actions: jax.Array, key: jax.Array,
    num_beliefs: int, num_targets: int, belief_l2: float, window: int | None = None,
) -> tuple[jax.Array, jax.Array]:
    """Eq. 6 within one episode, every target scored only with beliefs from its past.

    Target n = (s_n, a_n, s_{n+1}) is scored with the beliefs phi_t, t <= n, built from
    transitions 0..t-1. Those transitions end at s_t, t <= n, which the prediction
    sees as its input anyway, so no belief has seen the target's outcome s_{n+1} (the
    noise draw the reward must not be able to explain). This is the densest
    leak-free split: every transition is context for the later ones and a target for
    the earlier ones, so information that shows up a few times in an episode (a
    spot revisited by a random walk) is learned without needing both episodes of a
    pair to show it. ``num_beliefs`` beliefs are sampled; a target is scored with
    those of them from its past.

    ``window`` W scores target n only with the W most recent beliefs, n - W < t <= n
    (W = 1: phi_n alone, the one-step-ahead filtering loss; None: all past ones). With
    a window every such belief is scored (``num_beliefs`` is not used) and the L2
    term covers all beliefs of the episode.

    A short window scores each belief on the targets just after it, where it has the
    most to say, so information seen only a few times per episode is learned faster.
    """
    steps = actions.shape[0]
    num_beliefs = min(num_beliefs, steps + 1)
    num_targets = min(num_targets, steps)
    k_belief, k_target = jax.random.split(key)
    beliefs = model.filter_sequence(params, obs[:-1], actions, obs[1:])
    n = _subsample(k_target, steps, num_targets)
    x = model._inputs(params.stats, obs[:-1][n], actions[n])
    target = model._target(params, obs[:-1][n], actions[n], obs[1:][n])
    predict_params = params.nets["predict"]
    if window is not None:
        # phi_{n-W+1..n} of each target (those with t >= 0): (N, W, latent), each scored.
        t = n[:, None] - jnp.arange(window)
        exists = t >= 0
        past = _take(beliefs, jnp.maximum(t, 0))
        errors = model.head.window_errors(predict_params, x, target, past.mean, jnp.log(past.var))
        pred = jnp.sum(errors * exists) / jnp.maximum(jnp.sum(exists), 1)
        return pred, _belief_penalty(beliefs.mean, belief_l2)
    t = jnp.sort(_subsample(k_belief, steps + 1, num_beliefs))
    sampled = _take(beliefs, t)
    # With t sorted, target n's past beliefs (t <= n) are a prefix of the sample.
    count = jnp.searchsorted(t, n, side="right")  # (N,) beliefs with t <= n
    pred = model.head.mean_past_error(
        predict_params, x, target, sampled.mean, jnp.log(sampled.var), count, jax.random.fold_in(key, 2)
    )
    return pred, _belief_penalty(sampled.mean, belief_l2)


def _take(beliefs: Belief, index: jax.Array) -> Belief:
    """The beliefs at ``index`` (any shape) along the sequence axis."""
    return jax.tree.map(lambda x: x[index], beliefs)


def batch_loss(
    model: BKF, config: ModelConfig, params: ModelParams, obs: jax.Array, actions: jax.Array,
    weights: jax.Array, key: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """Eq. 6 over a batch of same-xi episode pairs: (total, prediction term), both
    weighted means over the pairs.

    ``obs (P, 2, T+1, obs)``, ``actions (P, 2, T, act)``, ``weights (P,)`` (0 drops a
    pair). ``config.context`` says where context and targets come from; in a pair, which
    episode is the context is random.
    """
    k_order, k_loss = jax.random.split(key)
    swap = jax.random.bernoulli(k_order, shape=(obs.shape[0],))
    keys = jax.random.split(k_loss, obs.shape[0])

    def member(x: jax.Array, index: int) -> jax.Array:  # episode `index` of each pair, after the swap
        flip = swap.reshape((-1,) + (1,) * (x.ndim - 2))
        return jnp.where(flip, x[:, 1 - index], x[:, index])

    def within_episodes(episode_loss) -> tuple[jax.Array, jax.Array]:
        """Mean over both episodes of each pair of a one-episode loss: (P,), (P,)."""
        e_pred, e_l2 = jax.vmap(jax.vmap(episode_loss, in_axes=(0, 0, None)))(obs, actions, keys)
        return jnp.mean(e_pred, axis=1), jnp.mean(e_l2, axis=1)

    c = config
    pred = l2 = 0.0
    if c.context in ("pair", "both"):
        p_pred, p_l2 = jax.vmap(
            lambda co, ca, to, ta, k: pair_loss(
                model, params, co, ca, to, ta, k, c.num_beliefs, c.num_targets, c.belief_l2
            )
        )(member(obs, 0), member(actions, 0), member(obs, 1), member(actions, 1), keys)
        pred, l2 = pred + p_pred, l2 + p_l2
    if c.context in ("gapped", "both"):
        g_pred, g_l2 = within_episodes(lambda o, a, k: gapped_loss(model, params, o, a, k, c.belief_l2))
        pred, l2 = pred + g_pred, l2 + g_l2
    if c.context == "causal":
        c_pred, c_l2 = within_episodes(lambda o, a, k: causal_loss(
            model, params, o, a, k, c.num_beliefs, c.num_targets, c.belief_l2, c.causal_window))
        pred, l2 = pred + c_pred, l2 + c_l2
    total = jnp.sum(weights * (pred + l2)) / jnp.maximum(jnp.sum(weights), 1.0)
    return total, jnp.sum(weights * pred) / jnp.maximum(jnp.sum(weights), 1.0)
