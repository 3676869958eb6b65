"""Reading an ``experiments.run`` directory: the TrainConfig its config.json records and the
policy its checkpoints hold.

A run directory has a config.json; a directory of several seeds' runs trained together has
a seeds.json and one run directory per seed (``seed<s>``). ``read_run`` checks a directory
without loading anything (bad input becomes one UsageError); ``load_policy`` restores its
latest TrainState.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import jax

import envs
from domcur_jax import checkpoint
from domcur_jax.config import ModelConfig, TrainConfig
from domcur_jax.ppo import PPOConfig
from domcur_jax.train import TrainState, buffer_capacity, make_train
from experiments.cli import UsageError

CONFIG_FILE = "config.json"
SEEDS_FILE = "seeds.json"  # marks a directory of per-seed runs trained together


def is_run_dir(path: Path) -> bool:
    return (path / CONFIG_FILE).is_file()


def is_seeds_dir(path: Path) -> bool:
    return (path / SEEDS_FILE).is_file()


@dataclasses.dataclass
class TrainedRun:
    """One run directory's policy: where it lives, what it trained, and, once restored, its state."""

    method: str
    path: Path
    config: TrainConfig
    record: dict | None = None  # the run's config.json, once read
    ts: TrainState | None = None  # once loaded (load_policy)


def _json_normal(x: Any) -> Any:
    return json.loads(json.dumps(x))


def train_config_from_record(record: dict) -> TrainConfig:
    """Rebuild the TrainConfig that experiments.run saved (``config.json["train"]``)."""
    tuples = lambda d: {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}  # noqa: E731
    record = dict(record)
    ppo = PPOConfig(**tuples(record.pop("ppo")))
    model = ModelConfig(**tuples(record.pop("model")))
    return TrainConfig(ppo=ppo, model=model, **tuples(record))


def read_record(path: Path, flag: str = "--runs") -> dict:
    """A run directory's config.json (with at least env and method); bad input is a UsageError
    whose message starts with ``flag path``."""
    config_path = path / CONFIG_FILE
    if not config_path.is_file():
        if is_seeds_dir(path):
            raise UsageError(f"{flag} {path} holds several seeds' runs; give one of them, e.g. {path / 'seed0'}")
        raise UsageError(f"{flag} {path}: not a run directory (no config.json)")
    try:
        saved = json.loads(config_path.read_text())
        saved["env"], saved["method"]
    except (ValueError, KeyError, TypeError) as error:
        raise UsageError(f"{flag} {path}: unreadable config.json ({type(error).__name__}: {error})") from None
    return saved


def read_run(path: Path, env_name: str, env_overrides: dict, allowed_methods: tuple[str, ...],
             flag: str = "--runs") -> TrainedRun:
    """Check a run directory (config.json, env, method, env set-up, a checkpoint); load nothing.
    ``TrainedRun.record`` is its config.json."""
    saved = read_record(path, flag)
    run_env, method = saved["env"], saved["method"]
    if run_env != env_name:
        raise UsageError(f"{flag} {path} is a {run_env!r} run, but --env is {env_name!r}")
    if method not in allowed_methods:
        raise UsageError(f"{flag} {path} trained method {method!r}; for {env_name} the evaluated policies are: "
                         f"{', '.join(allowed_methods)}")
    overrides = saved.get("env_overrides", {})
    if _json_normal(overrides) != _json_normal(env_overrides):
        raise UsageError(f"{flag} {path} was trained with env overrides {_json_normal(overrides)}, this evaluation "
                         f"uses {_json_normal(env_overrides)} (the preset's)")
    try:
        config = train_config_from_record(saved["train"])
    except (KeyError, TypeError, ValueError) as error:
        raise UsageError(f"{flag} {path}: config.json's train section does not fit this version ({error})") from None
    if checkpoint.trained_state_dir(path) is None:
        raise UsageError(f"{flag} {path}: no checkpoint in {path / 'checkpoints'} (nor a policy export in {path / 'policy'})")
    return TrainedRun(method=method, path=path, config=config, record=saved)


def load_policy(run: TrainedRun, env_name: str, env_overrides: dict) -> TrainedRun:
    """Restore the run's latest TrainState into ``run.ts`` (raises domcur_jax.checkpoint.CheckpointError)."""
    env = envs.make(env_name, **env_overrides)
    ckpt_dir = checkpoint.trained_state_dir(run.path)  # full checkpoints, or else the lean policy export
    step = checkpoint.latest_step(ckpt_dir)
    capacity = checkpoint.buffer_episodes(ckpt_dir, step) or buffer_capacity(env, run.config)[0]
    init_fn, _ = make_train(env, run.config, buffer_episodes=capacity)
    run.ts = checkpoint.restore(ckpt_dir, init_fn(jax.random.PRNGKey(0)))
    return run

