"""The fused train_step: runs, learns, is reproducible, vmaps over seeds, guards NaNs."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from domcur_jax.ppo import PPOConfig
from domcur_jax.collect import make_collect
from domcur_jax.config import ModelConfig, TrainConfig
from domcur_jax.grid import grid_values, make_grid_train, varied_fields
from domcur_jax.train import make_train

ENV = envs.make("spots", episode_length=20)
CONFIG = TrainConfig(
    num_envs=16,
    model=ModelConfig(hidden=(32, 32), latent_size=4, batch_pairs=8, learning_rate=3e-3),
    ppo=PPOConfig(hidden=(16, 16), minibatches=4, epochs=2),
    buffer_episodes=64,
    model_warmup=2,
    clip_ramp=2,
)


@pytest.fixture(scope="module")
def train_fns():
    return make_train(ENV, CONFIG)


def run(train_fns, seed, iterations):
    init_fn, train_step = train_fns
    ts = init_fn(jax.random.PRNGKey(seed))
    history = []
    for _ in range(iterations):
        ts, metrics = train_step(ts)
        history.append(jax.device_get(metrics))
    return ts, history


def test_train_step_runs_and_lowers_the_model_loss(train_fns):
    ts, history = run(train_fns, 0, 16)
    losses = [float(m["model_loss"]) for m in history]
    assert np.all(np.isfinite(losses))
    # Per-iteration losses are noisy (honeypot noise, 8 pairs a step); the untrained
    # model's first loss is still several times the late ones.
    assert np.mean(losses[-4:]) < 0.5 * losses[0]
    assert int(ts.iteration) == 16
    assert [float(m["clip"]) for m in history[:4]] == pytest.approx([0.0, 0.0, 0.1, 0.2])
    assert int(ts.buffer.num_valid()) == 32  # 16 iterations x 8 pairs into 32 slots
    assert float(history[-1]["nonfinite_episodes"]) == 0


def test_same_seed_same_result(train_fns):
    a, ha = run(train_fns, 5, 2)
    b, hb = run(train_fns, 5, 2)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(x, y)


def test_donated_state_is_consumed_and_gives_the_same_result(train_fns):
    init_fn, train_step = train_fns
    _, keeping_step = make_train(ENV, CONFIG, donate_state=False)
    ts = init_fn(jax.random.PRNGKey(7))
    kept, _ = keeping_step(ts)
    kept_again, _ = keeping_step(ts)  # the state survives a non-donating call
    donated, _ = train_step(ts)
    assert ts.buffer.obs.is_deleted() and not kept.buffer.obs.is_deleted()
    for x, y, z in zip(jax.tree.leaves(kept), jax.tree.leaves(kept_again), jax.tree.leaves(donated)):
        np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(x, z)


def test_warmup_epochs_make_the_warmup_passes_and_then_the_normal_ones():
    # With model_warmup_epochs the first (warm-up) iteration must equal a run with that
    # many passes, and the next (policy) iteration a run with model_epochs passes: the
    # iteration-dependent loop reproduces both fixed-length scans exactly.
    base = dataclasses.replace(CONFIG, model_warmup=1, model_epochs=1)
    mixed = make_train(ENV, dataclasses.replace(base, model_warmup_epochs=3), donate_state=False)
    _, warm_only = make_train(ENV, dataclasses.replace(base, model_epochs=3), donate_state=False)
    _, normal_only = make_train(ENV, base, donate_state=False)
    ts0 = mixed[0](jax.random.PRNGKey(3))
    ts1, m1 = mixed[1](ts0)
    ref1, r1 = warm_only(ts0)
    ts2, m2 = mixed[1](ts1)
    ref2, r2 = normal_only(ts1)
    for got, want in ((ts1.model, ref1.model), (ts2.model, ref2.model), (ts2.policy, ref2.policy)):
        for x, y in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
            np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-7)
    assert float(m1["model_loss"]) == pytest.approx(float(r1["model_loss"]), rel=1e-5)
    assert float(m2["model_loss"]) == pytest.approx(float(r2["model_loss"]), rel=1e-5)
    # and the warm-up really trained more than one pass would have
    one_pass, _ = normal_only(ts0)
    assert any(not np.allclose(x, y) for x, y in zip(jax.tree.leaves(ts1.model), jax.tree.leaves(one_pass.model)))


def test_vmap_over_seeds_matches_separate_calls(train_fns):
    init_fn, train_step = train_fns
    keys = jnp.stack([jax.random.PRNGKey(1), jax.random.PRNGKey(2)])
    batched = jax.vmap(init_fn)(keys)
    vstep = jax.jit(jax.vmap(train_step))
    iterations = CONFIG.model_warmup + 1  # the warm-up and one PPO update (the cond under vmap)
    for _ in range(iterations):
        batched, metrics = vstep(batched)
    for i, seed in enumerate((1, 2)):
        single, history = run(train_fns, seed, iterations)
        for x, y in zip(jax.tree.leaves(single), jax.tree.leaves(batched)):
            np.testing.assert_allclose(x, y[i], rtol=2e-4, atol=2e-5)
        assert float(metrics["model_loss"][i]) == pytest.approx(float(history[-1]["model_loss"]), rel=1e-3)


def test_the_warmup_is_the_same_for_every_method_and_one_warmup_starts_both(train_fns):
    # Nothing of the policy (nor the value net, nor the return statistics) learns during
    # the model-only warm-up, so a domain-curiosity warm-up is a curiosity warm-up too:
    # curiosity continued from it must equal curiosity trained from the start. That is
    # what lets experiments.evaluate train both policies from one warm-up.
    init_fn, dc_step = train_fns
    _, cur_step = make_train(ENV, dataclasses.replace(CONFIG, method="curiosity"))
    ts0 = init_fn(jax.random.PRNGKey(4))
    policy0 = jax.device_get(ts0.policy)
    dc, cur = ts0, jax.tree.map(jnp.copy, ts0)
    for _ in range(CONFIG.model_warmup):
        dc, dc_metrics = dc_step(dc)
        cur, cur_metrics = cur_step(cur)
    assert float(dc_metrics["episode_return"]) != float(cur_metrics["episode_return"])  # other rewards
    for x, y in zip(jax.tree.leaves(dc), jax.tree.leaves(cur)):
        np.testing.assert_array_equal(x, y)
    for x, y in zip(jax.tree.leaves(policy0), jax.tree.leaves(dc.policy)):  # value net included
        np.testing.assert_array_equal(x, y)
    assert float(dc.return_stats.count) == 0.0
    from_dc, _ = cur_step(dc)
    from_start, _ = cur_step(cur)
    for x, y in zip(jax.tree.leaves(from_dc), jax.tree.leaves(from_start)):
        np.testing.assert_array_equal(x, y)
    # and after the warm-up the policy does learn
    assert any(not np.array_equal(x, y) for x, y in zip(jax.tree.leaves(policy0), jax.tree.leaves(from_dc.policy)))


@pytest.mark.parametrize("context", ["gapped", "both", "causal"])
def test_other_model_contexts_train(context):
    config = dataclasses.replace(CONFIG, model=dataclasses.replace(CONFIG.model, context=context))
    _, history = run(make_train(ENV, config), 0, 6)
    losses = [float(m["model_loss"]) for m in history]
    assert np.all(np.isfinite(losses)) and np.mean(losses[-2:]) < losses[0]


@pytest.mark.parametrize(
    "exponent, iteration, coloured",
    [(0.0, 2, False), (1.0, 2, True), (1.0, 1, False)],  # CONFIG.model_warmup = 2: iteration 1 is warm-up
)
def test_coloured_noise_correlates_the_actions_and_keeps_per_step_log_probs(exponent, iteration, coloured):
    """Coloured noise after the model warm-up only; the warm-up's model data stay white."""
    from domcur_jax import ppo

    config = dataclasses.replace(CONFIG, ppo=dataclasses.replace(CONFIG.ppo, noise_exponent=exponent))
    ts = make_train(ENV, config)[0](jax.random.PRNGKey(0))
    ts = ts.replace(iteration=jnp.full_like(ts.iteration, iteration))
    rollout = jax.jit(make_collect(ENV, config))(ts, jax.random.PRNGKey(1))
    mean = ppo.policy_mean(ts.policy, config.ppo, rollout.policy_inputs)
    # log pi is the per-step Gaussian marginal's, whatever the noise's colour.
    np.testing.assert_allclose(
        rollout.log_probs, ppo.gaussian_log_prob(mean, ts.policy.log_std, rollout.unit_actions), rtol=1e-5, atol=1e-5
    )
    n = np.asarray((rollout.unit_actions - mean) / jnp.exp(ts.policy.log_std))  # the noise, (T, B, A)
    lag1 = np.mean(n[1:] * n[:-1]) / np.mean(n**2)
    if coloured:
        assert lag1 > 0.35  # pink over 20 steps: rho(1) = 0.51 from the spectrum
    else:
        assert abs(lag1) < 0.15  # white: 19 x 16 x 2 pairs, standard error ~0.04


