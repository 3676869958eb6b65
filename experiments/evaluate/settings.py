"""Sizes of an evaluation (``EvalSettings``, per env and preset) and what it measures (``Protocol``).

The spots cpu preset: 500-step episodes (the Bayes figure needs n = 500), of which the sequence
models see the first 60 transitions (the tables need 50; an LSTM update costs ~T); what it costs
on 2 CPU cores is in docs/usage.md ("The paper's evaluation"). The gpu preset has
more episodes and larger batches; the LSTMs are sequential in T, so a GPU mostly buys the
batch. fetchslide and findbox are smoke-sized on the cpu preset: use a GPU for their tables.
What the sizes cost and give: benchmarks/HISTORY.md, "The paper's evaluation on spots".
"""
from __future__ import annotations

import dataclasses

from domcur_jax.evaluation import bayes_spots
from experiments.cli import UsageError
from experiments.configs import scene as scene_presets

TRAIN_FRACTION = 0.8  # of each collector's episodes train the models; the rest are held out
PREDICTION_AFTER = 50  # the paper's n: collector transitions observed before the Table II error
XI_ERROR_AFTER = {"spots": 50, "fetchslide": 50, "findbox": 200, "scene": 50}  # samples before the Table I xi error
DIMS_LABELS = {"spots": "x, y and alpha", "fetchslide": "the puck's position and velocity",
               "findbox": "the joint positions and velocities"}  # Table II's scored state dimensions
PAPER_ENV_NAMES = {"spots": "SpotsAndHoneypots", "fetchslide": "FetchSlide", "findbox": "PandaFindBox",
                   "scene": "Scene"}


@dataclasses.dataclass(frozen=True)
class EvalSettings:
    """Sizes of one evaluation."""

    episodes: int  # per collector and seed
    seeds: int
    episode_length: int  # steps per collected episode
    sequence_steps: int  # the first transitions of each episode the sequence models see
    identifier_steps: int  # updates of each xi identifier
    next_state_steps: int  # updates of each next-state model
    batch_size: int  # episodes per update
    identifier_lr: float = 3e-3
    next_state_lr: float = 1e-3
    identifier_noise: float = 0.0  # IdentifierConfig.input_noise (normalised units)
    identifier_batch_size: int | None = None  # episodes per identifier update (None: batch_size)
    identifier_patience: int | None = None  # validation checks without improvement before stopping (None: never)
    next_state_patience: int | None = None
    eval_every: int = 100  # updates between validation checks
    min_rel_improvement: float = 0.0  # of the validation loss, for a check to count as an improvement
    lr_decays: int = 0  # plateaus met by a smaller learning rate before stopping
    lr_decay_factor: float = 0.3  # of the learning rate at each of them
    next_state_lstm_size: int | None = None  # the next-state model's sizes (None: its config's default)
    next_state_post_hidden: tuple[int, ...] | None = None
    prediction_after: int = PREDICTION_AFTER  # Table II: collector transitions observed before the error
    first_seed: int = 0  # the evaluation seeds are first_seed .. first_seed + seeds - 1

    def seed_numbers(self) -> range:
        """The evaluation seeds this evaluation runs (their data and evaluators' keys)."""
        return range(self.first_seed, self.first_seed + self.seeds)

    def next_state_sizes(self) -> dict:
        """The next-state model's size fields that this evaluation sets."""
        sizes = {"lstm_size": self.next_state_lstm_size, "post_hidden": self.next_state_post_hidden}
        return {k: v for k, v in sizes.items() if v is not None}


