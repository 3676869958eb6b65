"""Recorded episodes for the evaluations (docs/architecture.md, "Evaluation"): a pytree, a split and an .npz layout.

A ``TransitionDataset`` holds N episodes of T transitions each (all episodes have the same
length, as everywhere in this project), batch-major:

    obs      (N, T+1, obs_size)   states s_0 .. s_T
    actions  (N, T, action_size)  actions a_0 .. a_{T-1}; a_t takes s_t to s_{t+1}
    xi       (N, xi_size)         the episode's domain parameters (the identification target)
    weights  (N,)                 per-episode loss / average weights (default: ones)
    group    (N,) int or None     id of the xi setting an episode belongs to (e.g. one of the
                                  26 box locations of the real-world experiment), or None

.npz layout (``save_npz`` / ``load_npz``; any ``np.savez`` archive with these names works):

    obs             float (N, T+1, obs_size)   required
    actions         float (N, T, action_size)  required
    xi              float (N, xi_size)         required; shape (N,) is read as (N, 1)
    weights         float (N,)                 optional; >= 0, not all zero; default ones
    sequence_group  int   (N,)                 optional; integer ids of the xi settings

Other arrays in the archive are ignored. ``load_npz`` checks names, shapes (one N and one T
across arrays, obs one step longer than actions), dtypes and finiteness, and raises one
``ValueError`` saying what is wrong and what was expected. Archives are read with
``allow_pickle=False``: object arrays are refused, never unpickled.
"""
from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

REQUIRED_ARRAYS = ("obs", "actions", "xi")
OPTIONAL_ARRAYS = ("weights", "sequence_group")


class _Episodes:
    """What both episode layouts share: the episode axis, default weights, sizes and ``take``."""

    def __post_init__(self):
        if self.weights is None and hasattr(self.obs, "shape") and len(self.obs.shape) >= 1:
            object.__setattr__(self, "weights", np.ones(self.obs.shape[0], np.float32))

    @property
    def num_episodes(self) -> int:
        return int(self.obs.shape[0])

    @property
    def episode_length(self) -> int:
        return int(self.actions.shape[1])

    @property
    def obs_size(self) -> int:
        return int(self.obs.shape[2])

    @property
    def action_size(self) -> int:
        return int(self.actions.shape[2])

    @property
    def xi_size(self) -> int:
        return int(self.xi.shape[1])

    def take(self, index):
        """The episodes ``index`` (an integer array or a boolean mask over N)."""
        index = np.asarray(index)
        return self.replace(**{
            f.name: getattr(self, f.name)[index]
            for f in dataclasses.fields(self) if getattr(self, f.name) is not None
        })


@struct.dataclass
class TransitionDataset(_Episodes):
    """N equal-length episodes; see the module docstring for the shapes.

    ``weights=None`` is replaced by ones at construction. No validation happens here (the
    constructor also runs inside jax transformations); ``validate`` checks a dataset.
    """

    obs: jax.Array
    actions: jax.Array
    xi: jax.Array
    weights: jax.Array | None = None
    group: jax.Array | None = None


@struct.dataclass
class IndependentTransitions(_Episodes):
    """N "episodes" of T transitions that need not chain (s'_t is not s_{t+1}), e.g. Uniform.

    obs      (N, T, obs_size)     s_t
    actions  (N, T, action_size)  a_t
    next_obs (N, T, obs_size)     s'_t = env.step(s_t, a_t).obs
    xi       (N, xi_size)
    weights  (N,)                 default ones
    """

    obs: jax.Array
    actions: jax.Array
    next_obs: jax.Array
    xi: jax.Array
    weights: jax.Array | None = None
    group: jax.Array | None = None

    def observations(self) -> np.ndarray:
        """Every observation in order, (N, 2T, obs_size): s_0, s'_0, s_1, s'_1, ...

        The first n transitions hold the first 2n observations (for the Bayes posterior,
        which only needs where each alpha was observed)."""
        obs, nxt = np.asarray(self.obs), np.asarray(self.next_obs)
        return np.stack([obs, nxt], axis=2).reshape(obs.shape[0], -1, obs.shape[2])


def transition_arrays(data: TransitionDataset | IndependentTransitions):
    """(s, a, s') each (N, T, ...) for either layout (chained: s = obs[:, :-1], s' = obs[:, 1:]).

    Slices only, so it works on numpy arrays and inside jax transformations alike."""
    if isinstance(data, IndependentTransitions):
        return data.obs, data.actions, data.next_obs
    return data.obs[:, :-1], data.actions, data.obs[:, 1:]


