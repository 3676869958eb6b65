"""The minibatch training loop the evaluation's sequence models share, with model selection
on a validation split (``sequence_models`` docstring, "Model selection").

``fit`` trains on all but a held-back fraction of the episodes, computes the validation loss
every ``eval_every`` updates, keeps the parameters of the check with the lowest one and stops
early by ``early_stopping.Patience`` when the config sets ``patience``.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from tqdm import tqdm

from domcur_jax.evaluation.early_stopping import Patience, PlateauTracker


@struct.dataclass
class Validation:
    """Which update's parameters were kept, and the validation curve behind the choice."""

    steps: jax.Array  # (K,) updates done when each validation loss was taken; empty without validation
    losses: jax.Array  # (K,) the validation losses
    best_step: int = struct.field(pytree_node=False)  # updates behind the returned parameters
    updates_run: int = struct.field(pytree_node=False, default=0)  # updates done before stopping
    decayed_at: tuple[int, ...] = struct.field(pytree_node=False, default=())  # updates at each lr decay


def holdout(n: int, config: Any) -> tuple[np.ndarray, np.ndarray]:
    """(fit, validation) episode indices: ``validation_fraction`` of n, at least one each."""
    if config.validation_fraction == 0 or n < 2:
        return np.arange(n), np.arange(0)
    count = min(max(int(round(config.validation_fraction * n)), 1), n - 1)
    order = np.random.default_rng(config.seed).permutation(n)
    return np.sort(order[count:]), np.sort(order[:count])


def stopping_rule(config: Any) -> Patience | None:
    """The config's early-stopping rule (None: train all ``config.steps``)."""
    if config.patience is None:
        return None
    return Patience(config.patience, config.min_rel_improvement)


@functools.lru_cache(maxsize=None)
def _optimizer(max_grad_norm: float, learning_rate: float, weight_decay: float) -> optax.GradientTransformation:
    """Global-norm gradient clipping, then AdamW with an injected (decayable) learning rate; one
    object per setting, so that ``_update``'s compiled program is reused across fits."""
    return optax.chain(
        optax.clip_by_global_norm(max_grad_norm),
        optax.inject_hyperparams(optax.adamw)(learning_rate=learning_rate, weight_decay=weight_decay),
    )


def _split(data: tuple, weights: jax.Array, config: Any) -> tuple[tuple[tuple, jax.Array], tuple[tuple, jax.Array]]:
    """((fit data, weights), (validation data, weights)): the episodes ``holdout`` assigns to each."""
    fit_idx, val_idx = holdout(int(weights.shape[0]), config)
    take = lambda index: (jax.tree.map(lambda x: x[index], data), weights[index])  # noqa: E731
    return take(fit_idx), take(val_idx)


# ``loss_fn`` is static: a hashable loss (a frozen dataclass) equal to an earlier fit's reuses
# its traced and compiled update, so fitting one model per collector and seed traces it once.
@functools.partial(jax.jit, static_argnames=("loss_fn", "tx", "batch_size"))
def _update(params: Any, opt_state: Any, key: jax.Array, data: tuple, weights: jax.Array, *, loss_fn: Callable,
            tx: optax.GradientTransformation, batch_size: int) -> tuple[Any, Any, jax.Array]:
    """One update on ``batch_size`` episodes of ``data`` drawn without replacement (all of them
    when there are no more): (params, opt_state, loss)."""
    n = weights.shape[0]
    b = min(batch_size, n)
    k_batch, k_noise = jax.random.split(key)
    idx = jax.random.choice(k_batch, n, (b,), replace=False) if b < n else jnp.arange(n)
    batch = jax.tree.map(lambda x: x[idx], data)
    loss, grads = jax.value_and_grad(loss_fn)(params, batch, weights[idx], k_noise)
    updates, opt_state = tx.update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state, loss


@functools.partial(jax.jit, static_argnames="loss_fn")
def _validation_loss(params: Any, data: tuple, weights: jax.Array, *, loss_fn: Callable) -> jax.Array:
    """The loss without noise (key None) on the validation split, passed in rather than baked in."""
    return loss_fn(params, data, weights, None)


def _with_learning_rate(opt_state: Any, factor: float) -> Any:
    """``_optimizer``'s state with its learning rate multiplied by ``factor``."""
    clip_state, adam_state = opt_state
    hyper = dict(adam_state.hyperparams, learning_rate=adam_state.hyperparams["learning_rate"] * factor)
    return clip_state, adam_state._replace(hyperparams=hyper)


