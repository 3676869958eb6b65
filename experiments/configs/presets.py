"""Named training presets per environment: ``cpu`` (small, minutes on 2 cores) and
``gpu`` (paper-scale, thousands of parallel episodes). ``auto`` picks by backend."""
from __future__ import annotations

import dataclasses

import jax

from domcur_jax.ppo import PPOConfig
from domcur_jax.train import ModelConfig, TrainConfig

PRESET_NAMES = ("auto", "cpu", "gpu")


@dataclasses.dataclass(frozen=True)
class Preset:
    name: str
    train: TrainConfig
    iterations: int
    description: str
    eval_episodes: int = 100


def _spots(name: str) -> Preset:
    # Tuned on the 2-core CPU (see the issue notes): a faster model (lr 3e-3, 8 passes)
    # than the library defaults, and a small entropy bonus.
    model = ModelConfig(hidden=(64, 64), latent_size=8, learning_rate=3e-3)
    common = dict(model=model, model_warmup=60, clip_ramp=60, model_epochs=8)
    if name == "cpu":
        return Preset(
            "cpu",
            TrainConfig(num_envs=256, ppo=PPOConfig(entropy_coef=0.01), **common),
            iterations=600,
            description="small CPU run: 256 parallel episodes x 600 iterations",
        )
    return Preset(
        "gpu",
        TrainConfig(num_envs=4096, ppo=PPOConfig(entropy_coef=0.01, minibatches=16), **common),
        iterations=600,
        description="GPU run: 4096 parallel episodes x 600 iterations",
    )


_BUILDERS = {"spots": _spots}


def available(env_name: str) -> tuple[str, ...]:
    return PRESET_NAMES if env_name in _BUILDERS else ()


def get(env_name: str, preset: str = "auto") -> Preset:
    """The preset ``preset`` of ``env_name``; unknown names raise ValueError."""
    if preset not in PRESET_NAMES:
        raise ValueError(f"unknown preset {preset!r}; allowed: {', '.join(PRESET_NAMES)}")
    if env_name not in _BUILDERS:
        raise ValueError(
            f"no presets for environment {env_name!r}; environments with presets: {', '.join(sorted(_BUILDERS))}"
        )
    if preset == "auto":
        preset = "cpu" if jax.default_backend() == "cpu" else "gpu"
    return _BUILDERS[env_name](preset)
