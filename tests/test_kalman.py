"""The whole-sequence belief filter (``kalman.filter_beliefs``, parallel over time) against the
step-by-step filter the rollout runs, for a static latent (q = 0) and a random walk (q > 0):
beliefs, gradients, float64 agreement, and the BKF paths that use it."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from domcur_jax import bkf, kalman

LATENT = 3
NOISES = (0.0, 0.05)


sequential_beliefs = kalman.filter_beliefs_stepwise  # the reference: one update per measurement


def random_sequence(seed, steps, dtype=jnp.float32):
    """A prior and measurements whose variances span 1e-3..30, the range the BKF produces."""
    k = jax.random.split(jax.random.PRNGKey(seed), 4)
    prior_mean = jax.random.normal(k[0], (LATENT,), dtype)
    prior_var = jnp.exp(jax.random.uniform(k[1], (LATENT,), dtype, -2.0, 1.0))
    m = 2.0 * jax.random.normal(k[2], (steps, LATENT), dtype)
    r = jnp.exp(jax.random.uniform(k[3], (steps, LATENT), dtype, np.log(1e-3), np.log(30.0)))
    return prior_mean, prior_var, m, r


@pytest.mark.parametrize("q", NOISES)
@pytest.mark.parametrize("seed, steps", [(0, 1), (1, 7), (2, 250)])
def test_parallel_beliefs_equal_the_step_by_step_filter(q, seed, steps):
    args = random_sequence(seed, steps)
    mean, var = jax.jit(kalman.filter_beliefs, static_argnums=4)(*args, q)
    ref_mean, ref_var = sequential_beliefs(*args, q)
    assert mean.shape == var.shape == (steps + 1, LATENT)
    np.testing.assert_allclose(var, ref_var, rtol=2e-5, atol=1e-8)
    np.testing.assert_allclose(mean, ref_mean, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("q", NOISES)
def test_parallel_beliefs_equal_the_filter_in_float64(q):
    with jax.enable_x64(True):
        args = random_sequence(3, 120, jnp.float64)
        mean, var = kalman.filter_beliefs(*args, q)
        ref_mean, ref_var = sequential_beliefs(*args, q)
        assert mean.dtype == jnp.float64
        np.testing.assert_allclose(var, ref_var, rtol=1e-12)
        np.testing.assert_allclose(mean, ref_mean, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("q", NOISES)
def test_gradients_through_the_parallel_filter_equal_the_step_by_step_ones(q):
    """Against the step-by-step filter in float64 (the float32 one is itself off by ~1e-4
    where measurements of variance 1e-3 pile up), and within that of the float32 one."""
    prior_mean, prior_var, m, r = map(np.asarray, random_sequence(4, 60))
    inputs = (prior_mean, np.log(prior_var), m, np.log(r))
    weights = np.asarray(jax.random.normal(jax.random.PRNGKey(5), (2, 61, LATENT)))

    def gradients(filter_fn, dtype):  # of a random linear function of every belief, as a loss is
        def f(prior_mean, prior_log_var, m, log_r):
            mean, var = filter_fn(prior_mean, jnp.exp(prior_log_var), m, jnp.exp(log_r), q)
            return jnp.sum(jnp.asarray(weights[0], dtype) * mean) + jnp.sum(jnp.asarray(weights[1], dtype) * jnp.log(var))
        return jax.grad(f, argnums=(0, 1, 2, 3))(*(jnp.asarray(x, dtype) for x in inputs))

    with jax.enable_x64(True):
        exact = [np.asarray(g) for g in gradients(sequential_beliefs, jnp.float64)]
    parallel = gradients(jax.jit(kalman.filter_beliefs, static_argnums=4), jnp.float32)
    sequential = gradients(sequential_beliefs, jnp.float32)
    for got, step_by_step, want in zip(parallel, sequential, exact):
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(got, step_by_step, rtol=1e-3, atol=5e-4)


def test_process_noise_keeps_the_variance_from_collapsing():
    """With q > 0 the variance tends to the fixed point of P = P r / (P + r) + q, not to 0."""
    steps = 400
    prior_mean, prior_var = jnp.zeros(1), jnp.ones(1)
    m, r = jnp.zeros((steps, 1)), jnp.full((steps, 1), 0.5)
    q = 0.1
    _, var = kalman.filter_beliefs(prior_mean, prior_var, m, r, q)
    fixed = (q + np.sqrt(q * q + 4 * q * 0.5)) / 2  # root of P^2 - q P - q r = 0
    np.testing.assert_allclose(var[-1], fixed, rtol=1e-5)
    _, static = kalman.filter_beliefs(prior_mean, prior_var, m, r, 0.0)
    np.testing.assert_allclose(static[-1], 1 / (1 + steps / 0.5), rtol=1e-5)


MODEL = bkf.BKF(3, 2, bkf.ModelConfig(latent_size=LATENT, hidden=(16, 16)))


@pytest.fixture(scope="module")
def episode():
    p = MODEL.init_params(jax.random.PRNGKey(0))
    obs = jax.random.normal(jax.random.PRNGKey(1), (21, 3))
    actions = jax.random.normal(jax.random.PRNGKey(2), (20, 2))
    return MODEL.update_stats(p, obs[None], actions[None]), obs, actions


def test_observe_episode_equals_the_rollouts_one_step_observe(episode):
    params, obs, actions = episode

    def step(belief, transition):
        pre, post, belief = MODEL.observe(params, belief, *transition)
        return belief, (pre, post)

    final, (pre, post) = jax.lax.scan(step, MODEL.prior(params), (obs[:-1], actions, obs[1:]))
    got_pre, got_post, got_final = MODEL.observe_episode(params, obs, actions)
    np.testing.assert_allclose(got_pre, pre, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(got_post, post, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(got_final.mean, final.mean, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(got_final.var, final.var, rtol=1e-5)


@pytest.mark.parametrize("q", NOISES)
def test_bkf_filter_sequence_is_the_parallel_filter_of_its_measurements(episode, q):
    params, obs, actions = episode
    model = bkf.BKF(3, 2, bkf.ModelConfig(latent_size=LATENT, hidden=(16, 16), process_noise=q))
    beliefs = model.filter_sequence(params, obs[:-1], actions, obs[1:])
    m, r = model.measure(params, obs[:-1], actions, obs[1:])
    prior = model.prior(params)
    ref_mean, ref_var = sequential_beliefs(prior.mean, prior.var, m, r, q)
    np.testing.assert_allclose(beliefs.var, ref_var, rtol=2e-5)
    np.testing.assert_allclose(beliefs.mean, ref_mean, rtol=1e-4, atol=1e-6)
