"""Backprop-Kalman-filter (BKF) adaptable dynamics model (DESIGN.md §5; paper §III-C).

Three parts:
1. measurement network g(s, a, s') -> (m_t, r_t): a measurement of a static latent
   dynamics variable z and its (diagonal) noise variance r_t = softplus(.) + min_noise.
   A large r_t tells the filter "this transition is noise", which is how the model can
   ignore the honeypot while learning from the spots;
2. the belief update U: a Kalman filter on z with diagonal belief phi = (mu, P),
   K = P / (P + r), mu <- mu + K (m - mu), P <- (1 - K) P + q;
3. prediction network f(s, a, phi) -> normalised Delta s (see "Prediction" below).

All inputs and targets are normalised with running statistics held in
``ModelParams.stats`` (not trained by gradient). Prediction errors ``eps`` are squared
errors summed over state dimensions in that normalised target space; the reward uses
the same ``prediction_error``.

Prediction: f(s, a, phi) = b(s, a) + C(s, a) mu, one MLP giving b and C. The
prediction is affine in the belief mean with state-dependent coefficients (as in
Bayesian last-layer models); this lets the training loss score every (belief, target)
pair with one small matrix product instead of one network evaluation each.

Training (paper Eq. 6): the context and the targets come from two *different* episodes
of the same xi (DESIGN.md §5 allows this or interleaved halves). Beliefs phi_0..phi_T are
built from the whole context episode and scored on the other episode's transitions, so
no transition (and no noise draw) is ever scored with a belief built from it. Interleaved
halves of one episode were tried first and rejected: the target after a context step
starts from that step's s', so in the honeypot the belief learned to carry the last noise
draw, and post-update predictions of noise got *worse* (r_cur < 0) instead of unchanged.
An L2 term beta * ||mu_t||^2 regularises the belief.
"""
from __future__ import annotations

import dataclasses
from typing import Sequence

import jax
import jax.numpy as jnp
from flax import struct

from domcur_jax.networks import MLP
from domcur_jax.normalizer import RunningStats


@struct.dataclass
class Belief:
    """Diagonal Gaussian belief over the latent dynamics variable."""

    mean: jax.Array  # (latent_size,)
    var: jax.Array  # (latent_size,)


@struct.dataclass
class ModelStats:
    """Running normalisation statistics of states, actions and state changes."""

    state: RunningStats
    action: RunningStats
    delta: RunningStats


@struct.dataclass
class ModelParams:
    nets: dict  # trained by gradient: measure, predict, prior_mean, prior_log_var
    stats: ModelStats  # running statistics, updated from data, never by gradient


