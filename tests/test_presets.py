"""Every environment has cpu, gpu and paper presets that build; the paper preset holds the
paper's stated settings; unknown names are one clear error."""
import dataclasses
import json
import re
from pathlib import Path

import pytest

from domcur_jax.config import TrainConfig, dotted_fields

import envs
from experiments.configs import presets


# The scene env's presets come from its scene file (tests/test_scene.py).
@pytest.mark.parametrize("env_name", presets.environments())
@pytest.mark.parametrize("preset_name", ["cpu", "gpu", "paper"])
def test_presets_build_their_environment_and_config(env_name, preset_name):
    preset = presets.get(env_name, preset_name)
    assert preset.name == preset_name and preset.iterations > 0 and preset.size in presets.SIZES
    env = envs.make(env_name, **preset.env_overrides)
    for field, value in preset.env_overrides.items():
        assert getattr(env, field) == value
    assert preset.train.num_envs % 2 == 0
    if preset.size == "cpu":
        assert preset.train.num_envs <= 256  # minutes on 2 cores, not the paper's scale


# Sec. IV of the paper: pi(a|s) with Gaussian (white) exploration, Eq. 6 with context and
# targets disjoint, 4 model epochs per policy update, a 25 000-episode buffer, lambda = 1e4,
# r_cur = eps_pre - eps_post unbounded.
PAPER = {"policy_input": "state", "ppo.noise_exponent": 0.0, "model.context": "pair",
         "model.causal_window": None, "model_epochs": 4, "model_warmup_epochs": None,
         "buffer_episodes": 25_000, "curiosity_lambda": 1e4, "model_random_fraction": 0.0, "r_cur_min": None}


def _field(config: TrainConfig, dotted: str):
    head, _, rest = dotted.partition(".")
    return _field(getattr(config, head), rest) if rest else getattr(config, head)


@pytest.mark.parametrize("env_name", presets.environments())
def test_paper_preset_has_the_papers_settings_and_the_backends_size(env_name):
    paper = presets.get(env_name, "paper")
    sized_like = presets.get(env_name, "auto")  # cpu here; the gpu one on a GPU
    assert {k: _field(paper.train, k) for k in PAPER} == PAPER
    assert paper.size == sized_like.size and paper.iterations == sized_like.iterations
    keep = ("num_envs", "control_cost_coef", "contact_cost_coef", "random_action_std")
    assert all(getattr(paper.train, k) == getattr(sized_like.train, k) for k in keep)
    assert paper.train.model.hidden == sized_like.train.model.hidden
    assert paper.train.model.prediction == sized_like.train.model.prediction
    assert paper.train.model.target == sized_like.train.model.target  # the paper does not state it
    # the curriculum is the sized preset's, at most the library defaults' 20 + 50 iterations
    assert paper.train.model_warmup == min(sized_like.train.model_warmup, 20)
    assert paper.train.clip_ramp == min(sized_like.train.clip_ramp, 50)
    assert "paper's stated settings" in paper.description


def test_paper_preset_on_a_gpu_is_sized_like_the_gpu_preset(monkeypatch):
    monkeypatch.setattr(presets, "backend_size", lambda: "gpu")
    paper, gpu = presets.get("spots", "paper"), presets.get("spots", "gpu")
    assert paper.size == "gpu" and paper.train.num_envs == gpu.train.num_envs
    assert paper.train == presets.paper_config(gpu.train)


def test_unknown_preset_or_environment_is_one_clear_error():
    with pytest.raises(ValueError, match="unknown preset 'huge'; allowed: auto, cpu, gpu, paper"):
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


