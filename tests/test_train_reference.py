"""train_step's outputs for two small spots configs, pinned against a saved reference.

A refactor of the training code must not change the maths: three iterations (one
model-only, two with PPO) of each config must reproduce tests/data/train_step_reference.json.
After an intended change of the maths, regenerate it with
``python tests/test_train_reference.py`` and say why in the commit.
"""
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import pytest

import envs
from domcur_jax.bkf import ModelConfig
from domcur_jax.ppo import PPOConfig
from domcur_jax.config import TrainConfig
from domcur_jax.train import make_train

REFERENCE = Path(__file__).parent / "data" / "train_step_reference.json"
ITERATIONS = 3


def configs() -> dict[str, TrainConfig]:
    common = dict(num_envs=16, model_warmup=1, clip_ramp=2, model_epochs=2, model_warmup_epochs=3,
                  buffer_episodes=64, policy_input="state_belief",
                  ppo=PPOConfig(minibatches=4, epochs=2, noise_exponent=1.0))
    return {
        "causal_w1": TrainConfig(model=ModelConfig(hidden=(16, 16), latent_size=4, context="causal",
                                                   causal_window=1, batch_pairs=4), **common),
        "pair": TrainConfig(model=ModelConfig(hidden=(16, 16), latent_size=4, context="pair", batch_pairs=4,
                                              num_beliefs=8, num_targets=8), **common),
    }


def outputs(config: TrainConfig) -> dict:
    """Every iteration's metrics and a digest of the final policy and model parameters."""
    init_fn, train_step = make_train(envs.make("spots", episode_length=20), config)
    ts = init_fn(jax.random.PRNGKey(3))
    metrics = []
    for _ in range(ITERATIONS):
        ts, m = train_step(ts)
        metrics.append({k: float(v) for k, v in jax.device_get(m).items()})
    abs_sum = lambda tree: float(sum(jnp.sum(jnp.abs(x)) for x in jax.tree.leaves(tree)))  # noqa: E731
    return {"metrics": metrics, "digest": {"policy_abs_sum": abs_sum(ts.policy),
                                           "model_abs_sum": abs_sum(ts.model.nets)}}


@pytest.mark.parametrize("name", sorted(configs()))
def test_train_step_reproduces_the_saved_reference(name):
    expected = json.loads(REFERENCE.read_text())[name]
    got = outputs(configs()[name])
    assert set(expected["metrics"][0]) <= set(got["metrics"][0])  # new metrics may be added
    for got_it, expected_it in zip(got["metrics"], expected["metrics"]):
        for key, value in expected_it.items():
            assert got_it[key] == pytest.approx(value, rel=1e-4, abs=1e-6), key
    for key, value in expected["digest"].items():
        assert got["digest"][key] == pytest.approx(value, rel=1e-4), key


if __name__ == "__main__":
    REFERENCE.write_text(json.dumps({name: outputs(c) for name, c in configs().items()}, indent=1) + "\n")
    print(f"wrote {REFERENCE}", file=sys.stderr)
