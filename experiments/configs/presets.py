"""Named training presets per environment: ``cpu`` (small, minutes on 2 cores), ``gpu``
(paper-scale, thousands of parallel episodes) and ``paper`` (the paper's stated settings,
sized like cpu or gpu by backend). ``auto`` picks cpu or gpu by backend."""
from __future__ import annotations

import dataclasses

import jax

from domcur_jax.ppo import PPOConfig
from domcur_jax.config import ModelConfig, TrainConfig

PRESET_NAMES = ("auto", "cpu", "gpu", "paper")
SIZES = ("cpu", "gpu")


@dataclasses.dataclass(frozen=True)
class Preset:
    name: str
    train: TrainConfig
    iterations: int
    description: str
    # Keyword overrides for ``envs.make`` (the experiment's environment set-up).
    env_overrides: dict = dataclasses.field(default_factory=dict)
    size: str = ""  # "cpu" or "gpu": what the run and its evaluation are sized for ("": the name)
    # What the preset was measured to do, by backend ("cpu" / "gpu"), each claim with its card
    # and date (benchmarks/RESULTS.md); a backend it has not been run on has no entry.
    measured: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.size:
            object.__setattr__(self, "size", self.name)
        if self.size not in SIZES:
            raise ValueError(f"preset {self.name!r}: size {self.size!r} is not one of {', '.join(SIZES)}")
        if unknown := set(self.measured) - set(SIZES):
            raise ValueError(f"preset {self.name!r}: measured on {sorted(unknown)}; allowed: {', '.join(SIZES)}")

    def start_note(self, backend: str) -> str:
        return start_note(self.name, self.measured, backend)


def start_note(preset_name: str, measured: dict, backend: str) -> str:
    """The line a run prints at start: what preset ``preset_name`` was measured to do on
    ``backend`` ("cpu", or any accelerator: "gpu"), or that it has not been run there."""
    kind = "cpu" if backend == "cpu" else "gpu"
    if kind in measured:
        return f"preset {preset_name}, as measured on a {kind.upper()}: {measured[kind]}"
    return (f"preset {preset_name} has not been run on a {kind.upper()} to a measured result: what it "
            f"gives here is not known (benchmarks/RESULTS.md)")


def backend_size() -> str:
    """The size ``auto`` and ``paper`` pick: cpu on a CPU backend, gpu otherwise."""
    return "cpu" if jax.default_backend() == "cpu" else "gpu"


def paper_config(train: TrainConfig) -> TrainConfig:
    """``train`` with every setting the paper states (Sec. III-IV, Algorithm 1) put back:
    pi(a|s) with white Gaussian exploration, Eq. 6 with disjoint context and targets (two
    episodes of one xi), 4 model epochs every iteration, a 25 000-episode model buffer and
    lambda = 1e4 with the control (and contact) cost, r_cur unbounded. The paper names a model-only
    curriculum in "the early phases" but not its length: ``train``'s, cut to the library
    defaults (20 model-only iterations, a 50-iteration clip ramp) where longer. Sizes,
    networks, learning rates, cost coefficients and the prediction head (not stated) stay
    ``train``'s."""
    defaults = TrainConfig()
    return dataclasses.replace(
        train, policy_input="state", ppo=dataclasses.replace(train.ppo, noise_exponent=0.0),
        model=dataclasses.replace(train.model, context="pair", causal_window=None),
        model_epochs=4, model_warmup_epochs=None, buffer_episodes=25_000, curiosity_lambda=1e4,
        model_random_fraction=0.0, r_cur_min=None, model_warmup=min(train.model_warmup, defaults.model_warmup),
        clip_ramp=min(train.clip_ramp, defaults.clip_ramp),
    )


def paper_preset(sized_like: Preset) -> Preset:
    """The ``paper`` preset: ``paper_config`` of ``sized_like``'s training settings."""
    return dataclasses.replace(
        sized_like, name="paper", size=sized_like.size, train=paper_config(sized_like.train), measured={},
        description=f"the paper's stated settings (pi(a|s), white noise, Eq. 6 pair loss, 4 model epochs, "
                    f"25 000-episode buffer, lambda 1e4) sized like the {sized_like.size} preset: "
                    f"{sized_like.train.num_envs} parallel episodes x {sized_like.iterations} iterations",
    )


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
            measured={
                "cpu": "domain curiosity entered all three spots in 100 / 89 / 100 / 95 % of evaluation "
                       "episodes, seeds 0-3 (2 cores, 2026-12-16); after a change of float rounding only, "
                       "seed 0 entered two of the three (2 cores, 2026-12-22)",
                "gpu": "all three spots in 0 / 100 / 0 / 100 % of evaluation episodes, seeds 0-3 "
                       "(NVIDIA H200, 2026-12-22)",
            },
        )
    return Preset(
        "gpu",
        TrainConfig(num_envs=4096, ppo=PPOConfig(entropy_coef=0.01, minibatches=16, noise_exponent=1.0), **common),
        iterations=900,
        description="GPU run: 4096 parallel episodes x 900 iterations (300 model-only)",
        measured={"gpu": "all three spots in 0 % of evaluation episodes, seed 0 (NVIDIA H100) and seed 1 "
                         "(NVIDIA H200), 2026-12-21: it does not yet do what the cpu preset does"},
    )