def test_model_and_buffer_see_the_applied_clipped_action():
    """The policy's raw samples exceed the env's limit; the env clips them, and the model
    must be given (and the buffer must keep) the action that was applied."""
    from domcur_jax.collect import make_collect

    config = dataclasses.replace(CONFIG, ppo=dataclasses.replace(CONFIG.ppo, init_std=3.0))
    init_fn, train_step = make_train(ENV, config)
    ts = init_fn(jax.random.PRNGKey(0))
    rollout = jax.jit(make_collect(ENV, config))(ts, jax.random.PRNGKey(1))
    assert float(jnp.max(jnp.abs(rollout.unit_actions))) > 2.0  # raw samples beyond the limit
    np.testing.assert_allclose(rollout.actions, ENV.action_limit * jnp.clip(rollout.unit_actions, -1, 1))
    np.testing.assert_allclose(rollout.control_cost, jnp.sum(rollout.actions**2, axis=-1), rtol=1e-5)
    # The position moved by exactly dt * applied action (away from the walls).
    moved = rollout.obs[1:, :, :2] - rollout.obs[:-1, :, :2]
    inside = jnp.all(jnp.abs(rollout.obs[1:, :, :2]) < ENV.arena_half_width - 1e-3, axis=-1)
    np.testing.assert_allclose(moved[inside], ENV.dt * rollout.actions[inside], atol=1e-5)
    ts, _ = train_step(ts)
    assert float(jnp.max(jnp.abs(ts.buffer.actions))) <= ENV.action_limit


