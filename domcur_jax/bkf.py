"""Backprop-Kalman-filter (BKF) adaptable dynamics model (paper §III-C; docs/architecture.md, "The model").

Three parts:
1. measurement network g(s, a, s') -> (m_t, r_t): a measurement of a static latent
   dynamics variable z and its (diagonal) noise variance r_t = softplus(.) + min_noise.
   A large r_t tells the filter "this transition is noise", which is how the model can
   ignore the honeypot while learning from the spots;
2. the belief update U: a Kalman filter on z with diagonal belief phi = (mu, P),
   K = P / (P + r), mu <- mu + K (m - mu), P <- (1 - K) P + q (``domcur_jax.kalman``: one
   step in the rollout, a whole sequence in parallel over time in the loss);
3. prediction network f(s, a, phi) -> the normalised target (see "Prediction" below).

The target is what the model predicts, measures and is scored on: s' - s ("delta", the
default) or, with ``ModelConfig.target="residual"``, s' - nominal(s, a), the part of the
transition that the env's own controller does not explain (``Env.nominal_next_obs``; the
arm's free motion, say, so that what is left is contact). All inputs and targets are
normalised with running statistics held in ``ModelParams.stats`` (not trained by
gradient). Prediction errors ``eps`` are squared errors summed over state dimensions in
that normalised target space; the reward uses the same ``prediction_error``.

Prediction: a head f(s, a, phi) (``domcur_jax.heads``): "affine", b(s, a) + C(s, a) mu,
whose losses score every (belief, target) pair exactly with a few matrix products, or
"mlp", one network on (s, a, mu, log P), which can represent effects that are non-linear
in the latent (a box that matters only where the hand is).

Training (paper Eq. 6) is ``domcur_jax.model_loss``: beliefs built from context transitions,
scored on target transitions they share nothing with (``ModelConfig.context`` says which).
"""
from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
from flax import struct

from domcur_jax import heads, kalman
from domcur_jax.checks import check_one_of, check_positive_ints
from domcur_jax.networks import MLP
from domcur_jax.normalizer import RunningStats


MODEL_CONTEXTS = ("pair", "gapped", "both", "causal")
MODEL_TARGETS = ("delta", "residual")

Nominal = Callable[[jax.Array, jax.Array], jax.Array]  # (obs, action) -> nominal next obs


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """The BKF's size, its prediction head, and how Eq. 6 trains it."""

    latent_size: int = 8
    hidden: tuple[int, ...] = (128, 128)
    min_noise: float = 1e-3  # floor of the measurement variance r_t
    init_noise: float = 1.0  # measurement variance r of the untrained measurement network
    process_noise: float = 0.0  # q added to P after each update (0: static latent)
    learn_prior: bool = True  # learn the prior belief (mu_0, P_0); False fixes it at (0, 1)
    prediction: str = "affine"  # prediction head: one of heads.PREDICTION_HEADS
    # What the model predicts: "delta" (s' - s) or "residual" (s' - Env.nominal_next_obs(s, a)).
    target: str = "delta"
    learning_rate: float = 1e-3
    max_grad_norm: float = 1.0
    batch_pairs: int = 32  # pairs of same-xi episodes per model gradient step
    # At most this many sequential gradient steps per model pass (None: no limit). Beyond
    # it the batch grows instead (``config.model_schedule``), so that a GPU's thousands of
    # episodes per iteration do not turn into a long chain of small steps.
    max_steps_per_pass: int | None = 16
    num_beliefs: int = 128  # beliefs phi_t scored per pair (subsampled t; all if >= T+1)
    num_targets: int = 128  # target transitions per belief (subsampled n; all if >= T)
    belief_l2: float = 1e-3  # beta
    # Where Eq. 6 takes context and targets from: "pair" (two episodes of one xi),
    # "gapped" (one episode, interleaved with gaps), "both" (pair + gapped) or "causal"
    # (one episode, each target scored with the beliefs built before it).
    context: str = "pair"
    # With context "causal": score each target only with its causal_window most recent
    # beliefs (1: the one-step-ahead filtering loss); None: all of them (model_loss.causal_loss).
    causal_window: int | None = None

    def __post_init__(self) -> None:
        check_one_of("model.context", self.context, MODEL_CONTEXTS)
        check_one_of("model.target", self.target, MODEL_TARGETS)
        check_one_of("model.prediction", self.prediction, heads.PREDICTION_HEADS)
        check_positive_ints({"model.latent_size": self.latent_size, "model.batch_pairs": self.batch_pairs,
                             "model.num_beliefs": self.num_beliefs, "model.num_targets": self.num_targets})
        check_positive_ints({"model.causal_window": self.causal_window,
                             "model.max_steps_per_pass": self.max_steps_per_pass}, optional=True)


