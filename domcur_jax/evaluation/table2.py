"""Table II for one collector and seed, every env: an adaptable model reads the first n
transitions of the collector's episode and predicts *reference* transitions drawn in that
episode's domain (``context_prediction``; the paper, §IV-A/B/C, "Next state prediction").

The protocol (``evaluate_collector``):

- **context**: a collector's episodes, cut to the sequence models' T; train and held-out splits;
- **targets**: for every episode, K reference transitions drawn in its domain xi by a
  ``Reference`` -- a function of the episodes' xi alone (never of their transitions), so the
  context cannot hold a target: spots draws Uniform transitions (``spots_table2``); an env
  with an episodic reference policy runs that policy in the same domains and draws K of each
  reference episode's transitions (``episode_reference``);
- **model**: a ``ContextPredictor`` trained on the train split with ``train_targets`` targets
  per episode, scored on the held-out split with ``test_targets`` fresh ones;
- **reported**: the squared error of the predicted next state in the env's units, summed over
  the scored state dimensions (``dims``; default all), averaged over targets and episodes,
  after observing ``after`` transitions of the collector's episode; with its curve over n
  (``curve_lengths``), per state dimension and the model's validation curve.

Keys: the targets of the i-th train (held-out) episode come from ``target_key(seed, "train")``
(``"test"``) and the episode index, so at one seed every collector's i-th episode is scored on
the same draws (common random numbers; only the xi-dependent parts differ).

Reference episodes in given domains: ``policy_in_domains`` (a trained policy, run as trained),
``random_in_domains`` (Gaussian actions) and ``box_reach_in_domains`` (findbox: reach into the
box at xi).
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from domcur_jax import batching
from domcur_jax.collect import make_collect
from domcur_jax.evaluation import arm_collectors as arm
from domcur_jax.evaluation import collectors
from domcur_jax.evaluation import context_prediction as cp
from domcur_jax.evaluation.dataset import TransitionDataset

TARGET_KEYS = {"train": 3000, "test": 3001}  # folded into PRNGKey(seed)
CURVE_LENGTHS = (0, 1, 2, 5, 10, 20, 30, 40, 50, 60, 70, 80, 90, 100, 150, 200, 250, 300, 400, 500)

# (xi (N, xi_size), key, count) -> count reference transitions in each domain, each field (N, K, size)
Reference = Callable[[Any, jax.Array, int], cp.ReferenceTargets]
# (xi (N, xi_size), key) -> one reference episode per domain, xi[i] the i-th episode's
InDomains = Callable[[Any, jax.Array], TransitionDataset]
# (held-out context, its targets, squared errors (N, M, K, obs), lengths) -> extra record fields
Breakdown = Callable[[Any, cp.ReferenceTargets, np.ndarray, list], dict]


@dataclasses.dataclass(frozen=True)
class Table2Settings:
    train_targets: int = 32  # reference transitions per training episode
    test_targets: int = 64  # per held-out episode
    after: int = 50  # context transitions observed before the reported error


def curve_lengths(context_steps: int, after: int) -> list[int]:
    """The context lengths of the error curve: ``CURVE_LENGTHS`` up to T, T and ``after``."""
    return sorted({n for n in CURVE_LENGTHS if n <= context_steps} | {context_steps, after})


def target_key(seed: int, which: str) -> jax.Array:
    return jax.random.fold_in(jax.random.PRNGKey(seed), TARGET_KEYS[which])


def draw_transitions(episodes: TransitionDataset, key: jax.Array, count: int) -> cp.ReferenceTargets:
    """K = min(count, T) distinct transitions (s_t, a_t, s_{t+1}) of every episode, their steps t
    drawn uniformly; episode i's draw uses ``fold_in(key, i)`` alone."""
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    steps = episodes.episode_length
    k = min(int(count), steps)
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(episodes.num_episodes))
    t = np.asarray(jax.vmap(lambda kk: jax.random.permutation(kk, steps)[:k])(keys))  # (N, K)
    obs, actions = np.asarray(episodes.obs), np.asarray(episodes.actions)
    rows = np.arange(episodes.num_episodes)[:, None]
    return cp.ReferenceTargets(obs[rows, t].astype(np.float32), actions[rows, t].astype(np.float32),
                               obs[rows, t + 1].astype(np.float32))


def episode_reference(in_domains: InDomains) -> Reference:
    """The ``Reference`` that runs one reference episode per domain and draws its transitions."""

    def reference(xi, key, count):
        k_run, k_draw = jax.random.split(key)
        episodes = in_domains(xi, k_run)
        if not np.array_equal(np.asarray(episodes.xi), np.asarray(xi, np.float32)):
            raise ValueError("the reference episodes are not in the domains asked for")
        return draw_transitions(episodes, k_draw, count)

    return reference


