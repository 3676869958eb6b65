"""The minibatch training loop the evaluation's sequence models share, with model selection
on a validation split (``sequence_models`` docstring, "Model selection").

``fit`` trains on all but a held-back fraction of the episodes, computes the validation loss
every ``eval_every`` updates, keeps the parameters of the check with the lowest one and stops
early by ``early_stopping.Patience`` when the config sets ``patience``.
"""
from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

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
    from tqdm import tqdm

    tx = optax.chain(
        optax.clip_by_global_norm(config.max_grad_norm),
        optax.inject_hyperparams(optax.adamw)(learning_rate=config.learning_rate, weight_decay=config.weight_decay),
    )
    fit_idx, val_idx = holdout(int(weights.shape[0]), config)
    take = lambda index: (jax.tree.map(lambda x: x[index], data), weights[index])  # noqa: E731
    (data, weights), (val_data, val_weights) = take(fit_idx), take(val_idx)
    n = int(weights.shape[0])
    b = min(config.batch_size, n)

    @jax.jit
    def update(params, opt_state, key, data, weights):
        k_batch, k_noise = jax.random.split(key)
        idx = jax.random.choice(k_batch, n, (b,), replace=False) if b < n else jnp.arange(n)
        batch = jax.tree.map(lambda x: x[idx], data)
        loss, grads = jax.value_and_grad(loss_fn)(params, batch, weights[idx], k_noise)
        updates, opt_state = tx.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss

    # The validation set is an argument, not a closed-over constant baked into the program.
    validation_loss = jax.jit(lambda params, data, weights: loss_fn(params, data, weights, None))
    tracker = PlateauTracker(stopping_rule(config))
    kept_params = params
    val_steps, val_losses = [], []

    def check(step: int, params: Any) -> bool:
        """Validate after ``step`` updates; True when the rule says stop."""
        nonlocal kept_params
        loss = float(validation_loss(params, val_data, val_weights))
        val_steps.append(step)
        val_losses.append(loss)
        stop = tracker.update(loss)
        if tracker.best_index == len(val_losses) - 1:
            kept_params = params
        return stop

    def with_learning_rate(opt_state, factor: float):
        clip_state, adam_state = opt_state
        hyper = dict(adam_state.hyperparams, learning_rate=adam_state.hyperparams["learning_rate"] * factor)
        return clip_state, adam_state._replace(hyperparams=hyper)

    opt_state = tx.init(params)
    losses = []
    validating = val_idx.size > 0
    if validating:
        check(0, params)
    done, decayed_at = 0, []
    with tqdm(total=config.steps, desc=desc, disable=not progress, dynamic_ncols=True) as bar:
        for step in range(config.steps):
            params, opt_state, loss = update(params, opt_state, jax.random.fold_in(key, step), data, weights)
            losses.append(loss)
            done = step + 1
            if progress and (step % 50 == 0 or step == config.steps - 1):
                bar.set_postfix(loss=f"{float(loss):.4f}")
            bar.update(1)
            if validating and (done % config.eval_every == 0 or done == config.steps):
                if check(done, params):
                    if len(decayed_at) == config.lr_decays:
                        break
                    # a plateau with decays left: go on from the best check with a smaller step
                    decayed_at.append(done)
                    params, opt_state = kept_params, with_learning_rate(opt_state, config.lr_decay_factor)
                    tracker.checks_without_improvement = 0
    if validating and config.keep_best:
        # kept_params stays the initial parameters if every validation loss was NaN
        params, best_step = kept_params, (val_steps[tracker.best_index] if tracker.best_index >= 0 else 0)
    else:
        best_step = done
    validation = Validation(jnp.asarray(val_steps, jnp.int32), jnp.asarray(val_losses, jnp.float32), best_step,
                            done, tuple(decayed_at))
    return params, np.asarray(jax.device_get(jnp.stack(losses))), validation