def transitions_input(ds: TransitionDataset | IndependentTransitions) -> jax.Array:
    """Per-step features concat(s_t, a_t, s'_t - s_t): shape (N, T, 2*obs_size + action_size)."""
    s, a, s_next = (jnp.asarray(x) for x in transition_arrays(ds))
    return jnp.concatenate([s, a, s_next - s], axis=-1)


def group_weights(group) -> np.ndarray:
    """Weights correcting for unequal rollouts per xi setting (paper, real-world experiment).

    Episode i gets 1 / (number of episodes in its group), scaled so the weights have mean 1:
    every group then carries the same total weight. E.g. groups (0, 0, 0, 1) -> (2/3, 2/3, 2/3, 2).
    """
    group = np.asarray(group)
    if group.ndim != 1 or group.size == 0:
        raise ValueError(f"group ids must be a non-empty 1-d array, got shape {group.shape}")
    _, inverse, counts = np.unique(group, return_inverse=True, return_counts=True)
    raw = 1.0 / counts[inverse]
    return (raw * group.size / raw.sum()).astype(np.float32)


def split(
    ds: TransitionDataset, fraction: float, key: jax.Array, by_group: bool = False
) -> tuple[TransitionDataset, TransitionDataset]:
    """Random (train, held_out) split; ``fraction`` of the episodes go to train.

    ``by_group=True`` (needs ``ds.group``) assigns whole groups instead, ``fraction`` of the
    groups to train, so every held-out xi setting is unseen in training. The train count is
    ``round(fraction * units)`` clipped to [1, units - 1]: both sides are never empty (at
    least two episodes, or groups, are needed). Each side keeps the original episode order.
    """
    if not 0.0 < fraction < 1.0:
        raise ValueError(f"split fraction must be in (0, 1), got {fraction}")
    if by_group:
        if ds.group is None:
            raise ValueError("split by group needs group ids (sequence_group), the dataset has none")
        labels, unit_of_episode = np.unique(np.asarray(ds.group), return_inverse=True)
        units, what = labels.size, "groups"
    else:
        units, what = ds.num_episodes, "episodes"
        unit_of_episode = np.arange(units)
    if units < 2:
        raise ValueError(f"a train/held-out split needs at least 2 {what}, got {units}")
    n_train = int(min(max(round(fraction * units), 1), units - 1))
    order = np.asarray(jax.random.permutation(key, units))
    train_units = np.zeros(units, bool)
    train_units[order[:n_train]] = True
    in_train = train_units[unit_of_episode]
    return ds.take(in_train), ds.take(~in_train)


# --- validation and .npz I/O -------------------------------------------------------------


def _check_numeric(name: str, array: np.ndarray) -> None:
    if not (np.issubdtype(array.dtype, np.floating) or np.issubdtype(array.dtype, np.integer)):
        raise ValueError(f"array {name!r} must hold real numbers, got dtype {array.dtype}")
    if np.issubdtype(array.dtype, np.floating):
        bad = ~np.isfinite(array)
        if bad.any():
            first = tuple(int(i) for i in np.argwhere(bad)[0])
            raise ValueError(
                f"array {name!r} has {int(bad.sum())} non-finite value(s) (NaN or inf), first at index {first}"
            )


def _validate_arrays(arrays: dict[str, np.ndarray]) -> None:
    """The checks of ``load_npz`` on named numpy arrays (``group`` under ``sequence_group``)."""
    obs, actions, xi = arrays["obs"], arrays["actions"], arrays["xi"]
    if obs.ndim != 3 or min(obs.shape) < 1 or obs.shape[1] < 2:
        raise ValueError(
            f"array 'obs' has shape {obs.shape}; expected (N, T+1, obs_size) with N >= 1, T >= 1, obs_size >= 1"
        )
    n, t = obs.shape[0], obs.shape[1] - 1
    if actions.ndim != 3 or actions.shape[:2] != (n, t) or actions.shape[2] < 1:
        raise ValueError(
            f"array 'actions' has shape {actions.shape}; expected (N, T, action_size) = ({n}, {t}, action_size >= 1) "
            f"for 'obs' of shape {obs.shape} (N={n} episodes of T={t} steps; obs holds T+1 states)"
        )
    if xi.ndim != 2 or xi.shape[0] != n or xi.shape[1] < 1:
        raise ValueError(f"array 'xi' has shape {xi.shape}; expected (N, xi_size) = ({n}, xi_size >= 1) or ({n},)")
    for name in ("obs", "actions", "xi"):
        _check_numeric(name, arrays[name])
    weights = arrays.get("weights")
    if weights is not None:
        if weights.shape != (n,):
            raise ValueError(f"array 'weights' has shape {weights.shape}; expected (N,) = ({n},)")
        _check_numeric("weights", weights)
        if (weights < 0).any() or weights.sum() <= 0:
            raise ValueError("array 'weights' must be >= 0 with a positive sum")
    group = arrays.get("sequence_group")
    if group is not None:
        if group.shape != (n,):
            raise ValueError(f"array 'sequence_group' has shape {group.shape}; expected (N,) = ({n},)")
        if not np.issubdtype(group.dtype, np.integer):
            raise ValueError(f"array 'sequence_group' must hold integer ids, got dtype {group.dtype}")


