"""Every environment has cpu and gpu presets that build; unknown names are one clear error."""
import pytest

import envs
from experiments.configs import presets


# The scene env's presets come from its scene file (tests/test_scene.py).
@pytest.mark.parametrize("env_name", presets.environments())
@pytest.mark.parametrize("preset_name", ["cpu", "gpu"])
def test_presets_build_their_environment_and_config(env_name, preset_name):
    preset = presets.get(env_name, preset_name)
    assert preset.name == preset_name and preset.iterations > 0
    env = envs.make(env_name, **preset.env_overrides)
    for field, value in preset.env_overrides.items():
        assert getattr(env, field) == value
    assert preset.train.num_envs % 2 == 0
    if preset_name == "cpu":
        assert preset.train.num_envs <= 256  # minutes on 2 cores, not the paper's scale


def test_unknown_preset_or_environment_is_one_clear_error():
    with pytest.raises(ValueError, match="unknown preset 'huge'; allowed: auto, cpu, gpu"):
        presets.get("spots", "huge")
    with pytest.raises(ValueError, match="no presets for environment 'nope'; environments with presets: "
                                          "fetchslide, findbox, spots"):
        presets.get("nope")


def test_overrides_replace_nested_fields_and_keep_the_rest():
    preset = presets.get("spots", "cpu")
    config, iterations = presets.with_overrides(
        preset, {"num_envs": 64, "model": {"causal_window": None}, "ppo": {"entropy_coef": 0.5}, "iterations": 7}
    )
    assert (config.num_envs, config.model.causal_window, config.ppo.entropy_coef, iterations) == (64, None, 0.5, 7)
    assert config.model.context == preset.train.model.context and config.ppo.clip == preset.train.ppo.clip
    assert presets.with_overrides(preset, {}) == (preset.train, preset.iterations)
    with pytest.raises(TypeError, match="no_such_field"):
        presets.with_overrides(preset, {"model": {"no_such_field": 1}})
    with pytest.raises(ValueError, match="model.causal_window must be a positive integer or None, got 0"):
        presets.with_overrides(preset, {"model": {"causal_window": 0}})
