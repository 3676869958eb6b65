"""The BKF's prediction heads: what each can represent, and that the model's errors and
losses agree with direct evaluations of the networks."""
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from domcur_jax import bkf, heads, model_loss
from domcur_jax.networks import MLP

HALF_WIDTH = 0.3  # the synthetic target is 1 where |s - mu| < HALF_WIDTH


def _affine_floor(half_width: float, grid: int = 4001) -> float:
    """Least mean squared error of any f = b(s) + C(s) mu for y = 1{|s - mu| < w}, with
    s, mu ~ U(-1, 1): at each s the best fit is the linear regression of y on mu, whose
    residual variance is Var(y|s) - Cov(y, mu|s)^2 / Var(mu)."""
    mu = np.linspace(-1, 1, grid)
    floors = []
    for s in np.linspace(-1, 1, 801):
        y = (np.abs(s - mu) < half_width).astype(float)
        cov = np.mean((y - y.mean()) * (mu - mu.mean()))
        floors.append(y.var() - cov**2 / mu.var())
    return float(np.mean(floors))


def _fit(head, x, mu, target, steps=1500):
    params = head.init(jax.random.PRNGKey(0), x.shape[-1])
    optimizer = optax.adam(3e-3)
    log_var = jnp.zeros_like(mu)

    def loss(p):
        return jnp.mean(jnp.sum((target - head.given_input(p, x)(mu, log_var)) ** 2, axis=-1))

    @jax.jit
    def run(p):
        def step(carry, _):
            p, opt = carry
            value, grads = jax.value_and_grad(loss)(p)
            updates, opt = optimizer.update(grads, opt, p)
            return (optax.apply_updates(p, updates), opt), value

        (p, _), values = jax.lax.scan(step, (p, optimizer.init(p)), None, length=steps)
        return values

    return float(run(params)[-1])


def test_the_mlp_head_fits_an_indicator_of_the_belief_that_no_affine_head_can():
    """Next state = 1 when the belief mean is near the state: for a fixed s this is an
    indicator of mu, which b(s) + C(s) mu cannot follow (the floor is exact, computed
    above); one MLP on (s, mu) can."""
    n = 2048
    s = jax.random.uniform(jax.random.PRNGKey(1), (n, 1), minval=-1, maxval=1)
    mu = jax.random.uniform(jax.random.PRNGKey(2), (n, 1), minval=-1, maxval=1)
    target = (jnp.abs(s - mu) < HALF_WIDTH).astype(jnp.float32)
    x = jnp.concatenate([s, jnp.zeros_like(s)], axis=-1)  # (s, a) with a = 0
    floor = _affine_floor(HALF_WIDTH)
    affine = _fit(heads.AffineHead(1, 1, (64, 64)), x, mu, target)
    mlp = _fit(heads.MLPHead(1, 1, (64, 64)), x, mu, target)
    assert floor > 0.1
    assert affine > 0.8 * floor, (affine, floor)  # finite-sample fits dip a little below it
    assert mlp < 0.25 * floor, (mlp, floor)


@pytest.fixture(scope="module", params=heads.PREDICTION_HEADS)
def model_and_params(request):
    model = bkf.BKF(3, 2, bkf.ModelConfig(latent_size=4, hidden=(16, 16), prediction=request.param))
    p = model.init_params(jax.random.PRNGKey(0))
    obs = jax.random.normal(jax.random.PRNGKey(1), (4, 11, 3))
    return model, model.update_stats(p, obs, jax.random.normal(jax.random.PRNGKey(2), (4, 10, 2)))


def _direct_prediction(model, params, belief, s, a):
    """f(s, a, phi) from the flax network itself, in normalised Delta-s units."""
    stats = params.stats
    x = np.concatenate([stats.state.normalize(s), stats.action.normalize(a)])
    if model.config.prediction == "mlp":
        net = MLP(tuple(model.config.hidden), model.obs_size)
        return np.asarray(net.apply(params.nets["predict"], np.concatenate([x, belief.mean, np.log(belief.var)])))
    net = MLP(tuple(model.config.hidden), model.obs_size * (1 + model.config.latent_size))
    out = np.asarray(net.apply(params.nets["predict"], x))
    b, c = out[: model.obs_size], out[model.obs_size:].reshape(model.obs_size, model.config.latent_size)
    return b + c @ np.asarray(belief.mean)