def default_settings(env_name: str, preset: str) -> EvalSettings:
    gpu = preset == "gpu"
    if env_name == "spots":
        # Table II's context model needs this width to use its context at all (docs/paper.md, deviations).
        sizes = dict(next_state_lstm_size=64, next_state_post_hidden=(256, 256, 256))
        if gpu:
            return EvalSettings(episodes=8000, seeds=3, episode_length=500, sequence_steps=100,
                                identifier_steps=3000, next_state_steps=2000, batch_size=256, **sizes)
        return EvalSettings(episodes=16000, seeds=2, episode_length=500, sequence_steps=60,
                            identifier_steps=8000, next_state_steps=6000, batch_size=64,
                            identifier_patience=3, next_state_patience=2, eval_every=200,
                            min_rel_improvement=0.005, lr_decays=2, **sizes)
    if env_name == "fetchslide":
        # The paper regularises the friction identifier with small Gaussian noise on the state
        # (variance 4e-4); here 0.02 std on the normalised inputs.
        if gpu:
            return EvalSettings(episodes=8000, seeds=3, episode_length=50, sequence_steps=50,
                                identifier_steps=3000, next_state_steps=2000, batch_size=256, identifier_noise=0.02)
        return EvalSettings(episodes=64, seeds=2, episode_length=50, sequence_steps=50,
                            identifier_steps=300, next_state_steps=300, batch_size=32, identifier_noise=0.02)
    # findbox: the identifier stops on its validation plateau (3 checks without a 0.5 % gain,
    # after two learning-rate cuts), so a budget large enough to converge costs no overfitting.
    stopping = dict(identifier_patience=3, eval_every=100, min_rel_improvement=0.005, lr_decays=2)
    if gpu:
        return EvalSettings(episodes=4000, seeds=3, episode_length=250, sequence_steps=250,
                            identifier_steps=3000, next_state_steps=2000, batch_size=256, **stopping)
    return EvalSettings(episodes=16, seeds=2, episode_length=250, sequence_steps=250,
                        identifier_steps=200, next_state_steps=200, batch_size=16, **stopping)


def scene_settings(scene: str, preset: str, episode_length: int) -> EvalSettings:
    """Sizes for a scene env: a generic base (episodes of the scene's length, the sequence
    models on the first 100 transitions) with the scene file's [evaluate.<preset>] applied.
    Raises UsageError for fields EvalSettings does not have."""
    if preset == "gpu":
        base = EvalSettings(episodes=4000, seeds=3, episode_length=episode_length,
                            sequence_steps=min(100, episode_length), identifier_steps=3000, next_state_steps=2000,
                            batch_size=256)
    else:
        base = EvalSettings(episodes=512, seeds=2, episode_length=episode_length,
                            sequence_steps=min(100, episode_length), identifier_steps=1000, next_state_steps=500,
                            batch_size=64)
    overrides = scene_presets.evaluation_overrides(scene, preset)
    try:
        return dataclasses.replace(base, **overrides)
    except TypeError as error:
        raise UsageError(f"{scene}: [evaluate.{preset}]: {error}") from None


@dataclasses.dataclass(frozen=True)
class Protocol:
    """What every seed of one evaluation measures, and on which data."""

    env_name: str
    collectors: tuple[str, ...]  # in table order
    reference: str  # the collector whose transitions, drawn in each episode's domain, Table II predicts
    settings: EvalSettings
    xi_after: int  # Table I: xi error after this many samples
    pred_after: int  # Table II: next-state error after this many of the collector's transitions
    dims: tuple[int, ...] | None  # state dimensions Table II scores (None: all)
    dims_label: str  # what they are, in words
    bayes_ns: tuple[int, ...]  # spots: n of the Bayes log-likelihoods; empty elsewhere


def make_protocol(env_name: str, collectors: list[str], reference: str, settings: EvalSettings) -> Protocol:
    dims, dims_label = None, DIMS_LABELS.get(env_name, "every state dimension")
    if env_name == "fetchslide":  # the paper: friction moves only the puck
        from envs import fetch_slide  # imports mujoco, which reads MUJOCO_GL: not at a tool's start

        dims = tuple(range(12))[fetch_slide.PUCK_POS] + tuple(range(12))[fetch_slide.PUCK_VEL]
    bayes_ns: tuple[int, ...] = ()
    if env_name == "spots":
        bayes_ns = tuple(n for n in bayes_spots.DEFAULT_NS if n <= settings.episode_length)
    return Protocol(
        env_name=env_name, collectors=tuple(collectors), reference=reference, settings=settings,
        xi_after=min(XI_ERROR_AFTER[env_name], settings.sequence_steps),
        pred_after=min(settings.prediction_after, settings.sequence_steps), dims=dims, dims_label=dims_label,
        bayes_ns=bayes_ns,
    )