@dataclasses.dataclass(frozen=True)
class _ExplodingSpots(type(ENV)):
    """Spots whose physics turns NaN for episodes with xi_0 > 4 (~25% of them)."""

    def step(self, state, action):
        new = super().step(state, action)
        bad = (state.xi[0] > 4.0) & (state.t >= 3)
        return new.replace(obs=jnp.where(bad, jnp.nan, new.obs))


def test_nonfinite_episodes_are_masked_and_parameters_stay_finite():
    env = _ExplodingSpots(episode_length=20)
    init_fn, train_step = make_train(env, CONFIG)
    ts = init_fn(jax.random.PRNGKey(0))
    total = 0
    for _ in range(4):
        ts, metrics = train_step(ts)
        total += int(metrics["nonfinite_episodes"])
    assert total > 0 and int(ts.nonfinite_episodes) == total
    for leaf in jax.tree.leaves((ts.policy, ts.model, ts.obs_stats, ts.return_stats, ts.buffer.obs)):
        assert bool(jnp.all(jnp.isfinite(leaf)))
    assert np.isfinite(float(metrics["model_loss"]))


@dataclasses.dataclass(frozen=True)
class _OneSidedNaNSpots(type(ENV)):
    """Spots whose physics turns NaN where the 4th action pushes hard right: each episode on
    its own, so a pair often has one finite and one masked episode."""

    def step(self, state, action):
        new = super().step(state, action)
        bad = (state.t == 3) & (action[0] > 8.0)
        return new.replace(obs=jnp.where(bad, jnp.nan, new.obs))