def test_observe_errors_equal_a_direct_evaluation_before_and_after_the_update(model_and_params):
    model, params = model_and_params
    prior = model.prior(params)
    belief = bkf.Belief(mean=prior.mean + jnp.array([0.5, -1.0, 0.2, 2.0]), var=prior.var * 0.3)
    s, a = jnp.array([0.3, -0.2, 1.0]), jnp.array([0.5, -1.5])
    s_next = s + jnp.array([0.2, 0.4, -0.1])
    pre, post, new_belief = model.observe(params, belief, s, a, s_next)
    m, r = model.measure(params, s, a, s_next)
    gain = belief.var / (belief.var + r)
    expected_post_belief = bkf.Belief(mean=belief.mean + gain * (m - belief.mean), var=(1 - gain) * belief.var)
    np.testing.assert_allclose(new_belief.mean, expected_post_belief.mean, rtol=1e-6)
    target = np.asarray(params.stats.target.normalize(s_next - s))
    for eps, phi in ((pre, belief), (post, expected_post_belief)):
        expected = np.sum((target - _direct_prediction(model, params, phi, s, a)) ** 2)
        np.testing.assert_allclose(float(eps), expected, rtol=1e-5)
    assert float(pre) != pytest.approx(float(post))  # the update changed the prediction


def _all_pair_errors(model, params, beliefs, s, a, s_next):
    """(K, N) squared error of every belief on every target, one prediction each."""
    return np.array([[
        float(model.prediction_error(params, bkf.Belief(mean=beliefs.mean[k], var=beliefs.var[k]), s[n], a[n], s_next[n]))
        for n in range(s.shape[0])] for k in range(beliefs.mean.shape[0])])


def test_the_mlp_heads_sampled_losses_are_unbiased(model_and_params):
    """Averaged over keys, the subsampled pair and past-belief errors converge to the exact
    means over all pairs (the affine head computes them exactly for any key)."""
    model, params = model_and_params
    k_obs, k_act = jax.random.split(jax.random.PRNGKey(9))
    obs = jax.random.normal(k_obs, (8, 3))
    actions = jax.random.normal(k_act, (7, 2))
    beliefs = model.filter_sequence(params, obs[:-1], actions, obs[1:])  # K = 8 beliefs
    s, a, s_next = obs[:-1], actions, obs[1:]
    errors = _all_pair_errors(model, params, beliefs, s, a, s_next)  # (8, 7)
    count = jnp.array([1, 3, 8, 0, 5, 2, 7])  # target n is paired with beliefs k < count[n]
    exact_past = sum(errors[: c, n].sum() for n, c in enumerate(np.asarray(count))) / int(count.sum())
    head, net = model.head, params.nets["predict"]
    x, target = model._inputs(params.stats, s, a), model._target(params, s, a, s_next)
    log_var = jnp.log(beliefs.var)
    keys = jax.random.split(jax.random.PRNGKey(10), 4000 if model.config.prediction == "mlp" else 2)
    pair = jax.vmap(lambda k: head.mean_pair_error(net, x, target, beliefs.mean, log_var, k, 7))(keys)
    past = jax.vmap(lambda k: head.mean_past_error(net, x, target, beliefs.mean, log_var, count, k))(keys)
    spread = errors.std() / np.sqrt(len(keys))
    np.testing.assert_allclose(float(jnp.mean(pair)), errors.mean(), atol=6 * spread + 1e-5 * errors.mean())
    np.testing.assert_allclose(float(jnp.mean(past)), exact_past, atol=6 * spread + 1e-5 * exact_past)


def test_windowed_causal_loss_with_the_mlp_head_equals_a_direct_loop():
    model = bkf.BKF(3, 2, bkf.ModelConfig(latent_size=4, hidden=(16, 16), prediction="mlp"))
    params = model.init_params(jax.random.PRNGKey(0))
    steps, window = 10, 3
    obs = jax.random.normal(jax.random.PRNGKey(3), (steps + 1, 3))
    actions = jax.random.normal(jax.random.PRNGKey(4), (steps, 2))
    pred, _ = model_loss.causal_loss(model, params, obs, actions, jax.random.PRNGKey(5), 64, 64, 1e-3, window)
    beliefs = model.filter_sequence(params, obs[:-1], actions, obs[1:])
    errors = [
        float(model.prediction_error(params, bkf.Belief(mean=beliefs.mean[t], var=beliefs.var[t]),
                                     obs[n], actions[n], obs[n + 1]))
        for n in range(steps) for t in range(max(0, n - window + 1), n + 1)
    ]
    np.testing.assert_allclose(float(pred), np.mean(errors), rtol=1e-5)


def test_unknown_prediction_head_is_refused():
    with pytest.raises(ValueError, match="unknown model.prediction 'cubic'; allowed: affine, mlp"):
        bkf.ModelConfig(prediction="cubic")