@pytest.mark.parametrize("env_name", presets.environments())
@pytest.mark.parametrize("preset_name", ["cpu", "gpu", "paper"])
def test_a_preset_says_at_start_what_it_was_measured_to_do_or_that_it_has_not_run(env_name, preset_name):
    """A claim per backend the preset has run on, naming its card and date; elsewhere the start
    line says it has not been run there."""
    preset = presets.get(env_name, preset_name)
    for backend in ("cpu", "gpu"):
        note = preset.start_note(backend)
        if backend in preset.measured:
            claim = preset.measured[backend]
            assert claim in note and re.search(r"20\d\d-\d\d-\d\d", claim)
            assert ("cores" in claim) if backend == "cpu" else ("NVIDIA" in claim)
        else:
            assert f"has not been run on a {backend.upper()}" in note
    assert preset.start_note("cuda") == preset.start_note("gpu")  # any accelerator is a GPU


def test_presets_that_have_not_run_on_a_backend_say_so():
    assert "has not been run on a GPU" in presets.get("fetchslide", "gpu").start_note("gpu")
    assert "has not been run" in presets.get("spots", "paper").start_note("cpu")
    assert "as measured on a GPU" in presets.get("spots", "cpu").start_note("gpu")
    assert "as measured on a CPU" in presets.get("findbox", "cpu").start_note("cpu")


VARIANT_FILES = sorted((Path(__file__).resolve().parents[1] / "benchmarks" / "variants").glob("*.json"))


@pytest.mark.parametrize("path", VARIANT_FILES, ids=lambda p: p.name)
def test_every_variants_file_builds_on_its_environments_cpu_preset(path):
    """benchmarks/variants/<env>_*.json (smoke.json: spots) as benchmarks.seed_sweep reads them."""
    env_name = path.name.split("_")[0] if path.name != "smoke.json" else "spots"
    variants = json.loads(path.read_text())
    assert variants and all(isinstance(name, str) and isinstance(o, dict) for name, o in variants)
    for _, overrides in variants:
        config, iterations = presets.with_overrides(presets.get(env_name, "cpu"), overrides)
        assert isinstance(config, TrainConfig) and iterations > 0


def _findbox_preset_at_ppo_learning_rate_3e_4(name):
    """The findbox preset ``name`` as it was before the learning-rate grids chose 1e-4."""
    train = presets.get("findbox", name).train
    return dataclasses.replace(train, ppo=dataclasses.replace(train.ppo, learning_rate=3e-4))


def test_the_longer_findbox_grid_is_the_gpu_preset_it_became():
    """findbox_gpu_longer.json trained the 180-iteration gpu preset for 270; the preset took its length."""
    (name, overrides), = json.loads((VARIANT_FILES[0].parent / "findbox_gpu_longer.json").read_text())
    gpu = presets.get("findbox", "gpu")
    config, iterations = presets.with_overrides(presets.get("findbox", "cpu"), overrides)
    assert config == _findbox_preset_at_ppo_learning_rate_3e_4("gpu")
    assert iterations == int(name.split(" iterations")[0].split()[-1]) == gpu.iterations


@pytest.mark.parametrize("file, preset_name", [("findbox_seed_spread.json", "gpu"),
                                               ("findbox_cpu_learning_rate.json", "cpu")])
def test_a_findbox_grid_changes_one_setting_each_and_its_first_became_the_preset(file, preset_name):
    """The grids that chose the PPO learning rate 1e-4 changed one setting each of the preset
    as it was (3e-4); the first entry of each is the preset now."""
    preset = presets.get("findbox", preset_name)
    was = _findbox_preset_at_ppo_learning_rate_3e_4(preset_name)
    changed, configs = [], []
    for name, overrides in json.loads((VARIANT_FILES[0].parent / file).read_text()):
        config, iterations = presets.with_overrides(presets.get("findbox", "cpu"), overrides)
        mine, base = dotted_fields(config), dotted_fields(was)
        (field,) = [k for k in base if mine[k] != base[k]]
        assert iterations == preset.iterations and f"(was {base[field]:g})" in name, name
        changed.append(field)
        configs.append(config)
    assert len(set(changed)) == len(changed)
    assert configs[0] == preset.train