def validate(ds: TransitionDataset | IndependentTransitions) -> None:
    """Raise ValueError if ``ds`` has inconsistent shapes, non-finite values or bad weights."""
    obs = np.asarray(ds.obs)
    if isinstance(ds, IndependentTransitions):
        next_obs = np.asarray(ds.next_obs)
        if next_obs.shape != obs.shape:
            raise ValueError(f"array 'next_obs' has shape {next_obs.shape}; expected that of 'obs', {obs.shape}")
        _check_numeric("next_obs", next_obs)
        # Then the checks of the chained layout, whose obs holds one more state.
        obs = np.concatenate([obs, next_obs[:, -1:]], axis=1)
    arrays = {"obs": obs, "actions": np.asarray(ds.actions), "xi": np.asarray(ds.xi),
              "weights": np.asarray(ds.weights)}
    if ds.group is not None:
        arrays["sequence_group"] = np.asarray(ds.group)
    _validate_arrays(arrays)


def save_npz(ds: TransitionDataset, path: str | os.PathLike) -> Path:
    """Write ``ds`` in the module's .npz layout (``sequence_group`` only if ``ds.group`` is set)."""
    validate(ds)
    path = Path(path)
    arrays = {"obs": np.asarray(ds.obs), "actions": np.asarray(ds.actions), "xi": np.asarray(ds.xi),
              "weights": np.asarray(ds.weights)}
    if ds.group is not None:
        arrays["sequence_group"] = np.asarray(ds.group)
    with open(path, "wb") as f:  # a file object: np.savez would append ".npz" to other names
        np.savez(f, **arrays)
    return path


def load_npz(path: str | os.PathLike) -> TransitionDataset:
    """Read and check an .npz archive in the module's layout.

    Raises FileNotFoundError for a missing file and ValueError for anything else wrong
    (not an .npz archive, a missing array, a shape, dtype or non-finite value), naming it.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such file: {path}")
    try:
        archive = np.load(path, allow_pickle=False)
    except Exception as error:  # BadZipFile, pickled data, truncated file, ...
        raise ValueError(f"{path} is not a readable .npz archive ({type(error).__name__}: {error})") from None
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise ValueError(f"{path} is a single .npy array, not an .npz archive of named arrays")
    with archive:
        names = set(archive.files)
        missing = [name for name in REQUIRED_ARRAYS if name not in names]
        if missing:
            raise ValueError(
                f"{path} lacks array(s) {', '.join(repr(m) for m in missing)}; required: {', '.join(REQUIRED_ARRAYS)} "
                f"(optional: {', '.join(OPTIONAL_ARRAYS)}); found: {', '.join(sorted(names)) or 'none'}"
            )
        arrays = {}
        for name in REQUIRED_ARRAYS + OPTIONAL_ARRAYS:
            if name in names:
                try:
                    arrays[name] = archive[name]
                except Exception as error:  # object arrays (allow_pickle=False), corrupt members
                    raise ValueError(f"array {name!r} in {path} cannot be read ({error})") from None
    if arrays["xi"].ndim == 1:
        arrays["xi"] = arrays["xi"][:, None]
    _validate_arrays(arrays)
    group = arrays.get("sequence_group")
    return TransitionDataset(
        obs=arrays["obs"].astype(np.float32),
        actions=arrays["actions"].astype(np.float32),
        xi=arrays["xi"].astype(np.float32),
        weights=arrays["weights"].astype(np.float32) if "weights" in arrays else None,
        group=None if group is None else group.astype(np.int64),
    )