@dataclasses.dataclass(frozen=True)
class BKF:
    obs_size: int
    action_size: int
    latent_size: int = 8
    hidden: Sequence[int] = (128, 128)
    min_noise: float = 1e-3  # floor of the measurement variance r_t
    init_noise: float = 1.0  # r_t of the untrained network
    process_noise: float = 0.0  # q added to P after each update (0: static latent)
    learn_prior: bool = True  # learn (mu_0, P_0); otherwise fixed at (0, 1)

    @property
    def _measure_net(self) -> MLP:
        return MLP(tuple(self.hidden), 2 * self.latent_size)

    @property
    def _predict_net(self) -> MLP:
        # Outputs b(s, a) (obs_size) and C(s, a) (obs_size x latent_size).
        return MLP(tuple(self.hidden), self.obs_size * (1 + self.latent_size), output_scale=0.1)

    # --- parameters -----------------------------------------------------------------
    def init_params(self, key: jax.Array) -> ModelParams:
        k_measure, k_predict = jax.random.split(key)
        s = jnp.zeros(self.obs_size)
        a = jnp.zeros(self.action_size)
        nets = {
            "measure": self._measure_net.init(k_measure, jnp.concatenate([s, a, s])),
            "predict": self._predict_net.init(k_predict, jnp.concatenate([s, a])),
            "prior_mean": jnp.zeros(self.latent_size),
            "prior_log_var": jnp.zeros(self.latent_size),
        }
        stats = ModelStats(
            state=RunningStats.create(self.obs_size),
            action=RunningStats.create(self.action_size),
            delta=RunningStats.create(self.obs_size),
        )
        return ModelParams(nets=nets, stats=stats)

    def update_stats(
        self, params: ModelParams, obs: jax.Array, actions: jax.Array, weights: jax.Array | None = None
    ) -> ModelParams:
        """Merge episodes ``obs (..., T+1, obs_size)``, ``actions (..., T, act)`` into the stats.

        ``weights`` has the episodes' leading shape (1 keeps an episode, 0 drops it).
        """
        s, s_next = obs[..., :-1, :], obs[..., 1:, :]
        w = None if weights is None else jnp.broadcast_to(weights[..., None], actions.shape[:-1])
        stats = ModelStats(
            state=params.stats.state.merge(s, w),
            action=params.stats.action.merge(actions, w),
            delta=params.stats.delta.merge(s_next - s, w),
        )
        return params.replace(stats=stats)

    # --- the three parts --------------------------------------------------------------
    def prior(self, params: ModelParams) -> Belief:
        if self.learn_prior:
            mean = params.nets["prior_mean"]
            var = jnp.exp(params.nets["prior_log_var"])
        else:
            mean = jnp.zeros(self.latent_size)
            var = jnp.ones(self.latent_size)
        return Belief(mean=mean, var=var)

    def _inputs(self, stats: ModelStats, s: jax.Array, a: jax.Array) -> jax.Array:
        return jnp.concatenate([stats.state.normalize(s), stats.action.normalize(a)], axis=-1)

    def measure(
        self, params: ModelParams, s: jax.Array, a: jax.Array, s_next: jax.Array
    ) -> tuple[jax.Array, jax.Array]:
        """(m_t, r_t): measurement of the latent and its noise variance (both (latent,))."""
        x = jnp.concatenate(
            [self._inputs(params.stats, s, a), params.stats.delta.normalize(s_next - s)], axis=-1
        )
        out = self._measure_net.apply(params.nets["measure"], x)
        m, r_raw = jnp.split(out, 2, axis=-1)
        # Shift so that an untrained network (r_raw ~ 0) measures with r = init_noise.
        shift = self.init_noise + jnp.log(-jnp.expm1(-self.init_noise))  # softplus^-1
        return m, jax.nn.softplus(r_raw + shift) + self.min_noise

    def kalman_update(self, belief: Belief, m: jax.Array, r: jax.Array) -> Belief:
        gain = belief.var / (belief.var + r)
        return Belief(
            mean=belief.mean + gain * (m - belief.mean),
            var=(1.0 - gain) * belief.var + self.process_noise,
        )

    def update(
        self, params: ModelParams, belief: Belief, s: jax.Array, a: jax.Array, s_next: jax.Array
    ) -> Belief:
        """U(phi_t, s, a, s'): the belief after observing one transition."""
        m, r = self.measure(params, s, a, s_next)
        return self.kalman_update(belief, m, r)

    def prediction_head(self, params: ModelParams, s: jax.Array, a: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(b, C) with f_phi(s, a) = b + C mu in normalised Delta-s units: (obs,), (obs, latent)."""
        out = self._predict_net.apply(params.nets["predict"], self._inputs(params.stats, s, a))
        b, c = jnp.split(out, [self.obs_size], axis=-1)
        return b, c.reshape(c.shape[:-1] + (self.obs_size, self.latent_size))

    def predict_normalized_delta(
        self, params: ModelParams, belief: Belief, s: jax.Array, a: jax.Array
    ) -> jax.Array:
        b, c = self.prediction_head(params, s, a)
        return b + jnp.einsum("...ol,...l->...o", c, belief.mean)

    def predict(self, params: ModelParams, belief: Belief, s: jax.Array, a: jax.Array) -> jax.Array:
        """f_phi(s, a): predicted next state in the environment's units."""
        return s + params.stats.delta.denormalize(self.predict_normalized_delta(params, belief, s, a))

    def prediction_error(
        self, params: ModelParams, belief: Belief, s: jax.Array, a: jax.Array, s_next: jax.Array
    ) -> jax.Array:
        """eps = ||normalised(s' - s) - f_phi(s, a)||^2, the quantity the reward compares."""
        target = params.stats.delta.normalize(s_next - s)
        return jnp.sum((target - self.predict_normalized_delta(params, belief, s, a)) ** 2, axis=-1)

    def observe(
        self, params: ModelParams, belief: Belief, s: jax.Array, a: jax.Array, s_next: jax.Array
    ) -> tuple[jax.Array, jax.Array, Belief]:
        """(eps_pre, eps_post, phi_{t+1}) for one transition: Algorithm 1, lines 9-12.

        The prediction head depends on (s, a) only, so it is evaluated once for both the
        pre- and the post-update prediction.
        """
        target = params.stats.delta.normalize(s_next - s)
        b, c = self.prediction_head(params, s, a)
        new_belief = self.update(params, belief, s, a, s_next)

        def error(mean: jax.Array) -> jax.Array:
            return jnp.sum((target - b - jnp.einsum("...ol,...l->...o", c, mean)) ** 2, axis=-1)

        return error(belief.mean), error(new_belief.mean), new_belief

    # --- training -----------------------------------------------------------------
    def filter_sequence(
        self, params: ModelParams, s: jax.Array, a: jax.Array, s_next: jax.Array
    ) -> Belief:
        """Beliefs phi_0..phi_H after 0..H transitions of one sequence: leaves (H+1, latent)."""
        m, r = self.measure(params, s, a, s_next)  # batched over the sequence

        def step(belief: Belief, mr: tuple[jax.Array, jax.Array]) -> tuple[Belief, Belief]:
            new = self.kalman_update(belief, *mr)
            return new, new

        prior = self.prior(params)
        _, beliefs = jax.lax.scan(step, prior, (m, r))
        return jax.tree.map(lambda p, b: jnp.concatenate([p[None], b]), prior, beliefs)

    def _quadratic_terms(
        self, params: ModelParams, s: jax.Array, a: jax.Array, s_next: jax.Array
    ) -> tuple[jax.Array, jax.Array, jax.Array]:
        """Target n's squared error as a quadratic in the belief mean mu.

        f is affine in mu, so with e_n = target_n - b_n:
        ||e_n - C_n mu||^2 = e_n.e_n - 2 mu.(C_n^T e_n) + mu^T (C_n^T C_n) mu.
        Returns (e.e (N,), C^T e (N, L), C^T C (N, L, L)). Scoring many beliefs then takes
        matrix products instead of a (beliefs, targets, obs) tensor of predictions, whose
        element-wise passes were the most expensive part of the model's training on CPU.
        """
        b, c = self.prediction_head(params, s, a)
        residual = params.stats.delta.normalize(s_next - s) - b  # (N, obs)
        return (
            jnp.sum(residual**2, axis=-1),
            jnp.einsum("nol,no->nl", c, residual),
            jnp.einsum("nol,nom->nlm", c, c),
        )

    def _score(
        self, params: ModelParams, means: jax.Array, s: jax.Array, a: jax.Array, s_next: jax.Array,
        belief_l2: float,
    ) -> tuple[jax.Array, jax.Array]:
        """Eq. 6 terms for every pair of beliefs ``means (K, latent)`` and targets ``(N, ...)``."""
        ee, ce, cc = self._quadratic_terms(params, s, a, s_next)
        latent = means.shape[-1]
        outer = (means[:, :, None] * means[:, None, :]).reshape(-1, latent * latent)  # (K, L*L)
        errors = ee[None] - 2.0 * means @ ce.T + outer @ cc.reshape(-1, latent * latent).T  # (K, N)
        return jnp.mean(errors), self._belief_penalty(means, belief_l2)

    @staticmethod
    def _belief_penalty(means: jax.Array, belief_l2: float) -> jax.Array:
        """The L2 term beta * mean_k ||mu_k||^2 on the scored beliefs."""
        return belief_l2 * jnp.mean(jnp.sum(means**2, axis=-1))

    def pair_loss(
        self,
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
        beliefs = self.filter_sequence(params, context_obs[:-1], context_actions, context_obs[1:])
        means = beliefs.mean[jax.random.permutation(k_belief, steps + 1)[:num_beliefs]]
        chosen = jax.random.permutation(k_target, target_actions.shape[0])[:num_targets]
        ts, ta, tn = target_obs[:-1][chosen], target_actions[chosen], target_obs[1:][chosen]
        return self._score(params, means, ts, ta, tn, belief_l2)

    def gapped_loss(
        self, params: ModelParams, obs: jax.Array, actions: jax.Array, key: jax.Array, belief_l2: float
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
        beliefs = self.filter_sequence(params, s[context], actions[context], s_next[context])
        return self._score(params, beliefs.mean, s[target], actions[target], s_next[target], belief_l2)

    def causal_loss(
        self, params: ModelParams, obs: jax.Array, actions: jax.Array, key: jax.Array,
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

        Why a window: with all past beliefs, a target inside a spot that a random walk
        entered at step e is scored mostly with beliefs from before e, which know nothing
        of that spot. Those pairs are irreducible error, and their gradient is noise for
        the measurement and prediction weights that should learn the spot; the
        informative pairs (t > e) were ~10 % of an in-spot target's weight. Model-only
        training on the spots preset's random walks (300 iterations,
        benchmarks/spots_model_probe.py) brought a first spot entry's r_cur to 7-12 % of
        its pre-update error with all beliefs and to 59-77 % with W = 1
        (benchmarks/RESULTS.md).
        """
        steps = actions.shape[0]
        num_beliefs = min(num_beliefs, steps + 1)
        num_targets = min(num_targets, steps)
        k_belief, k_target = jax.random.split(key)
        beliefs = self.filter_sequence(params, obs[:-1], actions, obs[1:])
        n = jax.random.permutation(k_target, steps)[:num_targets]
        s, a, s_next = obs[:-1][n], actions[n], obs[1:][n]
        if window is not None:
            # phi_{n-W+1..n} of each target (those with t >= 0): (N, W, latent). Scoring
            # them directly costs N*W predictions, less than the prefix sums below.
            t = n[:, None] - jnp.arange(window)
            exists = t >= 0
            means = beliefs.mean[jnp.maximum(t, 0)]
            b, c = self.prediction_head(params, s, a)
            residual = params.stats.delta.normalize(s_next - s) - b
            errors = jnp.sum((residual[:, None] - jnp.einsum("nol,nwl->nwo", c, means)) ** 2, axis=-1)
            pred = jnp.sum(errors * exists) / jnp.maximum(jnp.sum(exists), 1)
            return pred, self._belief_penalty(beliefs.mean, belief_l2)
        t = jnp.sort(jax.random.permutation(k_belief, steps + 1)[:num_beliefs])
        means = beliefs.mean[t]
        ee, ce, cc = self._quadratic_terms(params, s, a, s_next)
        # Target n is scored with the beliefs t <= n: with t sorted those are a prefix, so
        # the sums of their errors come from prefix sums of mu and mu mu^T (exact, and
        # O(K + N) instead of a (K, N) mask).
        count = jnp.searchsorted(t, n, side="right")  # (N,) beliefs with t <= n

        def sum_over_past_beliefs(x: jax.Array) -> jax.Array:  # (K, ...) -> (N, ...)
            return jnp.concatenate([jnp.zeros_like(x[:1]), jnp.cumsum(x, axis=0)])[count]

        total = (
            jnp.sum(count * ee)
            - 2.0 * jnp.sum(sum_over_past_beliefs(means) * ce)
            + jnp.sum(sum_over_past_beliefs(means[:, :, None] * means[:, None, :]) * cc)
        )
        pred = total / jnp.maximum(jnp.sum(count), 1)
        return pred, self._belief_penalty(means, belief_l2)
