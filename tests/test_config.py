"""What follows from a TrainConfig: the model's update schedule."""
import dataclasses
import math

import pytest

from domcur_jax.config import model_schedule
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