@dataclasses.dataclass
class _Checks:
    """The validation checks of one ``fit`` so far and the parameters of the best one (``check`` adds one)."""

    validation_loss: Callable[[Any], float]  # params -> loss on the validation split, without noise
    validating: bool  # False: no validation split, so no checks
    tracker: PlateauTracker
    kept_params: Any  # of the check with the lowest loss; the initial parameters until one is finite
    steps: list[int] = dataclasses.field(default_factory=list)
    losses: list[float] = dataclasses.field(default_factory=list)

    def check(self, step: int, params: Any) -> bool:
        """Validate after ``step`` updates; True when the rule says stop."""
        loss = self.validation_loss(params)
        self.steps.append(step)
        self.losses.append(loss)
        stop = self.tracker.update(loss)
        if self.tracker.best_index == len(self.losses) - 1:
            self.kept_params = params
        return stop

    def result(self, params: Any, done: int, decayed_at: list[int], keep_best: bool) -> tuple[Any, Validation]:
        """(the parameters ``fit`` returns: the best check's, or ``params`` after the last update
        without validation or ``keep_best``; the ``Validation`` after ``done`` updates)."""
        if self.validating and keep_best:
            # kept_params stays the initial parameters if every validation loss was NaN
            best = self.tracker.best_index
            params, best_step = self.kept_params, (self.steps[best] if best >= 0 else 0)
        else:
            best_step = done
        return params, Validation(jnp.asarray(self.steps, jnp.int32), jnp.asarray(self.losses, jnp.float32),
                                  best_step, done, tuple(decayed_at))


def _validation_checks(loss_fn: Callable, val_data: tuple, val_weights: jax.Array, config: Any,
                       params: Any) -> _Checks:
    """No checks yet: the noise-free validation loss and the config's stopping rule."""
    return _Checks(lambda params: float(_validation_loss(params, val_data, val_weights, loss_fn=loss_fn)),
                   int(val_weights.shape[0]) > 0, PlateauTracker(stopping_rule(config)), params)


def _train(update: Callable, checks: _Checks, params: Any, opt_state: Any, config: Any, key: jax.Array,
           progress: bool, desc: str) -> tuple[Any, list[jax.Array], int, list[int]]:
    """Update ``step`` with ``fold_in(key, step)`` until ``config.steps`` or the rule stops it with
    no decay left; returns (params, the loss of every update, updates done, updates at each decay)."""
    losses, done, decayed_at = [], 0, []
    with tqdm(total=config.steps, desc=desc, disable=not progress, dynamic_ncols=True) as bar:
        for step in range(config.steps):
            params, opt_state, loss = update(params, opt_state, jax.random.fold_in(key, step))
            losses.append(loss)
            done = step + 1
            if progress and (step % 50 == 0 or step == config.steps - 1):
                bar.set_postfix(loss=f"{float(loss):.4f}")
            bar.update(1)
            if checks.validating and (done % config.eval_every == 0 or done == config.steps):
                if checks.check(done, params):
                    if len(decayed_at) == config.lr_decays:
                        break
                    # a plateau with decays left: go on from the best check with a smaller step
                    decayed_at.append(done)
                    params, opt_state = checks.kept_params, _with_learning_rate(opt_state, config.lr_decay_factor)
                    checks.tracker.checks_without_improvement = 0
    return params, losses, done, decayed_at


def fit(
    loss_fn: Callable[[Any, tuple, jax.Array, jax.Array | None], jax.Array],
    params: Any,
    data: tuple,
    weights: jax.Array,
    config: Any,
    key: jax.Array,
    progress: bool = False,
    desc: str = "fit",
) -> tuple[Any, np.ndarray, Validation]:
    """At most ``config.steps`` jitted minibatch updates of ``loss_fn(params, batch, weights, key)``
    (``key=None``: evaluation, no noise) on all but the validation episodes (``holdout``).

    Returns (parameters of the check with the lowest validation loss -- the last update's if
    ``config.keep_best`` is False or there is no validation split --, the training loss of every
    update run, the ``Validation``). With ``config.patience`` set, training stops at the check
    where ``early_stopping.Patience`` fires -- unless ``config.lr_decays`` are left: then the
    learning rate is multiplied by ``config.lr_decay_factor``, training goes on from the kept
    (best) parameters and the patience count restarts."""
    tx = _optimizer(config.max_grad_norm, config.learning_rate, config.weight_decay)
    (data, weights), (val_data, val_weights) = _split(data, weights, config)
    update = functools.partial(_update, data=data, weights=weights, loss_fn=loss_fn, tx=tx,
                               batch_size=config.batch_size)
    checks = _validation_checks(loss_fn, val_data, val_weights, config, params)
    opt_state = tx.init(params)
    if checks.validating:
        checks.check(0, params)
    params, losses, done, decayed_at = _train(update, checks, params, opt_state, config, key, progress, desc)
    params, validation = checks.result(params, done, decayed_at, config.keep_best)
    return params, np.asarray(jax.device_get(jnp.stack(losses))), validation
