"""Next-state prediction of reference transitions after observing a collector's data (Table II).

The paper (§IV-A, "Next state prediction"; §IV-B/C: "how well an adaptable, LSTM-based dynamics
model can predict the movement of the puck, as caused by a trained task policy, given data
collected from each exploration method"; findbox: "the prediction error is, at first, the same
for all three methods; however, between 50--150 samples into the episode (the time it takes the
robot to find the box), it starts to drop for the domain curious approach") measures how much a
collector's data tell an adaptable dynamics model about the *reference* transitions of the same
domain. So the model adapts on the collector's episode and predicts reference transitions:

- **context**: the first T transitions of a collector's episode in domain xi, read by an
  encoder (FC-ReLU) and an LSTM into a belief b_n after n transitions (b_0 = 0: no data);
- **targets**: K reference transitions (s_k, a_k, s'_k) of the same xi (spots: Uniform), never
  part of the context;
- **prediction**: an MLP on (b_n, s_k, a_k) gives the normalised change s'_k - s_k.

Training (on a collector's train split with targets drawn for each episode's xi) minimises the
squared error of the normalised change, averaged over targets and state dimensions, at
``lengths_per_episode`` context lengths n drawn uniformly from 0..T per episode and update (the
paper's model loss sums over context lengths and targets, eq. 3); the validation loss uses the
fixed lengths ``VALIDATION_LENGTHS``. Model selection and early stopping: ``fitting.fit``.

The reported error (``squared_errors``, ``error_curve``) is the squared error of the predicted
next state s'_k in the env's units, summed over the chosen state dimensions (default: all),
averaged over the targets and the episodes (weighted by the dataset weights). The context
and target normalisations come from the training split and are kept with the model.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from domcur_jax.evaluation.dataset import IndependentTransitions, TransitionDataset, transitions_input, validate
from domcur_jax.evaluation.fitting import Validation, fit
from domcur_jax.evaluation.sequence_models import _SequenceModelConfig
from domcur_jax.networks import MLP
from domcur_jax.normalizer import RunningStats

Episodes = TransitionDataset | IndependentTransitions
VALIDATION_FRACTIONS = (0.0, 0.1, 0.25, 0.5, 0.75, 1.0)  # of T: the context lengths of the validation loss


@dataclasses.dataclass(frozen=True)
class ContextPredictionConfig(_SequenceModelConfig):
    """Size and training of the context next-state model (the paper gives no sizes)."""

    pre_hidden: tuple[int, ...] = (64, 64)  # context encoder before the LSTM
    lstm_size: int = 32
    post_hidden: tuple[int, ...] = (64, 64)  # prediction MLP on (belief, s, a)
    lengths_per_episode: int = 4  # context lengths drawn per episode and update

    def __post_init__(self):
        super().__post_init__()
        if not isinstance(self.lengths_per_episode, int) or self.lengths_per_episode < 1:
            raise ValueError(f"lengths_per_episode must be a positive integer, got {self.lengths_per_episode!r}")


@struct.dataclass
class ReferenceTargets:
    """K reference transitions per episode, in that episode's domain: each (N, K, size)."""

    obs: jax.Array
    actions: jax.Array
    next_obs: jax.Array

    @property
    def count(self) -> int:
        return int(self.obs.shape[1])

    def take(self, index) -> "ReferenceTargets":
        index = np.asarray(index)
        return ReferenceTargets(*(np.asarray(x)[index] for x in (self.obs, self.actions, self.next_obs)))


class ContextPredictor(nn.Module):
    """context (B, T, F) normalised transitions, lengths (B, M) ints in 0..T and targets
    (B, K, obs+act) normalised (s, a) -> (B, M, K, obs) normalised predicted changes."""

    obs_size: int
    pre_hidden: Sequence[int] = (64, 64)
    lstm_size: int = 32
    post_hidden: Sequence[int] = (64, 64)

    @nn.compact
    def __call__(self, context: jax.Array, lengths: jax.Array, targets: jax.Array) -> jax.Array:
        h = context
        for width in self.pre_hidden:
            h = nn.relu(nn.Dense(width)(h))
        after = nn.RNN(nn.OptimizedLSTMCell(self.lstm_size))(h)  # after[:, t]: read 0..t
        beliefs = jnp.concatenate([jnp.zeros_like(after[:, :1]), after], axis=1)  # [:, n]: read n
        chosen = jnp.take_along_axis(beliefs, lengths[..., None], axis=1)  # (B, M, L)
        b, m, k = chosen.shape[0], chosen.shape[1], targets.shape[1]
        x = jnp.concatenate([jnp.broadcast_to(chosen[:, :, None], (b, m, k, chosen.shape[-1])),
                             jnp.broadcast_to(targets[:, None], (b, m, k, targets.shape[-1]))], axis=-1)
        return MLP(tuple(self.post_hidden), self.obs_size, activation=nn.relu)(x)


