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
    # Keyword overrides for ``envs.make`` (the experiment's environment set-up).
    env_overrides: dict = dataclasses.field(default_factory=dict)


def _spots(name: str) -> Preset:
    # Causal window-1 loss, a long model-only warm-up with 8 model passes (2 after it),
    # the belief in the policy input and pink exploration noise after the warm-up: why
    # each, and what was measured, is in docs/tuning.md#spots.
    model = ModelConfig(hidden=(128, 128), latent_size=8, learning_rate=3e-3, context="causal", causal_window=1)
    common = dict(model=model, model_warmup=300, clip_ramp=60, model_epochs=2, model_warmup_epochs=8,
                  policy_input="state_belief")
    if name == "cpu":
        return Preset(
            "cpu",
            TrainConfig(num_envs=256, ppo=PPOConfig(entropy_coef=0.01, noise_exponent=1.0), **common),
            iterations=900,
            description="small CPU run: 256 parallel episodes x 900 iterations (300 model-only)",
        )
    return Preset(
        "gpu",
        TrainConfig(num_envs=4096, ppo=PPOConfig(entropy_coef=0.01, minibatches=16, noise_exponent=1.0), **common),
        iterations=900,
        description="GPU run: 4096 parallel episodes x 900 iterations (300 model-only; not run on a GPU yet)",
    )


# Start pose of the findbox experiments: the hand pointing down 0.1 m above the box's
# top face height, at the near edge of the box range (tool centre point (0.40, 0, 0.30),
# found by inverse kinematics of joints 2, 4, 6 from the ready pose). From Franka's ready
# pose (TCP at z = 0.49) a random policy touched the box in 1 % of episodes and the first
# GPU domain-curiosity run never found it: it learned to bang the arm on the table.
FINDBOX_SEARCH_START = {"q_init": (0.0, -0.4186, 0.0, -2.5788, 0.0, 2.1601, 0.7854)}


def _findbox(name: str) -> Preset:
    # The box shows only through contact, so the contact penalty is kept small next to the
    # curiosity term (c_f = 1e-3 per N); control cost as in the library default. The BKF's
    # latent is small (xi is 2-D). 50 Hz, 250-step episodes: a CPU iteration of 16 episodes
    # is 4000 MJX control steps, so the CPU preset is a smoke-scale run only.
    model = ModelConfig(hidden=(128, 128), latent_size=4, learning_rate=1e-3, batch_pairs=32)
    # The random collector's sigma is the initial policy's (0.5 x action_limit = 2.5 rad/s²).
    common = dict(model=model, contact_cost_coef=1e-2, control_cost_coef=1e-3, random_action_std=2.5)
    if name == "cpu":
        return Preset(
            "cpu",
            TrainConfig(num_envs=32, model_warmup=20, clip_ramp=20, model_epochs=4, buffer_episodes=4000,
                        ppo=PPOConfig(minibatches=4), **common),
            iterations=150,
            description="SMALL CPU run (32 episodes x 150 iterations, ~11 min on 2 cores; far from "
                        "the paper's scale: use a GPU for that)",
            env_overrides=FINDBOX_SEARCH_START,
        )
    return Preset(
        "gpu",
        TrainConfig(num_envs=2048, model_warmup=20, clip_ramp=30, model_epochs=4,
                    ppo=PPOConfig(minibatches=8, entropy_coef=0.0),
                    **{**common, "model": dataclasses.replace(model, batch_pairs=128)}),
        # Measured on an H100 (2026-12-13, after the applied-action fix in train.py):
        # 120 iterations -> box touched in 54 % of evaluation episodes (316 s of training),
        # 200 iterations -> 68 % (488 s; 8.5 min wall with compile and evaluation). The
        # random policy touches it in 2 %. The target is 80 %; not reached yet.
        # Seed-dependent: seed 1 (H200, same preset) touched it in 0 % of episodes.
        iterations=200,
        description="GPU run: 2048 parallel episodes x 200 iterations",
        env_overrides=FINDBOX_SEARCH_START,
    )


def _fetchslide(name: str) -> Preset:
    # 50-step episodes of a 12-d state; friction shows only while the puck slides, so the
    # model needs pushes: the initial policy std is large (0.5 of the unit action range).
    model = ModelConfig(hidden=(128, 128), latent_size=4, learning_rate=1e-3, batch_pairs=32)
    common = dict(model=model, control_cost_coef=1e-2, contact_cost_coef=0.0, random_action_std=0.5)
    if name == "cpu":
        return Preset(
            "cpu",
            TrainConfig(num_envs=32, model_warmup=10, clip_ramp=10, model_epochs=4, buffer_episodes=4000,
                        **common),
            iterations=60,
            description="SMALL CPU run (32 episodes x 60 iterations; a smoke test of the whole "
                        "pipeline, not the paper's result: use a GPU for that)",
        )
    return Preset(
        "gpu",
        TrainConfig(num_envs=4096, model_warmup=20, clip_ramp=30, model_epochs=4,
                    ppo=PPOConfig(minibatches=8),
                    **{**common, "model": dataclasses.replace(model, batch_pairs=128)}),
        iterations=200,
        description="GPU run: 4096 parallel episodes x 200 iterations",
    )


_BUILDERS = {"spots": _spots, "findbox": _findbox, "fetchslide": _fetchslide}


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


def with_overrides(preset: Preset, overrides: dict) -> tuple[TrainConfig, int]:
    """(TrainConfig, iterations) of ``preset`` with ``overrides`` applied: TrainConfig
    fields, nested ``"model"`` / ``"ppo"`` dicts for ModelConfig / PPOConfig fields, and
    ``"iterations"`` for the run length. Unknown fields raise TypeError, bad values
    ValueError (from the config's own checks)."""
    overrides = dict(overrides)
    iterations = overrides.pop("iterations", preset.iterations)
    base = preset.train
    config = dataclasses.replace(
        base,
        model=dataclasses.replace(base.model, **overrides.pop("model", {})),
        ppo=dataclasses.replace(base.ppo, **overrides.pop("ppo", {})),
        **overrides,
    )
    return config, iterations
