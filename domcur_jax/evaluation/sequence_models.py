"""Recurrent evaluators of collected data (paper §IV, "xi identification" and
"Next state prediction").

Two models, each trained from scratch on one collector's data and scored on a held-out set:

``XiIdentifier`` -- the paper's identification network: 3 FC layers (ReLU) -> LSTM (hidden 8)
-> 3 FC layers -> an estimate of xi after every transition. The post-LSTM block counts its
readout as the third layer: FC(64)-ReLU, FC(64)-ReLU, FC(xi_size) (``post_hidden=(64, 64)``);
the pre-LSTM block is three FC-ReLU layers (``pre_hidden=(64, 64, 64)``; the paper gives no
widths there, 64 matches the rest). Input per step: concat(s, a, s' - s). The estimate at
step t has seen transitions 0..t, so ``error_vs_t[t]`` is the error after t + 1 samples
(``error_after(curve, n) = curve[n - 1]``).

``NextStatePredictor`` -- an LSTM adaptable dynamics model, deliberately not the BKF the
policy was trained with (the paper keeps the two different to expose any bias of the BKF).
An encoder (FC-ReLU layers) and an LSTM read the transitions (s, a, s' - s); the LSTM output
after transitions 0..t-1 (zeros before the first one) and the normalised (s_t, a_t) go through
an MLP that predicts the normalised change s_{t+1} - s_t. The transition being predicted, and
every later one, never reaches its own prediction (the LSTM output is shifted by one step), so
``error_vs_t[n]`` is the error after n observed transitions (``prediction_error_after``).

Shared choices:
- Inputs and targets are normalised with (episode-weighted) mean/std of the *training* split,
  kept in the trained result and reused unchanged on any evaluation data.
- Loss: weighted mean over the episodes of a minibatch (dataset weights) of the per-episode
  mean over time steps of the squared error, summed over xi dimensions (identifier) or
  averaged over state dimensions (next state), in normalised units.
- Optimiser: gradient clipping (global norm ``max_grad_norm``), then optax ``adamw``
  (decoupled weight decay on all parameters, ``weight_decay=0`` by default). Minibatches of
  ``batch_size`` episodes without replacement, the whole set if it is smaller; optional
  Gaussian ``input_noise`` (std in normalised input units) on the inputs while training only.
- Model selection (early stopping): ``validation_fraction`` (0.2 by default) of the episodes
  given for training are held back, by episode (a fixed random choice from ``seed``), and
  never trained on; every ``eval_every`` updates and after the last one the loss on them (no
  input noise) is computed, and the parameters with the lowest such loss are returned
  (``Validation.best_step``: the update count kept). Without it a model trained long on data
  that carry little information about its target fits noise and can end worse than always
  answering the mean xi. The
  normalisation statistics use all the given episodes. ``keep_best=False`` returns the last
  update's parameters of the same run (to compare); ``validation_fraction=0`` trains on every
  episode and returns the last update's parameters. With ``patience`` set, training stops
  early once that many checks in a row failed to improve the validation loss by
  ``min_rel_improvement`` (``early_stopping``; ``steps`` is then the budget and
  ``Validation.updates_run`` the updates done); with ``lr_decays`` left, a plateau instead
  multiplies the learning rate by ``lr_decay_factor`` and training goes on from the best
  check (``Validation.decayed_at``).
- Reported errors are weighted means over the evaluation episodes with their dataset weights
  (plain means for the default weights of one).
"""
from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from domcur_jax.evaluation.dataset import (
    IndependentTransitions, TransitionDataset, transition_arrays, transitions_input, validate,
)
from domcur_jax.evaluation.early_stopping import Patience
from domcur_jax.evaluation.fitting import Validation, fit  # noqa: F401  (Validation: re-exported)
from domcur_jax.networks import MLP
from domcur_jax.normalizer import RunningStats

# Every function below takes either layout (chained episodes or independent transitions).
Episodes = TransitionDataset | IndependentTransitions


