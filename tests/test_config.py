"""TrainConfig, ModelConfig and PPOConfig: what each checks when it is built, and what follows
from a TrainConfig: the model's update schedule."""
import dataclasses
import math

import pytest

from domcur_jax.bkf import BKF, ModelConfig
from domcur_jax.config import TrainConfig, model_schedule
from domcur_jax.ppo import PPOConfig
from experiments.configs import presets


@pytest.mark.parametrize("env_name", ["spots", "findbox", "fetchslide"])
def test_cpu_presets_keep_one_step_per_batch_of_collected_pairs(env_name):
    config = presets.get(env_name, "cpu").train
    m = config.model
    assert model_schedule(config) == (math.ceil(config.num_envs / 2 / m.batch_pairs), m.batch_pairs, m.learning_rate)


@pytest.mark.parametrize("num_envs", [4096, 16384, 65536])
def test_large_batches_cap_the_sequential_steps_and_grow_the_batch(num_envs):
    config = dataclasses.replace(presets.get("spots", "gpu").train, num_envs=num_envs, buffer_episodes=2 * num_envs)
    m = config.model
    steps, batch, lr = model_schedule(config)
    assert steps == m.max_steps_per_pass
    assert steps * batch >= num_envs // 2 > (steps - 1) * batch  # a pass still sees every collected pair once
    assert lr == pytest.approx(m.learning_rate * math.sqrt(batch / m.batch_pairs))
    uncapped = dataclasses.replace(config, model=dataclasses.replace(m, max_steps_per_pass=None))
    assert model_schedule(uncapped).steps_per_pass == math.ceil(num_envs / 2 / m.batch_pairs)


@pytest.mark.parametrize(("make", "message"), [
    (lambda: ModelConfig(context="window"), "unknown model.context 'window'; allowed: pair, gapped, both, causal"),
    (lambda: ModelConfig(target="next"), "unknown model.target 'next'; allowed: delta, residual"),
    (lambda: ModelConfig(prediction="cubic"), "unknown model.prediction 'cubic'; allowed: affine, mlp"),
    (lambda: ModelConfig(latent_size=0), "model.latent_size must be a positive integer, got 0"),
    (lambda: ModelConfig(num_targets=2.5), "model.num_targets must be a positive integer, got 2.5"),
    (lambda: ModelConfig(causal_window=0), "model.causal_window must be a positive integer or None, got 0"),
    (lambda: PPOConfig(minibatches=0), "ppo.minibatches must be a positive integer, got 0"),
    (lambda: PPOConfig(noise_exponent=-1.0), r"ppo.noise_exponent must be >= 0 \(0: white noise\), got -1.0"),
    (lambda: TrainConfig(num_envs=6, buffer_episodes=4), r"buffer_episodes \(4\) must be >= num_envs \(6\)"),
    (lambda: TrainConfig(num_envs=4, model_random_fraction=0.9), "leaves no episode pair to the policy"),
])
def test_each_config_checks_its_own_fields_in_one_line(make, message):
    """ModelConfig and PPOConfig refuse a bad field when built on their own, naming it and what
    is allowed; TrainConfig refuses what relates its fields."""
    with pytest.raises(ValueError, match=message) as error:
        make()
    assert "\n" not in str(error.value)


def test_the_bkf_holds_its_model_config_and_the_residual_needs_a_nominal():
    config = ModelConfig(latent_size=3, hidden=(8,), prediction="mlp", target="residual")
    nominal = lambda s, a: s  # noqa: E731
    assert BKF.from_config(2, 1, config, nominal=nominal) == BKF(2, 1, config, nominal)
    assert BKF.from_config(2, 1, dataclasses.replace(config, target="delta"), nominal=nominal).nominal is None
    with pytest.raises(ValueError, match="needs the environment's nominal_next_obs"):
        BKF(2, 1, config)
    with pytest.raises(ValueError, match="only with model.target 'residual'"):
        BKF(2, 1, ModelConfig(), nominal)