def test_a_nonfinite_episode_keeps_its_whole_pair_out_of_the_model_buffer():
    init_fn, train_step = make_train(_OneSidedNaNSpots(episode_length=20), dataclasses.replace(CONFIG, num_envs=64,
                                                                                            buffer_episodes=64))
    ts, metrics = train_step(init_fn(jax.random.PRNGKey(0)))
    obs, valid = np.asarray(ts.buffer.obs), np.asarray(ts.buffer.valid)  # (32, 2, T+1, 3), (32,)
    masked = np.all(obs == 0.0, axis=(2, 3))  # (32, 2): the masked (zeroed) episodes of each pair
    assert 0 < int(metrics["nonfinite_episodes"]) == masked.sum()
    assert np.any(masked[:, 0] & ~masked[:, 1]) and np.any(~masked[:, 0] & masked[:, 1])  # one-sided pairs exist
    np.testing.assert_array_equal(valid, ~masked.any(axis=1))


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(method="greedy"), "unknown method 'greedy'; allowed: domain_curiosity, curiosity, random"),
        (dict(num_envs=0), "num_envs must be a positive integer"),
        (dict(num_envs=7, buffer_episodes=64), "num_envs must be even"),
        (dict(buffer_episodes=4), r"buffer_episodes \(4\) must be >= num_envs"),
        (dict(policy_input="pixels"), "unknown policy_input"),
        (dict(env_batching="threads"), "unknown env_batching"),
        (dict(model_warmup=-1), "model_warmup must be a non-negative integer"),
        # The nested configs check their own fields when they are built.
        (lambda: dict(model=ModelConfig(context="future")), "unknown model.context 'future'"),
        (lambda: dict(ppo=PPOConfig(noise_exponent=-0.5)),
         r"ppo.noise_exponent must be >= 0 \(0: white noise\), got -0.5"),
    ],
)
def test_config_rejects_bad_values(change, message):
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(CONFIG, **(change() if callable(change) else change))


def test_model_config_reaches_the_bkf():
    # init_noise sets r of the untrained measurement network; learn_prior=False pins the
    # prior at (0, 1) whatever the prior parameters hold.
    from domcur_jax.config import make_model

    env = envs.make("spots")
    config = TrainConfig(model=ModelConfig(hidden=(16,), init_noise=7.0, learn_prior=False))
    model = make_model(env, config)
    params = model.init_params(jax.random.PRNGKey(0))
    params = params.replace(nets={**params.nets, "prior_mean": params.nets["prior_mean"] + 3.0,
                                  "prior_log_var": params.nets["prior_log_var"] - 2.0})
    prior = model.prior(params)
    np.testing.assert_allclose(prior.mean, 0.0)
    np.testing.assert_allclose(prior.var, 1.0)
    # An untrained network's raw noise output is small, so r sits near init_noise.
    key = jax.random.PRNGKey(1)
    s, s_next = jax.random.normal(key, (2, 64, env.obs_size))
    a = jax.random.normal(jax.random.fold_in(key, 1), (64, env.action_size))
    _, r = jax.vmap(lambda *x: model.measure(params, *x))(s, a, s_next)
    assert 5.0 < float(jnp.median(r)) < 9.0


def test_bad_model_warmup_epochs_is_refused():
    with pytest.raises(ValueError, match="model_warmup_epochs must be a positive integer or None, got 0"):
        dataclasses.replace(CONFIG, model_warmup_epochs=0)


@pytest.mark.parametrize("window", [0, -2, 1.5])
def test_bad_causal_window_is_refused(window):
    with pytest.raises(ValueError, match=f"model.causal_window must be a positive integer or None, got {window}"):
        dataclasses.replace(CONFIG.model, context="causal", causal_window=window)  # ModelConfig checks its own