def summary(per_dim: np.ndarray, weights, lengths: list[int], after: int, prefix: str,
             dims: Sequence[int] | None) -> dict[str, Any]:
    """The error after ``after`` transitions, its curve and its value per dimension (all of
    them), from squared errors (N, M, K, obs)."""
    curve = cp.mean_error(per_dim, weights, dims)
    at = per_dim[:, lengths.index(after)]  # (N, K, obs)
    return {f"{prefix}after": float(curve[lengths.index(after)]),
            f"{prefix}vs_n": [float(x) for x in curve],
            f"{prefix}by_dim": [float(x) for x in at.mean(axis=(0, 1))]}


def evaluate_collector(train, held, reference: Reference, config: cp.ContextPredictionConfig, seed: int,
                       settings: Table2Settings = Table2Settings(), dims: Sequence[int] | None = None,
                       breakdown: Breakdown | None = None) -> dict[str, Any]:
    """Train and score one collector's context model (see the module docstring); a JSON-ready
    record, with ``breakdown``'s fields if given."""
    steps = held.episode_length
    if not 0 <= settings.after <= steps:
        raise ValueError(f"after={settings.after} needs 0 <= after <= T = {steps}")
    train_targets = reference(train.xi, target_key(seed, "train"), settings.train_targets)
    held_targets = reference(held.xi, target_key(seed, "test"), settings.test_targets)
    model = cp.train_context_predictor(train, train_targets, config)
    lengths = curve_lengths(steps, settings.after)
    per_dim = cp.squared_errors(model, held, held_targets, lengths)  # (N, M, K, obs)
    v = model.validation
    return {
        **summary(per_dim, held.weights, lengths, settings.after, "error_", dims),
        "curve_lengths": lengths,
        **(breakdown(held, held_targets, per_dim, lengths) if breakdown else {}),
        "best_step": int(v.best_step),
        "updates_run": int(v.updates_run),
        "validation_steps": [int(x) for x in np.asarray(v.steps)],
        "validation_losses": [float(x) for x in np.asarray(v.losses)],
    }


# --- reference episodes in given domains ---------------------------------------------------


def _in_domains(env: Any, make_run: Callable[[int], Callable], env_batching: str, batch_size: int | None) -> InDomains:
    """Episodes of ``make_run(batch) -> run(key, xi, controls)`` at given xi, in chunks; one
    compiled ``run`` per chunk size."""

    runs: dict[int, Callable] = {}

    def in_domains(xi, key):
        n = int(np.shape(xi)[0])
        size = collectors.default_batch_size(env, n, batch_size, batching.resolve(env_batching, env))
        if size not in runs:
            runs[size] = make_run(size)
        return collectors.collect_controlled(runs[size], jnp.zeros(n), xi, size, key)

    return in_domains


def policy_in_domains(env: Any, config: Any, ts: Any, batch_size: int | None = None) -> InDomains:
    """Episodes of the trained policy in ``ts`` (``config``: its TrainConfig), run as trained
    (``collectors.collect_policy``), at given xi."""

    def make_run(size):
        collect = jax.jit(make_collect(env, config, size))

        def run(key, xi, _):
            r = collect(ts, key, xi)  # r.actions are the applied (clipped) actions
            return jnp.swapaxes(r.obs, 0, 1), jnp.swapaxes(r.actions, 0, 1), {}

        return run

    return _in_domains(env, make_run, config.env_batching, batch_size)


def random_in_domains(env: Any, sigma: float, batch_size: int | None = None, env_batching: str = "auto") -> InDomains:
    """Episodes of Gaussian actions N(0, sigma^2 I) (``collectors.collect_random``) at given xi."""

    if not sigma > 0:
        raise ValueError(f"sigma must be > 0, got {sigma}")
    sigma = float(sigma)

    def act(_, obs, t, k):
        return sigma * jax.random.normal(k, (env.action_size,))

    return _in_domains(env, lambda size: collectors.make_controller_collect(env, act, size, env_batching),
                       env_batching, batch_size)


def box_reach_in_domains(env: Any, batch_size: int | None = None) -> InDomains:
    """findbox's reference episodes (``arm_collectors.collect_box_reach``) at given xi."""

    def in_domains(xi, key):
        xi = jnp.asarray(xi, jnp.float32)
        return arm.collect_reach(env, arm.box_reach_targets(env, xi), xi, key, batch_size)

    return in_domains