@struct.dataclass
class TrainedContextPredictor:
    params: Any
    context_stats: RunningStats  # of transitions_input on the training split
    state_stats: RunningStats  # of the targets' s
    action_stats: RunningStats  # of the targets' a
    delta_stats: RunningStats  # of the targets' s' - s
    losses: jax.Array
    validation: Validation
    config: ContextPredictionConfig = struct.field(pytree_node=False)
    obs_size: int = struct.field(pytree_node=False)

    @property
    def network(self) -> ContextPredictor:
        c = self.config
        return ContextPredictor(self.obs_size, c.pre_hidden, c.lstm_size, c.post_hidden)


def _check(context: Episodes, targets: ReferenceTargets) -> None:
    validate(context)
    n = context.num_episodes
    for name in ("obs", "actions", "next_obs"):
        shape = np.shape(getattr(targets, name))
        if len(shape) != 3 or shape[0] != n or shape[1] < 1:
            raise ValueError(f"targets.{name} has shape {shape}; expected (N={n}, K >= 1, size)")
    if np.shape(targets.obs)[2] != context.obs_size or np.shape(targets.actions)[2] != context.action_size:
        raise ValueError("targets and context disagree on the state or action size")


def _target_arrays(targets: ReferenceTargets) -> tuple[jax.Array, jax.Array, jax.Array]:
    s, a, s2 = (jnp.asarray(x, jnp.float32) for x in (targets.obs, targets.actions, targets.next_obs))
    return s, a, s2 - s


def _stats(x: jax.Array, weights: jax.Array) -> RunningStats:
    w = jnp.broadcast_to(weights.reshape((-1,) + (1,) * (x.ndim - 2)), x.shape[:-1])
    return RunningStats.create(x.shape[-1]).merge(x, w)


def _inputs(stats: tuple[RunningStats, ...], context: Episodes, targets: ReferenceTargets):
    context_stats, state_stats, action_stats, delta_stats = stats
    s, a, d = _target_arrays(targets)
    ctx = context_stats.normalize(transitions_input(context).astype(jnp.float32))
    sa = jnp.concatenate([state_stats.normalize(s), action_stats.normalize(a)], axis=-1)
    return ctx, sa, delta_stats.normalize(d)


def validation_lengths(context_steps: int) -> jax.Array:
    """The context lengths of the validation loss: fixed fractions of T, rounded."""
    return jnp.asarray(sorted({int(round(f * context_steps)) for f in VALIDATION_FRACTIONS}), jnp.int32)


@dataclasses.dataclass(frozen=True)
class _ContextLoss:
    """The context predictor's training loss: random context lengths while training, the fixed
    ``validation_lengths`` when ``key`` is None. Hashable, so that fits of equal nets and settings
    share one compiled update (``fitting.fit``)."""

    net: ContextPredictor
    input_noise: float
    lengths_per_episode: int
    steps: int
    fixed_lengths: tuple[int, ...]

    def __call__(self, params, batch, w, key):
        ctx, sa, target = batch
        if key is None:
            fixed = jnp.asarray(self.fixed_lengths, jnp.int32)
            lengths = jnp.broadcast_to(fixed, (ctx.shape[0], fixed.size))
        else:
            k_len, k_noise = jax.random.split(key)
            lengths = jax.random.randint(k_len, (ctx.shape[0], self.lengths_per_episode), 0, self.steps + 1)
            if self.input_noise > 0:
                k1, k2 = jax.random.split(k_noise)
                ctx = ctx + self.input_noise * jax.random.normal(k1, ctx.shape)
                sa = sa + self.input_noise * jax.random.normal(k2, sa.shape)
        pred = self.net.apply(params, ctx, lengths, sa)  # (B, M, K, obs)
        err = jnp.mean((pred - target[:, None]) ** 2, axis=(1, 2, 3))  # (B,)
        return jnp.sum(w * err) / jnp.maximum(jnp.sum(w), 1e-12)


