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
    # Tuned on the 2-core CPU (see the issue notes): a faster model (lr 3e-3, 8 warm-up passes)
    # than the library defaults, and a small entropy bonus.
    # Why the causal context with a one-belief window, the long model-only warm-up and the
    # belief in the policy input (measured 2026-12-13/14, seed 0, 2 cores): from
    # random-walk data the pair context learned the spots very slowly (~0.5 % of a first
    # spot entry's error explained after 150 model-only iterations), and the causal
    # context with every past belief only to 7-12 % after 300, because most of the beliefs
    # it scores an in-spot target with predate the spot's entry. Scoring each target with
    # the latest belief only (causal_window=1) reached 59-77 % in 300 iterations (and made
    # train_step ~1.4x faster), so the policy starts with every spot worth about the same.
    # With the belief in its input the policy can tell which spots it has measured.
    # Outcome of the default command (code of 2026-12-14): spots [1, 1, 0], honeypot 0 %
    # of steps, 5 min 14 s; the same maths before a reordering of the loss's float
    # operations gave [1, 0.6, 0.98], honeypot 10 %. So the third spot is now a PPO
    # exploration problem, not a model one: when PPO starts, the spot it will never
    # visit is worth as much as the others (first-entry r_cur ~2 of an error of 2.5),
    # but within 25 iterations the policy's mean saturates past the action clip on a
    # two-spot route that ends parked in a corner, and it never returns. Continuing from
    # one warm-up (benchmarks/RESULTS.md) with a policy mean bound (ppo.mean_bound_coef
    # 1 or 10), entropy 0.03-0.05, PPO lr 1e-4, a 200-iteration clip ramp, 512 envs, or a
    # quarter of random pairs for the model (model_random_fraction=0.25, which keeps the
    # unvisited spot's value at ~1.9 to the end) all still ended on two spots (all three
    # in <= 6 % of episodes), so none of these is on here. Nor did (2026-12-16) a
    # state-only policy input (one seed [1, 1, 1] under vmap, the same seed unbatched
    # [0, 0, 1]), gamma 0.9, a 10x lower PPO learning rate or pink noise from iteration 0: the
    # policy leaves all but one or two spots within 25-50 PPO iterations because a small
    # bias of the action mean moves every 100-step episode by metres, and staying inside
    # the first spot found keeps paying r_cur (benchmarks/RESULTS.md).
    # Hidden layers (128, 128) instead of (64, 64) (2026-12-16, CPU): the larger model pays
    # less for hovering in a spot (1.1 instead of 2.9 over 76 steps, model-only probe).
    # With 8 model passes per iteration throughout it entered all three spots with seed 0
    # (100 % of episodes) but not seed 1 (31 %), at ~24,000 env-steps/s.
    # Now (2026-12-16, later): 8 passes only in the model-only warm-up, then 2
    # (model_warmup_epochs=8, model_epochs=2: the PPO-phase train_step ~2.2x faster), and
    # pink exploration noise (noise_exponent=1) from the end of the warm-up on; the warm-up
    # itself stays white (domcur_jax.train). Seeds 0-3 with `python -m experiments.run
    # --env spots --seed s`: all three spots in 100 %, 100 %, 100 %, 51 % of evaluation
    # episodes (seed 3 entered spot 0 in half of them), honeypot 0.5-8.5 % of steps, 7.5-8
    # min each. The same with white noise: 0 %, 99 %, 0 %, 0 % (one spot never found, the
    # collapse above). The pink noise's excursions keep the policy finding the spot its
    # route would leave out; not every seed, so the result is still seed-dependent.
    # Since the warm-up updates only the model (520e9fb; before, the zero-clip PPO of the
    # warm-up still moved the policy's std through the entropy bonus and trained the
    # value net), the same four seeds give 0.53, 1.00, 1.00, 0.91 (seed 0 enters spot 1
    # in 53 % of episodes), honeypot 0.04-7 % of steps, 6.5 min each: again three in four.
    # Continued to 900 iterations (their checkpoints resumed; nothing in train_step depends
    # on the run's length) the four seeds gave 1.00, 0.89, 1.00, 0.95 (honeypot 0.1-5 %),
    # curiosity still 99 % in the honeypot: the policies that half-enter a spot at 700 go on
    # to enter it. So the preset runs 900 iterations (~8 min on 2 cores).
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