def test_model_random_fraction_plays_random_pairs_for_the_model_only():
    config = dataclasses.replace(CONFIG, model_random_fraction=0.5, random_action_std=5.0)
    assert config.model_random_pairs == 4  # of 8 pairs
    random_envs = jnp.asarray(np.tile(np.arange(8) < 4, 2))
    init_fn, train_step = make_train(ENV, config, donate_state=False)
    ts = init_fn(jax.random.PRNGKey(0))
    collect = jax.jit(make_collect(ENV, config))
    shifted = ts.replace(policy=ts.policy.replace(log_std=ts.policy.log_std - 3.0))
    a = collect(ts, jax.random.PRNGKey(1), None, random_envs)
    b = collect(shifted, jax.random.PRNGKey(1), None, random_envs)
    rand, pol = np.asarray(random_envs), ~np.asarray(random_envs)
    # Random episodes: the random collector's sigma, whatever the policy is.
    np.testing.assert_array_equal(a.unit_actions[:, rand], b.unit_actions[:, rand])
    assert np.std(np.asarray(a.unit_actions[:, rand])) == pytest.approx(5.0 / ENV.action_limit, rel=0.15)
    assert not np.allclose(a.unit_actions[:, pol], b.unit_actions[:, pol])
    # train_step: every pair reaches the buffer, only the policy's episodes its statistics.
    ts1, metrics = train_step(ts)
    assert int(ts1.buffer.num_valid()) == 8  # all 8 pairs (the buffer holds pairs)
    assert float(ts1.obs_stats.count) == 8 * ENV.episode_length
    assert np.isfinite(float(metrics["episode_return"]))
    with pytest.raises(ValueError, match="leaves no episode pair to the policy"):
        dataclasses.replace(CONFIG, model_random_fraction=0.99)
    with pytest.raises(ValueError, match=r"model_random_fraction must be in \[0, 1\)"):
        dataclasses.replace(CONFIG, model_random_fraction=-0.1)


GRID_CONFIG = dataclasses.replace(  # every field a grid may vary, changed
    CONFIG, ppo=dataclasses.replace(CONFIG.ppo, learning_rate=1e-3, entropy_coef=0.01, init_std=1.0),
    curiosity_lambda=3e3, model_warmup=1,
)


def test_a_grid_of_settings_and_seeds_trains_each_run_as_its_own_config_would(train_fns):
    configs, seeds, iterations = (CONFIG, GRID_CONFIG), (1, 2), CONFIG.model_warmup + 1
    fields, init, step = make_grid_train(ENV, configs)
    assert fields == ("ppo.learning_rate", "ppo.entropy_coef", "ppo.init_std", "curiosity_lambda", "model_warmup")
    values = grid_values(configs, fields, len(seeds))
    keys = jnp.stack([jax.random.PRNGKey(s) for _ in configs for s in seeds])  # config-major, as values
    ts = init(keys, values)
    for _ in range(iterations):
        ts, metrics = step(ts, values)
    alone = {CONFIG: train_fns, GRID_CONFIG: make_train(ENV, GRID_CONFIG)}
    finals = []
    for r, (config, seed) in enumerate((c, s) for c in configs for s in seeds):
        single, history = run(alone[config], seed, iterations)
        for x, y in zip(jax.tree.leaves(single), jax.tree.leaves(ts)):
            np.testing.assert_allclose(x, y[r], rtol=2e-4, atol=2e-5)
        assert float(metrics["model_loss"][r]) == pytest.approx(float(history[-1]["model_loss"]), rel=1e-3)
        finals.append(single.policy.log_std)
    assert not np.allclose(finals[0], finals[2])  # the two settings do train differently


def test_a_grid_refuses_configs_that_differ_in_a_field_it_cannot_trace():
    with pytest.raises(ValueError, match="differ in num_envs, ppo.minibatches"):
        varied_fields([CONFIG, dataclasses.replace(CONFIG, num_envs=32, ppo=dataclasses.replace(CONFIG.ppo, minibatches=8))])
    assert varied_fields([CONFIG, dataclasses.replace(CONFIG, model_warmup=5)]) == ("model_warmup",)