def train_context_predictor(
    context: Episodes, targets: ReferenceTargets, config: ContextPredictionConfig = ContextPredictionConfig(),
    progress: bool = False,
) -> TrainedContextPredictor:
    """Fit a ``ContextPredictor``: from ``context`` episodes, predict their ``targets``."""
    _check(context, targets)
    weights = jnp.asarray(context.weights, jnp.float32)
    s, a, d = _target_arrays(targets)
    stats = (_stats(transitions_input(context).astype(jnp.float32), weights), _stats(s, weights),
             _stats(a, weights), _stats(d, weights))
    data = _inputs(stats, context, targets)
    obs_size, steps = int(s.shape[-1]), context.episode_length
    net = ContextPredictor(obs_size, config.pre_hidden, config.lstm_size, config.post_hidden)
    key_init, key_train = jax.random.split(jax.random.PRNGKey(config.seed))
    params = net.init(key_init, data[0][:1], jnp.zeros((1, 1), jnp.int32), data[1][:1])
    loss_fn = _ContextLoss(net, config.input_noise, config.lengths_per_episode, steps,
                           tuple(int(n) for n in validation_lengths(steps)))
    params, losses, validation = fit(loss_fn, params, data, weights, config, key_train, progress, "context")
    return TrainedContextPredictor(params, *stats, losses, validation, config, obs_size)


@jax.jit
def _predicted_next(trained: TrainedContextPredictor, context: Episodes, targets: ReferenceTargets,
                    lengths: jax.Array) -> jax.Array:
    stats = (trained.context_stats, trained.state_stats, trained.action_stats, trained.delta_stats)
    ctx, sa, _ = _inputs(stats, context, targets)
    lengths = jnp.broadcast_to(lengths, (ctx.shape[0], lengths.size))
    change = trained.delta_stats.denormalize(trained.network.apply(trained.params, ctx, lengths, sa))
    return jnp.asarray(targets.obs, jnp.float32)[:, None] + change  # (N, M, K, obs)


def predict_next_states(trained: TrainedContextPredictor, context: Episodes, targets: ReferenceTargets,
                        lengths: Sequence[int], chunk: int = 256) -> np.ndarray:
    """Predicted s'_k (N, len(lengths), K, obs) in the env's units after observing each of
    ``lengths`` context transitions, in chunks of ``chunk`` episodes."""
    _check(context, targets)
    steps = context.episode_length
    lengths = [int(n) for n in lengths]
    if any(not 0 <= n <= steps for n in lengths):
        raise ValueError(f"context lengths must lie in 0..T = {steps}, got {lengths}")
    lengths_array = jnp.asarray(lengths, jnp.int32)
    parts = []
    for start in range(0, context.num_episodes, chunk):
        index = np.arange(start, min(start + chunk, context.num_episodes))
        parts.append(np.asarray(_predicted_next(trained, context.take(index), targets.take(index), lengths_array)))
    return np.concatenate(parts)


def squared_errors(trained: TrainedContextPredictor, context: Episodes, targets: ReferenceTargets,
                   lengths: Sequence[int]) -> np.ndarray:
    """(N, len(lengths), K, obs) squared error of each predicted next state, per dimension, in env units."""
    pred = predict_next_states(trained, context, targets, lengths)
    return (pred - np.asarray(targets.next_obs, np.float64)[:, None]) ** 2


def mean_error(per_dim: np.ndarray, weights, dims: Sequence[int] | None = None) -> np.ndarray:
    """Table II's quantity from ``squared_errors`` output (N, M, K, obs): the squared error summed
    over ``dims`` (default all), averaged over targets and (weighted) episodes -> (M,)."""
    err = np.asarray(per_dim, np.float64)
    if dims is not None:
        err = err[..., list(dims)]
    per_episode = err.sum(axis=-1).mean(axis=-1)  # (N, M)
    w = np.asarray(weights, np.float64)
    return (w[:, None] * per_episode).sum(axis=0) / max(w.sum(), 1e-12)


def error_curve(trained: TrainedContextPredictor, context: Episodes, targets: ReferenceTargets,
                lengths: Sequence[int], dims: Sequence[int] | None = None) -> np.ndarray:
    """Table II's error after observing each of ``lengths`` context transitions: (len(lengths),)."""
    return mean_error(squared_errors(trained, context, targets, lengths), context.weights, dims)
