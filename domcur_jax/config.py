"""Typed configuration of a training run: ``TrainConfig`` (with ``ppo.PPOConfig`` and
``bkf.ModelConfig`` inside, each checking its own fields when it is built; ``TrainConfig``
checks its own and how they relate), and what follows from it."""
from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from domcur_jax import batching, bkf, ppo, rewards
from domcur_jax.bkf import ModelConfig
from domcur_jax.checks import check_one_of, check_positive_ints

METHODS = tuple(rewards.METHODS)
POLICY_INPUTS = ("state", "state_belief")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    method: str = "domain_curiosity"
    num_envs: int = 256
    ppo: ppo.PPOConfig = ppo.PPOConfig()
    model: ModelConfig = ModelConfig()
    curiosity_lambda: float = 1e4  # lambda of the domain-curiosity / curiosity term
    control_cost_coef: float = 1e-3  # c
    contact_cost_coef: float = 1.0  # c_f
    # Lower bound of a step's r_cur = eps_pre - eps_post in the reward (None: unbounded, the
    # paper's). A belief update that makes the model's prediction worse is model error, not
    # information; on findbox such steps made touching the box a coin flip of +-1e6
    # (docs/tuning.md#findbox). 0 pays only for errors the update explains.
    r_cur_min: float | None = None
    model_warmup: int = 20  # iterations with only model updates (no policy or value update)
    clip_ramp: int = 50  # iterations over which the clip goes from 0 to ppo.clip
    model_epochs: int = 4
    # Passes per iteration during the model-only warm-up (None: model_epochs). The warm-up
    # has no PPO cost, so extra passes there are cheap, and the model starts the policy
    # phase having learned more from the random-walk data.
    model_warmup_epochs: int | None = None
    # Fraction of each iteration's episode pairs that act with the random collector's
    # Gaussian actions (random_action_std) instead of the policy. Those episodes go into
    # the model buffer only: no PPO update, no policy statistics, no reported return. So
    # the model keeps seeing every region the policy has stopped visiting (on spots an
    # abandoned spot's r_cur turned negative as the model forgot it). 0 (the default) is
    # Algorithm 1 exactly; anything else departs from it.
    model_random_fraction: float = 0.0
    buffer_episodes: int = 25_000
    random_action_std: float = 10.0  # the random collector's sigma, in env action units
    policy_input: str = "state"
    env_batching: str = "auto"
    env_batching_chunk: int = 8
    reward_normalization: bool = True

    def __post_init__(self) -> None:
        rewards.method(self.method)  # an unknown method raises ValueError
        check_one_of("policy_input", self.policy_input, POLICY_INPUTS)
        check_one_of("env_batching", self.env_batching, batching.BATCHING_MODES)
        check_positive_ints({"num_envs": self.num_envs, "model_epochs": self.model_epochs,
                             "buffer_episodes": self.buffer_episodes, "env_batching_chunk": self.env_batching_chunk})
        check_positive_ints({"model_warmup_epochs": self.model_warmup_epochs}, optional=True)
        for name, value in {"model_warmup": self.model_warmup, "clip_ramp": self.clip_ramp}.items():
            if not isinstance(value, int) or value < 0:
                raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
        if not 0.0 <= self.model_random_fraction < 1.0:
            raise ValueError(
                f"model_random_fraction must be in [0, 1), got {self.model_random_fraction!r}"
            )
        if self.r_cur_min is not None and not math.isfinite(self.r_cur_min):
            raise ValueError(f"r_cur_min must be a finite number or None (no bound), got {self.r_cur_min!r}")
        if self.random_action_std <= 0:
            raise ValueError(f"random_action_std must be > 0, got {self.random_action_std!r}")
        if self.num_envs % 2:
            raise ValueError(
                f"num_envs must be even (episodes come in pairs sharing xi), got {self.num_envs}"
            )
        # Relations between fields (ppo and model check their own in their __post_init__).
        if self.method != "random" and self.model_random_pairs >= self.num_envs // 2:
            raise ValueError(
                f"model_random_fraction {self.model_random_fraction} leaves no episode pair to the policy "
                f"at num_envs={self.num_envs}"
            )
        if self.buffer_episodes < self.num_envs:
            raise ValueError(
                f"buffer_episodes ({self.buffer_episodes}) must be >= num_envs ({self.num_envs})"
            )

    @property
    def reward_weights(self) -> rewards.RewardWeights:
        """The coefficients of the per-step reward (Eq. 5)."""
        return rewards.RewardWeights(self.curiosity_lambda, self.control_cost_coef, self.contact_cost_coef,
                                     self.r_cur_min)

    @property
    def model_random_pairs(self) -> int:
        """Episode pairs per iteration that the random collector plays for the model."""
        return round(self.model_random_fraction * self.num_envs / 2)

    def clip_at(self, iteration: jax.Array) -> jax.Array:
        """PPO clip coefficient: 0 during the warm-up, then a linear ramp to ppo.clip."""
        progress = (iteration - self.model_warmup + 1) / max(self.clip_ramp, 1)
        return self.ppo.clip * jnp.clip(progress, 0.0, 1.0)


def dotted_fields(config: Any, prefix: str = "") -> dict[str, Any]:
    """A nested config dataclass as {dotted field name ("ppo.learning_rate"): value}."""
    out = {}
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        if dataclasses.is_dataclass(value):
            out.update(dotted_fields(value, f"{prefix}{field.name}."))
        else:
            out[f"{prefix}{field.name}"] = value
    return out


def make_model(env: Any, config: TrainConfig) -> bkf.BKF:
    """The run's BKF; its residual target (``model.target``) is taken from the env's controller."""
    return bkf.BKF.from_config(env.obs_size, env.action_size, config.model, nominal=env.nominal_next_obs)


def policy_input_size(env: Any, config: TrainConfig) -> int:
    extra = 2 * config.model.latent_size if config.policy_input == "state_belief" else 0
    return env.obs_size + extra


class ModelSchedule(NamedTuple):
    steps_per_pass: int  # sequential gradient steps per model pass
    batch_pairs: int  # episode pairs per gradient step
    learning_rate: float


def model_schedule(config: TrainConfig) -> ModelSchedule:
    """One model pass sees as many episode pairs as an iteration collects (num_envs / 2), in
    ceil(pairs / model.batch_pairs) steps. Above model.max_steps_per_pass steps the batch
    grows to keep that many steps, and the learning rate grows with the square root of the
    batch (Adam's usual rule for a larger batch at a fixed number of samples)."""
    m = config.model
    pairs = config.num_envs // 2
    steps = math.ceil(pairs / m.batch_pairs)
    if m.max_steps_per_pass is None or steps <= m.max_steps_per_pass:
        return ModelSchedule(steps, m.batch_pairs, m.learning_rate)
    batch = math.ceil(pairs / m.max_steps_per_pass)
    return ModelSchedule(m.max_steps_per_pass, batch, m.learning_rate * math.sqrt(batch / m.batch_pairs))
