"""benchmarks/peers.py: both Brax settings make our PPO's gradient steps per million env steps,
our model's steps are counted, the ratio is taken against the faster Brax setting, and a row
keeps the keys it had (nothing here runs Brax or our train_step: the GPU session does)."""
import types

import pytest

from benchmarks import peers, steps_per_sec
from domcur_jax import bkf, ppo
from domcur_jax.config import TrainConfig


@pytest.fixture(scope="module")
def spots():
    _, base, env = steps_per_sec.setup("spots", "gpu", cache=False)
    return base, env


@pytest.mark.parametrize("num_envs", [64, 4096, 16384])
def test_each_brax_setting_makes_our_ppo_gradient_steps_per_million_env_steps(spots, num_envs):
    base, env = spots
    config = steps_per_sec.sized(base, num_envs)
    length = env.episode_length
    ours = peers.ours_grad_steps_per_million(config, length)["ppo_grad_steps_per_million"]
    settings = {s.name: peers.brax_ppo_kwargs(env, config, 2, s.unroll_length) for s in peers.BRAX_SETTINGS}
    assert settings["episode_unroll"]["unroll_length"] == length and settings["unroll_10"]["unroll_length"] == 10
    for kwargs in settings.values():
        assert peers.brax_ppo_grad_steps_per_million(kwargs) == pytest.approx(ours)
        # brax's own requirement, and one of our iterations' env steps per training step
        assert kwargs["batch_size"] * kwargs["num_minibatches"] % num_envs == 0
        assert kwargs["batch_size"] * kwargs["unroll_length"] * kwargs["num_minibatches"] == num_envs * length
        assert kwargs["num_timesteps"] == 2 * 2 * num_envs * length
    assert settings["unroll_10"]["batch_size"] == settings["episode_unroll"]["batch_size"] * length // 10


def test_brax_gradient_steps_follow_its_training_step():
    # brax's defaults: a training step collects 32 * 10 * 16 = 5,120 env steps and makes
    # 2 passes of 16 minibatch steps: 32 steps, 6,250 per million env steps.
    defaults = dict(batch_size=32, unroll_length=10, num_minibatches=16, num_updates_per_batch=2)
    assert peers.brax_ppo_grad_steps_per_million(defaults) == pytest.approx(6250.0)
    assert peers.brax_ppo_grad_steps_per_million({**defaults, "action_repeat": 2}) == pytest.approx(3125.0)


def test_our_gradient_steps_per_million_env_steps():
    config = TrainConfig(num_envs=64, model_epochs=3, model_warmup_epochs=5,
                         ppo=ppo.PPOConfig(epochs=2, minibatches=4),
                         model=bkf.ModelConfig(batch_pairs=8, max_steps_per_pass=None))
    # 64 envs x 50 steps = 3,200 env steps an iteration; PPO 2 x 4 = 8 steps; a model pass
    # is 32 pairs / 8 = 4 steps: 3 passes (5 in the warm-up).
    counts = peers.ours_grad_steps_per_million(config, episode_length=50)
    assert counts["ppo_grad_steps_per_million"] == pytest.approx(2500.0)
    assert counts["model_grad_steps_per_million"] == pytest.approx(3750.0)
    assert counts["model_warmup_grad_steps_per_million"] == pytest.approx(6250.0)
    no_warmup_epochs = TrainConfig(num_envs=64, model_epochs=3, ppo=config.ppo, model=config.model)
    assert peers.ours_grad_steps_per_million(no_warmup_epochs, 50)["model_warmup_grad_steps_per_million"] \
        == pytest.approx(3750.0)


def test_an_unroll_that_does_not_divide_the_episode_is_refused(spots):
    base, _ = spots
    with pytest.raises(ValueError, match="multiple of unroll_length"):
        peers.brax_ppo_kwargs(types.SimpleNamespace(episode_length=25), steps_per_sec.sized(base, 64), 1, 10)


def test_the_ratio_is_taken_against_the_faster_brax_setting():
    row = peers.with_brax({"train_step_sps": 100.0}, {
        "slow": {"brax_ppo_sps": 50.0, "brax_total_s": 1.0},
        "fast": {"brax_ppo_sps": 200.0, "brax_total_s": 2.0},
    })
    assert row["brax_setting"] == "fast" and row["brax_ppo_sps"] == 200.0 and row["brax_total_s"] == 2.0
    assert row["train_step_over_brax"] == pytest.approx(0.5)
    assert row["brax_settings"]["slow"]["train_step_over_brax"] == pytest.approx(2.0)
    assert row["brax_settings"]["fast"]["train_step_over_brax"] == pytest.approx(0.5)


def test_a_row_keeps_its_keys_and_runs_brax_in_both_settings(spots, monkeypatch):
    base, env = spots
    config = steps_per_sec.sized(base, 64)
    ours = {"env_only_steps_per_s": 1000.0, "rollout_with_model_steps_per_s": 500.0, "train_step_steps_per_s": 300.0,
            "env_batching": "vmap", "compile_s": {}, "train_step_compile": {}}
    monkeypatch.setattr(steps_per_sec, "measure_row", lambda *a, **k: ours)
    unrolls = []

    def fake_brax(env, config, steps_per_epoch, unroll_length=None):
        unrolls.append(unroll_length)
        kwargs = peers.brax_ppo_kwargs(env, config, steps_per_epoch, unroll_length)
        return {"brax_ppo_sps": 600.0 if unroll_length == 10 else 400.0, "brax_first_epoch_s": 1.0,
                "brax_total_s": 2.0, "brax_env_steps": 3,
                "brax_ppo_grad_steps_per_million": peers.brax_ppo_grad_steps_per_million(kwargs)}

    monkeypatch.setattr(peers, "brax_ppo_sps", fake_brax)
    row = peers.peer_row("spots", env, config, peers.QUICK, {"card": "cpu"})
    assert unrolls == [None, 10]
    earlier = {"env", "num_envs", "card", "env_only_sps", "rollout_with_model_sps", "train_step_sps", "brax_ppo_sps",
               "brax_first_epoch_s", "brax_total_s", "brax_env_steps", "episode_length", "env_batching",
               "compile_s", "train_step_compile", "repeats", "warmup_calls", "train_step_over_brax",
               "train_step_over_env_only"}
    assert earlier <= set(row)
    assert row["brax_setting"] == "unroll_10" and row["train_step_over_brax"] == pytest.approx(0.5)
    assert row["brax_settings"]["episode_unroll"]["train_step_over_brax"] == pytest.approx(0.75)
    assert row["ppo_grad_steps_per_million"] == pytest.approx(row["brax_ppo_grad_steps_per_million"])
    assert row["model_grad_steps_per_million"] > 0


def test_bad_num_envs_is_one_error_line(capsys):
    with pytest.raises(SystemExit) as exit_:
        peers.main(["--env", "spots", "--num-envs", "7", "--out", "/nonexistent"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --num-envs 7") and "\n" not in err