@dataclasses.dataclass(frozen=True)
class _SequenceModelConfig:
    """Fields and checks both sequence models share; each subclass sets its own sizes."""

    pre_hidden: tuple[int, ...] = (64, 64)
    lstm_size: int = 8
    post_hidden: tuple[int, ...] = (64, 64)
    learning_rate: float = 1e-3
    steps: int = 2000
    batch_size: int = 64  # episodes per update
    weight_decay: float = 0.0
    input_noise: float = 0.0  # std of Gaussian noise on the normalised inputs (training only)
    max_grad_norm: float = 1.0
    seed: int = 0
    validation_fraction: float = 0.2  # of the training episodes, held back to pick the best update
    eval_every: int = 100  # updates between validation losses
    keep_best: bool = True  # False: the last update's parameters (validation still recorded)
    patience: int | None = None  # stop after this many checks without improvement (None: all ``steps``)
    min_rel_improvement: float = 0.0  # an improvement must beat the last one by this fraction
    lr_decays: int = 0  # plateaus met by a smaller learning rate before stopping (needs patience)
    lr_decay_factor: float = 0.1

    def __post_init__(self):
        object.__setattr__(self, "pre_hidden", tuple(self.pre_hidden))
        object.__setattr__(self, "post_hidden", tuple(self.post_hidden))
        for name in ("lstm_size", "steps", "batch_size", "eval_every"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        for name in ("pre_hidden", "post_hidden"):
            widths = getattr(self, name)
            if any((not isinstance(w, int)) or w < 1 for w in widths):
                raise ValueError(f"{name} must be positive integer widths, got {widths!r}")
        if not self.learning_rate > 0:
            raise ValueError(f"learning_rate must be > 0, got {self.learning_rate}")
        for name in ("weight_decay", "input_noise"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not self.max_grad_norm > 0:
            raise ValueError(f"max_grad_norm must be > 0, got {self.max_grad_norm}")
        if not 0.0 <= self.validation_fraction < 1.0:
            raise ValueError(f"validation_fraction must be in [0, 1), got {self.validation_fraction}")
        if self.patience is not None:
            Patience(self.patience, self.min_rel_improvement)  # raises on nonsense
        if not isinstance(self.lr_decays, int) or self.lr_decays < 0:
            raise ValueError(f"lr_decays must be a non-negative integer, got {self.lr_decays!r}")
        if not 0.0 < self.lr_decay_factor < 1.0:
            raise ValueError(f"lr_decay_factor must be in (0, 1), got {self.lr_decay_factor}")


@dataclasses.dataclass(frozen=True)
class IdentifierConfig(_SequenceModelConfig):
    """Size and training of the xi identification network (defaults: paper §IV-A)."""

    pre_hidden: tuple[int, ...] = (64, 64, 64)  # FC-ReLU layers before the LSTM
    lstm_size: int = 8
    post_hidden: tuple[int, ...] = (64, 64)  # FC-ReLU layers after it; a linear readout follows


@dataclasses.dataclass(frozen=True)
class NextStateConfig(_SequenceModelConfig):
    """Size and training of the LSTM next-state model (the paper gives no sizes)."""

    pre_hidden: tuple[int, ...] = (64, 64)  # transition encoder before the LSTM
    lstm_size: int = 32
    post_hidden: tuple[int, ...] = (64, 64)  # prediction MLP on (LSTM output, s, a)


# --- networks ----------------------------------------------------------------------------


class XiIdentifier(nn.Module):
    """(B, T, features) normalised transitions -> (B, T, xi_size) normalised xi estimates."""

    xi_size: int
    pre_hidden: Sequence[int] = (64, 64, 64)
    lstm_size: int = 8
    post_hidden: Sequence[int] = (64, 64)

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for width in self.pre_hidden:
            x = nn.relu(nn.Dense(width)(x))
        x = nn.RNN(nn.OptimizedLSTMCell(self.lstm_size))(x)
        return MLP(tuple(self.post_hidden), self.xi_size, activation=nn.relu)(x)


class NextStatePredictor(nn.Module):
    """Normalised transitions (B, T, F) and (s_t, a_t) (B, T, obs+act) -> normalised Delta s_t.

    The prediction for step t sees the LSTM output after transitions 0..t-1 only.
    """

    obs_size: int
    pre_hidden: Sequence[int] = (64, 64)
    lstm_size: int = 32
    post_hidden: Sequence[int] = (64, 64)

    @nn.compact
    def __call__(self, transitions: jax.Array, state_action: jax.Array) -> jax.Array:
        h = transitions
        for width in self.pre_hidden:
            h = nn.relu(nn.Dense(width)(h))
        after = nn.RNN(nn.OptimizedLSTMCell(self.lstm_size))(h)  # after[:, t]: read 0..t
        before = jnp.concatenate([jnp.zeros_like(after[:, :1]), after[:, :-1]], axis=1)  # 0..t-1
        return MLP(tuple(self.post_hidden), self.obs_size, activation=nn.relu)(
            jnp.concatenate([before, state_action], axis=-1)
        )


# --- trained results ---------------------------------------------------------------------


@struct.dataclass
class TrainedIdentifier:
    params: Any
    input_stats: RunningStats  # of transitions_input on the training split
    xi_stats: RunningStats  # of xi on the training split
    losses: jax.Array  # (steps,) training loss per update
    validation: Validation
    config: IdentifierConfig = struct.field(pytree_node=False)
    xi_size: int = struct.field(pytree_node=False)

    @property
    def network(self) -> XiIdentifier:
        c = self.config
        return XiIdentifier(self.xi_size, c.pre_hidden, c.lstm_size, c.post_hidden)


@struct.dataclass
class TrainedNextState:
    params: Any
    state_stats: RunningStats  # of s_t, t < T, on the training split
    action_stats: RunningStats
    delta_stats: RunningStats  # of s_{t+1} - s_t: the normalised error space
    losses: jax.Array
    validation: Validation
    config: NextStateConfig = struct.field(pytree_node=False)
    obs_size: int = struct.field(pytree_node=False)

    @property
    def network(self) -> NextStatePredictor:
        c = self.config
        return NextStatePredictor(self.obs_size, c.pre_hidden, c.lstm_size, c.post_hidden)


# --- training ----------------------------------------------------------------------------


def _stats(x: jax.Array, weights: jax.Array) -> RunningStats:
    """Weighted statistics over every leading axis of ``x``; ``weights`` (N,) per episode."""
    w = jnp.broadcast_to(weights.reshape((-1,) + (1,) * (x.ndim - 2)), x.shape[:-1])
    return RunningStats.create(x.shape[-1]).merge(x, w)


def _weighted_mean(per_episode: jax.Array, weights: jax.Array) -> jax.Array:
    return jnp.sum(weights * per_episode) / jnp.maximum(jnp.sum(weights), 1e-12)


@dataclasses.dataclass(frozen=True)
class _IdentifierLoss:
    """The identifier's training loss (module docstring, "Loss"); hashable, so that fits of equal
    nets and settings share one compiled update (``fitting.fit``)."""

    net: XiIdentifier
    input_noise: float

    def __call__(self, params, batch, w, key):
        x, target = batch
        if self.input_noise > 0 and key is not None:
            x = x + self.input_noise * jax.random.normal(key, x.shape)
        err = jnp.sum((self.net.apply(params, x) - target[:, None]) ** 2, axis=-1)  # (B, T)
        return _weighted_mean(jnp.mean(err, axis=1), w)


@dataclasses.dataclass(frozen=True)
class _NextStateLoss:
    """The next-state predictor's training loss, hashable like ``_IdentifierLoss``."""

    net: NextStatePredictor
    input_noise: float

    def __call__(self, params, batch, w, key):
        transitions, state_action, target = batch
        if self.input_noise > 0 and key is not None:
            k1, k2 = jax.random.split(key)
            transitions = transitions + self.input_noise * jax.random.normal(k1, transitions.shape)
            state_action = state_action + self.input_noise * jax.random.normal(k2, state_action.shape)
        err = jnp.mean((self.net.apply(params, transitions, state_action) - target) ** 2, axis=-1)  # (B, T)
        return _weighted_mean(jnp.mean(err, axis=1), w)


def train_identifier(
    train_ds: Episodes, config: IdentifierConfig = IdentifierConfig(), progress: bool = False
) -> TrainedIdentifier:
    """Fit an ``XiIdentifier`` to ``train_ds`` (all of it: split beforehand)."""
    validate(train_ds)
    weights = jnp.asarray(train_ds.weights, jnp.float32)
    features = transitions_input(train_ds).astype(jnp.float32)
    xi = jnp.asarray(train_ds.xi, jnp.float32)
    input_stats, xi_stats = _stats(features, weights), _stats(xi[:, None], weights)
    data = (input_stats.normalize(features), xi_stats.normalize(xi))
    net = XiIdentifier(xi.shape[1], config.pre_hidden, config.lstm_size, config.post_hidden)
    key_init, key_train = jax.random.split(jax.random.PRNGKey(config.seed))
    params = net.init(key_init, data[0][:1])

    loss_fn = _IdentifierLoss(net, config.input_noise)
    params, losses, validation = fit(loss_fn, params, data, weights, config, key_train, progress, "identify")
    return TrainedIdentifier(params, input_stats, xi_stats, losses, validation, config, int(xi.shape[1]))


def _float_transitions(ds: Episodes) -> tuple[jax.Array, jax.Array, jax.Array]:
    return tuple(jnp.asarray(x, jnp.float32) for x in transition_arrays(ds))


def _next_state_inputs(stats: tuple[RunningStats, RunningStats, RunningStats], ds: Episodes):
    state_stats, action_stats, delta_stats = stats
    s, a, s_next = _float_transitions(ds)
    d = s_next - s
    sn, an, dn = state_stats.normalize(s), action_stats.normalize(a), delta_stats.normalize(d)
    return jnp.concatenate([sn, an, dn], -1), jnp.concatenate([sn, an], -1), dn


def train_next_state(
    train_ds: Episodes, config: NextStateConfig = NextStateConfig(), progress: bool = False
) -> TrainedNextState:
    """Fit a ``NextStatePredictor`` to ``train_ds``: predict every Delta s_t from the past."""
    validate(train_ds)
    weights = jnp.asarray(train_ds.weights, jnp.float32)
    s, a, s_next = _float_transitions(train_ds)
    stats = (_stats(s, weights), _stats(a, weights), _stats(s_next - s, weights))
    data = _next_state_inputs(stats, train_ds)
    obs_size = int(s.shape[-1])
    net = NextStatePredictor(obs_size, config.pre_hidden, config.lstm_size, config.post_hidden)
    key_init, key_train = jax.random.split(jax.random.PRNGKey(config.seed))
    params = net.init(key_init, data[0][:1], data[1][:1])

    loss_fn = _NextStateLoss(net, config.input_noise)
    params, losses, validation = fit(loss_fn, params, data, weights, config, key_train, progress, "next-state")
    return TrainedNextState(params, *stats, losses, validation, config, obs_size)


# --- evaluation --------------------------------------------------------------------------


@jax.jit
def _xi_estimates(trained: TrainedIdentifier, features: jax.Array) -> jax.Array:
    out = trained.network.apply(trained.params, trained.input_stats.normalize(features))
    return trained.xi_stats.denormalize(out)


def predict_xi(trained: TrainedIdentifier, ds: Episodes) -> np.ndarray:
    """xi estimates (N, T, xi_size) in original units; [:, t] has seen transitions 0..t."""
    return np.asarray(_xi_estimates(trained, transitions_input(ds).astype(jnp.float32)))


def _episode_mean(per_episode: np.ndarray, weights) -> np.ndarray:
    w = np.asarray(weights, np.float64).reshape((-1,) + (1,) * (per_episode.ndim - 1))
    return (w * per_episode).sum(axis=0) / max(w.sum(), 1e-12)


def identification_error(trained: TrainedIdentifier, ds: Episodes) -> np.ndarray:
    """error_vs_t (T,): mean over episodes of ||xi_hat_t - xi|| in original units.

    ``error_vs_t[t]`` is the error after t + 1 transitions; the mean uses ``ds.weights``.
    """
    validate(ds)
    if ds.xi_size != trained.xi_size:
        raise ValueError(f"dataset xi_size {ds.xi_size} != the identifier's {trained.xi_size}")
    dist = np.linalg.norm(predict_xi(trained, ds) - np.asarray(ds.xi)[:, None], axis=-1)  # (N, T)
    return _episode_mean(dist, ds.weights)


def mean_prediction_error(train_ds: Episodes, ds: Episodes) -> float:
    """Reference error of always answering the (weighted) mean xi of ``train_ds``."""
    guess = _episode_mean(np.asarray(train_ds.xi, np.float64), train_ds.weights)
    return float(_episode_mean(np.linalg.norm(np.asarray(ds.xi) - guess, axis=-1), ds.weights))


def error_after(curve, n: int) -> float:
    """Identification error after ``n`` samples (transitions): ``curve[n - 1]``, 1 <= n <= T."""
    length = len(curve)
    if not 1 <= n <= length:
        raise ValueError(f"error after {n} samples needs 1 <= n <= T = {length}")
    return float(curve[n - 1])


@jax.jit
def _delta_predictions(trained: TrainedNextState, ds: Episodes) -> tuple[jax.Array, jax.Array]:
    stats = (trained.state_stats, trained.action_stats, trained.delta_stats)
    transitions, state_action, target = _next_state_inputs(stats, ds)
    return trained.network.apply(trained.params, transitions, state_action), target


def predict_next_state(trained: TrainedNextState, ds: Episodes) -> np.ndarray:
    """Predicted s_{t+1} (N, T, obs_size) in original units, each from transitions 0..t-1 and (s_t, a_t)."""
    pred, _ = _delta_predictions(trained, ds)
    return np.asarray(_float_transitions(ds)[0] + trained.delta_stats.denormalize(pred))


def delta_statistics(ds: Episodes) -> RunningStats:
    """Weighted mean/std of s' - s in ``ds``: a common scale for ``next_state_error``."""
    s, _, s_next = _float_transitions(ds)
    return _stats(s_next - s, jnp.asarray(ds.weights, jnp.float32))


def next_state_error(
    trained: TrainedNextState, ds: Episodes, delta_stats: RunningStats | None = None,
    dims: Sequence[int] | None = None,
) -> np.ndarray:
    """error_vs_t (T,): mean over episodes and state dimensions of the squared error of Delta s_t.

    ``dims`` restricts the mean to those state dimensions (e.g. FetchSlide's puck, as in the
    paper's Table II); default all.

    By default in the normalised space of the model's *training* data: Delta s is divided by
    the training split's std (and centred on its mean, which cancels in the difference),
    whatever data is evaluated. Models trained on different collectors' data thus have
    different scales; to compare them on one reference test set pass a common
    ``delta_stats`` (e.g. ``delta_statistics(reference_ds)``). ``error_vs_t[n]`` has seen
    n transitions of the episode. The mean over episodes uses ``ds.weights``.
    """
    validate(ds)
    if ds.obs_size != trained.obs_size:
        raise ValueError(f"dataset obs_size {ds.obs_size} != the model's {trained.obs_size}")
    pred, target = _delta_predictions(trained, ds)
    if delta_stats is not None:  # back to original units, then into the common space
        pred = delta_stats.normalize(trained.delta_stats.denormalize(pred))
        target = delta_stats.normalize(trained.delta_stats.denormalize(target))
    squared = (pred - target) ** 2
    if dims is not None:
        squared = squared[..., jnp.asarray(dims)]
    err = np.asarray(jnp.mean(squared, axis=-1))  # (N, T)
    return _episode_mean(err, ds.weights)


def prediction_error_after(curve, n: int) -> float:
    """Next-state error after ``n`` observed transitions: ``curve[n]``, 0 <= n <= T - 1."""
    length = len(curve)
    if not 0 <= n < length:
        raise ValueError(f"prediction error after {n} observed samples needs 0 <= n <= T - 1 = {length - 1}")
    return float(curve[n])