@struct.dataclass
class Belief:
    """Diagonal Gaussian belief over the latent dynamics variable."""

    mean: jax.Array  # (latent_size,)
    var: jax.Array  # (latent_size,)


@struct.dataclass
class ModelStats:
    """Running normalisation statistics of states, actions and the model's target."""

    state: RunningStats
    action: RunningStats
    target: RunningStats  # s' - s, or s' - nominal(s, a) for the residual target


@struct.dataclass
class ModelParams:
    nets: dict  # trained by gradient: measure, predict, prior_mean, prior_log_var
    stats: ModelStats  # running statistics, updated from data, never by gradient


@dataclasses.dataclass(frozen=True)
class BKF:
    """The model of one env's sizes: its architecture and noise settings are ``config``'s
    (``latent_size``, ``hidden``, ``min_noise``, ``init_noise``, ``process_noise``,
    ``learn_prior``, ``prediction``, ``target``)."""

    obs_size: int
    action_size: int
    config: ModelConfig = ModelConfig()
    # The target is s' - nominal(s, a) (one unbatched transition); needed for, and used only
    # with, ``config.target == "residual"``.
    nominal: Nominal | None = None

    def __post_init__(self) -> None:
        if self.config.target == "residual" and self.nominal is None:
            raise ValueError("model.target 'residual' needs the environment's nominal_next_obs")
        if self.config.target != "residual" and self.nominal is not None:
            raise ValueError(f"a nominal is used only with model.target 'residual', not {self.config.target!r}")

    @classmethod
    def from_config(
        cls, obs_size: int, action_size: int, config: ModelConfig, nominal: Nominal | None = None
    ) -> "BKF":
        """The BKF of ``config``; ``nominal`` (the env's ``nominal_next_obs``) is kept only for
        ``config.target == "residual"``."""
        return cls(obs_size, action_size, config, nominal if config.target == "residual" else None)

    @property
    def _measure_net(self) -> MLP:
        return MLP(tuple(self.config.hidden), 2 * self.config.latent_size)

    @property
    def head(self) -> heads.AffineHead | heads.MLPHead:
        return heads.make_head(self.config.prediction, self.obs_size, self.config.latent_size, self.config.hidden)

    # --- parameters -----------------------------------------------------------------
    def init_params(self, key: jax.Array) -> ModelParams:
        k_measure, k_predict = jax.random.split(key)
        s = jnp.zeros(self.obs_size)
        a = jnp.zeros(self.action_size)
        nets = {
            "measure": self._measure_net.init(k_measure, jnp.concatenate([s, a, s])),
            "predict": self.head.init(k_predict, self.obs_size + self.action_size),
            "prior_mean": jnp.zeros(self.config.latent_size),
            "prior_log_var": jnp.zeros(self.config.latent_size),
        }
        stats = ModelStats(
            state=RunningStats.create(self.obs_size),
            action=RunningStats.create(self.action_size),
            target=RunningStats.create(self.obs_size),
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
            target=params.stats.target.merge(s_next - self.base(s, actions), w),
        )
        return params.replace(stats=stats)

    def base(self, s: jax.Array, a: jax.Array) -> jax.Array:
        """What the target is measured from: s, or nominal(s, a) (any leading shape)."""
        if self.nominal is None:
            return s
        flat = jax.vmap(self.nominal)(s.reshape(-1, s.shape[-1]), a.reshape(-1, a.shape[-1]))
        return flat.reshape(s.shape)

    # --- the three parts --------------------------------------------------------------
    def prior(self, params: ModelParams) -> Belief:
        if self.config.learn_prior:
            mean = params.nets["prior_mean"]
            var = jnp.exp(params.nets["prior_log_var"])
        else:
            mean = jnp.zeros(self.config.latent_size)
            var = jnp.ones(self.config.latent_size)
        return Belief(mean=mean, var=var)

    def _inputs(self, stats: ModelStats, s: jax.Array, a: jax.Array) -> jax.Array:
        return jnp.concatenate([stats.state.normalize(s), stats.action.normalize(a)], axis=-1)

    def measure(
        self, params: ModelParams, s: jax.Array, a: jax.Array, s_next: jax.Array
    ) -> tuple[jax.Array, jax.Array]:
        """(m_t, r_t): measurement of the latent and its noise variance (both (latent,))."""
        observed = params.stats.target.normalize(s_next - self.base(s, a))  # what _target scores
        x = jnp.concatenate([self._inputs(params.stats, s, a), observed], axis=-1)
        out = self._measure_net.apply(params.nets["measure"], x)
        m, r_raw = jnp.split(out, 2, axis=-1)
        # Shift so that an untrained network (r_raw ~ 0) measures with r = init_noise.
        init_noise = self.config.init_noise
        shift = init_noise + jnp.log(-jnp.expm1(-init_noise))  # softplus^-1
        return m, jax.nn.softplus(r_raw + shift) + self.config.min_noise

    def kalman_update(self, belief: Belief, m: jax.Array, r: jax.Array) -> Belief:
        mean, var = kalman.update(belief.mean, belief.var, m, r, self.config.process_noise)
        return Belief(mean=mean, var=var)

    def update(
        self, params: ModelParams, belief: Belief, s: jax.Array, a: jax.Array, s_next: jax.Array
    ) -> Belief:
        """U(phi_t, s, a, s'): the belief after observing one transition."""
        m, r = self.measure(params, s, a, s_next)
        return self.kalman_update(belief, m, r)

    def predict_normalized_target(
        self, params: ModelParams, belief: Belief, s: jax.Array, a: jax.Array
    ) -> jax.Array:
        predict = self.head.given_input(params.nets["predict"], self._inputs(params.stats, s, a))
        return predict(belief.mean, jnp.log(belief.var))

    def predict(self, params: ModelParams, belief: Belief, s: jax.Array, a: jax.Array) -> jax.Array:
        """f_phi(s, a): predicted next state in the environment's units."""
        return self.base(s, a) + params.stats.target.denormalize(self.predict_normalized_target(params, belief, s, a))

    def _target(self, params: ModelParams, s: jax.Array, a: jax.Array, s_next: jax.Array) -> jax.Array:
        return params.stats.target.normalize(s_next - self.base(s, a))

    def prediction_error(
        self, params: ModelParams, belief: Belief, s: jax.Array, a: jax.Array, s_next: jax.Array
    ) -> jax.Array:
        """eps = ||normalised target - f_phi(s, a)||^2, the quantity the reward compares."""
        target = self._target(params, s, a, s_next)
        return jnp.sum((target - self.predict_normalized_target(params, belief, s, a)) ** 2, axis=-1)

    def observe(
        self, params: ModelParams, belief: Belief, s: jax.Array, a: jax.Array, s_next: jax.Array
    ) -> tuple[jax.Array, jax.Array, Belief]:
        """(eps_pre, eps_post, phi_{t+1}) for one transition: Algorithm 1, lines 9-12.

        The pre- and post-update errors share the head's work that depends on (s, a) only.
        """
        error = self.head.error_given_input(
            params.nets["predict"], self._inputs(params.stats, s, a), self._target(params, s, a, s_next)
        )
        new_belief = self.update(params, belief, s, a, s_next)
        return error(belief.mean, jnp.log(belief.var)), error(new_belief.mean, jnp.log(new_belief.var)), new_belief

    def observe_episode(
        self, params: ModelParams, obs: jax.Array, actions: jax.Array
    ) -> tuple[jax.Array, jax.Array, Belief]:
        """``observe`` along one episode from the prior: (eps_pre (T,), eps_post (T,), phi_T)
        for ``obs (T+1, obs)``, ``actions (T, act)``, as the rollout computes them; the beliefs
        come from ``filter_sequence`` (parallel over time)."""
        s, s_next = obs[:-1], obs[1:]
        beliefs = self.filter_sequence(params, s, actions, s_next)

        def errors(s, a, s_next, before: Belief, after: Belief) -> tuple[jax.Array, jax.Array]:
            error = self.head.error_given_input(
                params.nets["predict"], self._inputs(params.stats, s, a), self._target(params, s, a, s_next)
            )
            return error(before.mean, jnp.log(before.var)), error(after.mean, jnp.log(after.var))

        before = jax.tree.map(lambda x: x[:-1], beliefs)
        after = jax.tree.map(lambda x: x[1:], beliefs)
        pre, post = jax.vmap(errors)(s, actions, s_next, before, after)
        return pre, post, jax.tree.map(lambda x: x[-1], beliefs)

    # --- training -----------------------------------------------------------------
    def filter_sequence(
        self, params: ModelParams, s: jax.Array, a: jax.Array, s_next: jax.Array
    ) -> Belief:
        """Beliefs phi_0..phi_H after 0..H transitions of one sequence: leaves (H+1, latent),
        filtered in parallel over time (``kalman.filter_beliefs``)."""
        m, r = self.measure(params, s, a, s_next)  # batched over the sequence
        prior = self.prior(params)
        mean, var = kalman.filter_beliefs(prior.mean, prior.var, m, r, self.config.process_noise)
        return Belief(mean=mean, var=var)
