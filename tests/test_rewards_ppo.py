"""Rewards, GAE and the clipped surrogate against hand-computed cases."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from domcur_jax import ppo, rewards


def reward(method, eps_pre, eps_post, control_cost, lam, contact_cost=0.0, control_coef=1.0, contact_coef=1.0,
           r_cur_min=None):
    """The per-step reward ``Method.reward_terms`` gives (no task reward)."""
    weights = rewards.RewardWeights(lam, control_coef, contact_coef, r_cur_min)
    return rewards.method(method).reward_terms(eps_pre, eps_post, 0.0, control_cost, contact_cost, weights).total


def test_reward_formulas():
    # domain curiosity: r = -c * control - c_f * contact + lam * (eps_pre - eps_post)
    r = reward("domain_curiosity", jnp.array(0.5), jnp.array(0.2), jnp.array(4.0), lam=10.0,
               contact_cost=jnp.array(1.0), control_coef=0.5, contact_coef=2.0)
    assert float(r) == pytest.approx(-0.5 * 4.0 - 2.0 * 1.0 + 10.0 * 0.3)
    # nothing explained (eps_pre == eps_post): only the cost, however large lam
    assert float(reward("domain_curiosity", 1.0, 1.0, 3.0, lam=1e4)) == pytest.approx(-3.0)
    # curiosity: r = -c * control + lam * eps_pre, whatever eps_post is
    r = reward("curiosity", jnp.array(0.5), jnp.array(0.3), jnp.array(4.0), lam=10.0, control_coef=0.5)
    assert float(r) == pytest.approx(3.0)


def test_r_cur_floor():
    # a belief update that worsens the prediction (eps_post > eps_pre) costs lam * r_cur unbounded...
    assert float(reward("domain_curiosity", 0.2, 0.5, 0.0, lam=10.0)) == pytest.approx(-3.0)
    # ...and nothing below the floor r_cur_min, while an explained error is paid in full
    assert float(reward("domain_curiosity", 0.2, 0.5, 0.0, lam=10.0, r_cur_min=0.0)) == pytest.approx(0.0)
    assert float(reward("domain_curiosity", 0.2, 0.5, 0.0, lam=10.0, r_cur_min=-0.1)) == pytest.approx(-1.0)
    assert float(reward("domain_curiosity", 0.5, 0.2, 0.0, lam=10.0, r_cur_min=0.0)) == pytest.approx(3.0)
    # curiosity has no r_cur to bound
    assert float(reward("curiosity", 0.2, 0.5, 0.0, lam=10.0, r_cur_min=1.0)) == pytest.approx(2.0)


def test_train_config_reward_weights():
    from domcur_jax.config import TrainConfig
    w = TrainConfig(curiosity_lambda=5.0, control_cost_coef=0.1, contact_cost_coef=0.2, r_cur_min=0.0).reward_weights
    assert (w.lam, w.control, w.contact, w.r_cur_min) == (5.0, 0.1, 0.2, 0.0)
    assert TrainConfig().reward_weights.r_cur_min is None
    with pytest.raises(ValueError, match="r_cur_min"):
        TrainConfig(r_cur_min=float("nan"))


def test_gae_hand_computed():
    gamma, lam = 0.9, 0.8
    rewards = jnp.array([1.0, 0.0, 2.0])
    values = jnp.array([0.5, 1.0, -1.0, 3.0])  # last is the bootstrap value
    terminal = jnp.array([False, False, True])
    adv, ret = ppo.gae(rewards, values, terminal, gamma, lam)
    d2 = 2.0 - (-1.0)  # terminal: no bootstrap
    d1 = 0.0 + 0.9 * -1.0 - 1.0
    d0 = 1.0 + 0.9 * 1.0 - 0.5
    a2 = d2
    a1 = d1 + gamma * lam * a2
    a0 = d0 + gamma * lam * a1
    np.testing.assert_allclose(adv, [a0, a1, a2], rtol=1e-6)
    np.testing.assert_allclose(ret, np.array([a0, a1, a2]) + np.array([0.5, 1.0, -1.0]), rtol=1e-6)


def test_gae_terminal_cuts_the_trace():
    rewards = jnp.array([0.0, 5.0])
    values = jnp.zeros(3)
    adv, _ = ppo.gae(rewards, values, jnp.array([True, True]), 0.99, 0.95)
    np.testing.assert_allclose(adv, [0.0, 5.0])


def test_clipped_surrogate_hand_cases():
    old = jnp.zeros(4)
    new = jnp.log(jnp.array([1.5, 1.5, 0.5, 0.5]))
    adv = jnp.array([1.0, -1.0, 1.0, -1.0])
    # ratio 1.5, A>0: clipped to 1.2 -> 1.2 ; ratio 1.5, A<0: min(-1.5, -1.2) = -1.5
    # ratio 0.5, A>0: min(0.5, 0.8) = 0.5 ; ratio 0.5, A<0: min(-0.5, -0.8) = -0.8
    expected = -np.mean([1.2, -1.5, 0.5, -0.8])
    assert float(ppo.clipped_surrogate_loss(new, old, adv, 0.2)) == pytest.approx(expected, rel=1e-6)


def _fixed_batch(config, n=64):
    params = ppo.init_params(jax.random.PRNGKey(0), config, 2, 1)
    x = jax.random.normal(jax.random.PRNGKey(1), (n, 2))
    u, logp = ppo.sample_action(params, config, x, jax.random.PRNGKey(2))
    adv = u[:, 0]  # reward larger actions
    batch = ppo.PPOBatch(inputs=x, actions=u, log_probs=logp, advantages=adv, returns=adv, weights=jnp.ones(n))
    return params, batch


def test_gaussian_log_prob_matches_closed_form():
    mean = jnp.array([0.5, -1.0])
    log_std = jnp.log(jnp.array([2.0, 0.5]))
    u = jnp.array([1.0, 0.0])
    expected = sum(
        -0.5 * ((x - m) / s) ** 2 - np.log(s) - 0.5 * np.log(2 * np.pi)
        for x, m, s in zip([1.0, 0.0], [0.5, -1.0], [2.0, 0.5])
    )
    assert float(ppo.gaussian_log_prob(mean, log_std, u)) == pytest.approx(expected, rel=1e-6)


def test_ppo_update_improves_surrogate_on_fixed_batch():
    config = ppo.PPOConfig(hidden=(16,), minibatches=2, epochs=4, learning_rate=1e-2)
    params, batch = _fixed_batch(config)
    x = batch.inputs
    opt = ppo.make_optimizer(config)
    new, _, info = ppo.update(params, opt.init(params), batch, jax.random.PRNGKey(3), config, opt, 0.2)
    before = ppo.policy_mean(params, config, x).mean()
    after = ppo.policy_mean(new, config, x).mean()
    assert float(after) > float(before)
    assert set(info) >= {"policy_loss", "value_loss", "entropy", "approx_kl"}


def test_mean_bound_penalty_hand_cases():
    mean = jnp.array([[0.5, -1.5], [2.0, 0.0]])  # excess (0, 0.5) and (1, 0)
    assert float(ppo.mean_bound_penalty(mean, jnp.ones(2))) == pytest.approx((0.25 + 1.0) / 2)
    assert float(ppo.mean_bound_penalty(mean, jnp.array([1.0, 0.0]))) == pytest.approx(0.25)
    assert float(ppo.mean_bound_penalty(jnp.array([[1.0, -0.99]]), jnp.ones(1))) == 0.0


def test_mean_bound_pulls_a_saturated_mean_back_into_the_clip_box():
    # The batch's advantages reward ever larger u, so plain PPO pushes the mean past the
    # clip at u = 1; with the bound penalty the same updates end with the mean nearer 1.
    base = ppo.PPOConfig(hidden=(16,), minibatches=2, epochs=8, learning_rate=3e-2)
    finals = []
    for coef in (0.0, 10.0):
        config = ppo.PPOConfig(**{**base.__dict__, "mean_bound_coef": coef})
        params, batch = _fixed_batch(config)
        opt = ppo.make_optimizer(config)
        opt_state = opt.init(params)
        for i in range(15):
            mean = ppo.policy_mean(params, config, batch.inputs)
            u, logp = ppo.sample_action(params, config, batch.inputs, jax.random.PRNGKey(10 + i))
            batch = batch.replace(actions=u, log_probs=logp, advantages=u[:, 0] - mean[:, 0] + 1.0)
            params, opt_state, info = ppo.update(
                params, opt_state, batch, jax.random.PRNGKey(i), config, opt, 0.2
            )
        finals.append(float(ppo.policy_mean(params, config, batch.inputs).mean()))
    unbounded, bounded = finals
    assert unbounded > 1.5, finals
    assert bounded < unbounded - 0.5, finals
    assert "mean_bound_loss" in info
