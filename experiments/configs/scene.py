"""Presets of scene environments (``--env scene --scene FILE.toml``).

A scene's preset is a small generic base (``base_preset``), with the scene file's
``[presets.cpu]`` / ``[presets.gpu]`` table applied on top (TrainConfig fields, nested
``model`` / ``ppo`` tables, ``iterations``; ``experiments.configs.presets.with_overrides``).
The file's ``[evaluate.cpu]`` / ``[evaluate.gpu]`` tables are sizes for experiments.evaluate
(``evaluation_overrides``). ``preset_for`` is what the command-line tools call for any env.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import envs
from domcur_jax.ppo import PPOConfig
from domcur_jax.config import ModelConfig, TrainConfig
from envs.scene_spec import SceneError, read_toml
from experiments.configs import presets
from experiments.configs.presets import PRESET_NAMES, Preset

SCENE_ENV = "scene"


def base_preset(name: str) -> Preset:
    """The generic scene preset before the file's overrides: a small BKF, the random collector's
    sigma at half the unit action range, no contact penalty unless the file sets one."""
    model = ModelConfig(hidden=(64, 64), latent_size=4, learning_rate=1e-3, batch_pairs=16)
    common = dict(model=model, control_cost_coef=1e-2, contact_cost_coef=0.0, random_action_std=0.5)
    if name == "cpu":
        return Preset("cpu", TrainConfig(num_envs=32, model_warmup=20, clip_ramp=20, model_epochs=4,
                                         buffer_episodes=4000, **common),
                      iterations=100, description="small CPU run: 32 parallel episodes x 100 iterations")
    return Preset("gpu", TrainConfig(num_envs=2048, model_warmup=20, clip_ramp=30, model_epochs=4,
                                     ppo=PPOConfig(minibatches=8), **common),
                  iterations=200, description="GPU run: 2048 parallel episodes x 200 iterations")


def _resolve_size(preset: str) -> str:
    """The file's preset table a preset name reads: cpu or gpu (``paper`` and ``auto`` by backend)."""
    if preset not in PRESET_NAMES:
        raise ValueError(f"unknown preset {preset!r}; allowed: {', '.join(PRESET_NAMES)}")
    return presets.backend_size() if preset in ("auto", "paper") else preset


def _table(raw: dict, section: str, name: str, path: Path) -> dict:
    tables = raw.get(section, {})
    if not isinstance(tables, dict) or not all(isinstance(v, dict) for v in tables.values()):
        raise SceneError(f"scene: {path}: [{section}] holds one table per preset ([{section}.cpu], [{section}.gpu])")
    unknown = sorted(set(tables) - {"cpu", "gpu"})
    if unknown:
        raise SceneError(f"scene: {path}: unknown preset(s) {', '.join(unknown)} in [{section}]; allowed: cpu, gpu")
    return dict(tables.get(name, {}))


def get(scene_path: str | Path, preset: str = "auto") -> Preset:
    """The preset of the scene file ``scene_path``; its environment is built once, so a bad
    scene raises here (SceneError / ValueError, one line)."""
    path = Path(scene_path).resolve()
    name = _resolve_size(preset)
    raw = read_toml(path)
    envs.make(SCENE_ENV, scene=path)  # validates the scene against its MJCF
    overrides = _tuples(_table(raw, "presets", name, path))
    description = overrides.pop("description", None)
    base = base_preset(name)
    try:
        train, iterations = presets.with_overrides(base, overrides)
    except (TypeError, ValueError) as error:
        raise SceneError(f"scene: {path}: [presets.{name}]: {error}") from None
    if not isinstance(iterations, int) or isinstance(iterations, bool) or iterations < 1:
        raise SceneError(f"scene: {path}: [presets.{name}] iterations must be a positive integer, got {iterations!r}")
    sized = dataclasses.replace(
        base, train=train, iterations=iterations, env_overrides={"scene": str(path)},
        description=description or f"{name} preset of {path.name}: {train.num_envs} parallel episodes x "
                                   f"{iterations} iterations",
    )
    return presets.paper_preset(sized) if preset == "paper" else sized


def _tuples(table: dict) -> dict:
    """TOML arrays as tuples (the config dataclasses are hashable)."""
    return {k: _tuples(v) if isinstance(v, dict) else tuple(v) if isinstance(v, list) else v
            for k, v in table.items()}


def evaluation_overrides(scene_path: str | Path, preset: str) -> dict:
    """The scene file's ``[evaluate.<preset>]`` table (EvalSettings fields), {} if none."""
    path = Path(scene_path).resolve()
    return _table(read_toml(path), "evaluate", _resolve_size(preset), path)


def preset_for(env_name: str, preset: str, scene: str | Path | None) -> Preset:
    """``presets.get`` for the built-in environments, ``get(scene)`` for the scene env;
    ValueError (one line) when ``scene`` is missing or given to another env."""
    if env_name == SCENE_ENV:
        if scene is None:
            raise ValueError("--env scene needs --scene FILE.toml (docs/scene.md)")
        return get(scene, preset)
    if scene is not None:
        raise ValueError(f"--scene is only for --env scene (got --env {env_name})")
    return presets.get(env_name, preset)