# Start pose of the findbox experiments: the hand pointing down at box height (0.1 m), just
# beside the box range at (0.28, -0.58), so that turning joint 1 sweeps it across the range
# (docs/tuning.md#findbox).
FINDBOX_START = {"q_init": (-1.121, 0.5382, 0.0, -2.0217, 0.0, 2.7772, 0.7854)}
FINDBOX_CONTACT_COST = 1e-2  # c_f per N of contact force


def _findbox(name: str) -> Preset:
    # The causal window-1 loss on the residual target (the motion the arm's controller does
    # not explain): a first box contact pays a fifth to a third of its surprise and free
    # motion next to nothing; with the pair loss a first contact paid ~0 (docs/tuning.md#findbox,
    # benchmarks/HISTORY.md#findbox-model-probe). The belief in the policy input and pink
    # exploration noise, as for spots. r_cur floored at 0: a belief update that worsens a
    # contact's prediction made touching the box a coin flip of +-1e6 (docs/tuning.md#findbox).
    model = ModelConfig(hidden=(128, 128), latent_size=8, learning_rate=1e-3, batch_pairs=32, prediction="mlp",
                        context="causal", causal_window=1, target="residual")
    # A PPO learning rate of 1e-4 and 270 iterations: at 3e-4 policies settled on their first
    # sweep and missed the boxes off it on some seeds (docs/tuning.md#findbox).
    common = dict(model=model, contact_cost_coef=FINDBOX_CONTACT_COST, control_cost_coef=1e-3,
                  random_action_std=2.5, policy_input="state_belief", model_warmup=20, model_epochs=8,
                  model_warmup_epochs=16, r_cur_min=0.0)
    if name == "cpu":
        return Preset(
            "cpu",
            TrainConfig(num_envs=32, clip_ramp=20, buffer_episodes=4000,
                        ppo=PPOConfig(minibatches=4, noise_exponent=1.0, learning_rate=1e-4), **common),
            iterations=270,
            description="small CPU run (32 episodes x 270 iterations, ~20 min on 2 cores; the paper's "
                        "scale needs a GPU)",
            env_overrides=FINDBOX_START,
            measured={
                "cpu": "the box touched in 86 % of evaluation episodes by this command's seed 0 (one side "
                       "face per episode, mostly), and in 100 % by seed 0 trained in a grid beside another "
                       "setting (2 cores, 2026-12-22; random actions touch it in about 10 %); at the PPO "
                       "learning rate 3e-4 this command's seed 0 touched it in 58 %",
            },
        )
    # The cpu preset x4 by the size rule (benchmarks/variants/findbox_gpu_rule.json): 4x the
    # episodes, buffer and PPO minibatches (8 episodes each), its 270 iterations and learning rate.
    cpu = _findbox("cpu")
    return Preset(
        "gpu",
        dataclasses.replace(cpu.train, num_envs=4 * cpu.train.num_envs, buffer_episodes=4 * cpu.train.buffer_episodes,
                            ppo=dataclasses.replace(cpu.train.ppo, minibatches=4 * cpu.train.ppo.minibatches),
                            model=dataclasses.replace(model, max_steps_per_pass=None)),
        iterations=cpu.iterations,
        description="GPU run: the cpu preset x4 (128 parallel episodes x 270 iterations)",
        env_overrides=FINDBOX_START,
        measured={
            "gpu": "the box touched in 100 / 99 / 100 / 99 % of evaluation episodes, seeds 0-3 in one "
                   "vmapped benchmarks.seed_sweep run with --deterministic (NVIDIA H100, 2026-12-22; random "
                   "actions about 10 %), median first contact at step 22 / 140 / 22 / 42; Tables I and II "
                   "not yet run on this policy (the preset before it, PPO learning rate 3e-4: Table I "
                   "0.033 m against random reach's 0.085 m)",
        },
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


def environments() -> tuple[str, ...]:
    """The environments with built-in presets (a scene's presets come from its file)."""
    return tuple(sorted(_BUILDERS))


def get(env_name: str, preset: str = "auto") -> Preset:
    """The preset ``preset`` of ``env_name``; unknown names raise ValueError."""
    if preset not in PRESET_NAMES:
        raise ValueError(f"unknown preset {preset!r}; allowed: {', '.join(PRESET_NAMES)}")
    if env_name not in _BUILDERS:
        raise ValueError(
            f"no presets for environment {env_name!r}; environments with presets: {', '.join(sorted(_BUILDERS))}"
        )
    if preset == "paper":
        return paper_preset(_BUILDERS[env_name](backend_size()))
    return _BUILDERS[env_name](backend_size() if preset == "auto" else preset)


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
