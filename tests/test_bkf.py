"""The BKF model: Kalman maths, the disjoint context/target loss, and learned behaviour."""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import envs
from conftest import FULL_OPTIMISATION
from domcur_jax import bkf, model_loss
from domcur_jax.evaluation import collectors

MODEL = bkf.BKF(3, 2, bkf.ModelConfig(latent_size=4, hidden=(16, 16)))


@pytest.fixture(scope="module")
def params():
    p = MODEL.init_params(jax.random.PRNGKey(0))
    obs = jax.random.normal(jax.random.PRNGKey(1), (4, 11, 3))
    return MODEL.update_stats(p, obs, jax.random.normal(jax.random.PRNGKey(2), (4, 10, 2)))


def _controller(s, a):
    """A toy env's nominal next state: the action moves the first two coordinates."""
    return s.at[:2].add(0.5 * a)


def test_residual_target_is_what_the_nominal_next_state_does_not_explain():
    model = bkf.BKF(3, 2, bkf.ModelConfig(latent_size=4, hidden=(16, 16), target="residual"), nominal=_controller)
    obs = jax.random.normal(jax.random.PRNGKey(1), (4, 11, 3))
    actions = jax.random.normal(jax.random.PRNGKey(2), (4, 10, 2))
    p = model.update_stats(model.init_params(jax.random.PRNGKey(0)), obs, actions)
    s, a, s_next = obs[:, :-1], actions, obs[:, 1:]
    residual = np.asarray(s_next - jax.vmap(jax.vmap(_controller))(s, a)).reshape(-1, 3)
    np.testing.assert_allclose(p.stats.target.mean, residual.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(p.stats.target.var, residual.var(0), rtol=1e-4)
    belief = bkf.Belief(mean=jnp.arange(4.0) / 4, var=jnp.full(4, 0.5))
    s0, a0, s1 = s[0, 3], a[0, 3], s_next[0, 3]
    predicted = model.predict_normalized_target(p, belief, s0, a0)
    np.testing.assert_allclose(model.predict(p, belief, s0, a0),
                               _controller(s0, a0) + p.stats.target.denormalize(predicted), rtol=1e-6)
    target = p.stats.target.normalize(s1 - _controller(s0, a0))
    np.testing.assert_allclose(model.prediction_error(p, belief, s0, a0, s1), jnp.sum((target - predicted) ** 2),
                               rtol=1e-5)
    pre, _, _ = model.observe(p, belief, s0, a0, s1)
    np.testing.assert_allclose(pre, jnp.sum((target - predicted) ** 2), rtol=1e-5)
    # The same nets on the Delta-s target score another error.
    delta = bkf.BKF(3, 2, bkf.ModelConfig(latent_size=4, hidden=(16, 16)))
    p_delta = delta.update_stats(delta.init_params(jax.random.PRNGKey(0)), obs, actions)
    assert float(delta.prediction_error(p_delta, belief, s0, a0, s1)) != pytest.approx(float(pre))


def test_residual_target_takes_the_envs_nominal_and_delta_ignores_it():
    with pytest.raises(ValueError, match="nominal_next_obs"):
        bkf.BKF.from_config(3, 2, bkf.ModelConfig(target="residual"))
    with pytest.raises(ValueError, match="model.target"):
        bkf.BKF.from_config(3, 2, bkf.ModelConfig(target="next"), nominal=_controller)
    assert bkf.BKF.from_config(3, 2, bkf.ModelConfig(target="residual"), nominal=_controller).nominal is _controller
    assert bkf.BKF.from_config(3, 2, bkf.ModelConfig(), nominal=_controller).nominal is None
    # An env without a controller of its own (spots): the residual is the state change.
    from domcur_jax.config import TrainConfig, make_model

    spots = envs.make("spots")
    residual = make_model(spots, TrainConfig(model=bkf.ModelConfig(target="residual")))
    obs = jax.random.normal(jax.random.PRNGKey(3), (2, 11, 3))
    actions = jax.random.normal(jax.random.PRNGKey(4), (2, 10, 2))
    np.testing.assert_array_equal(residual.base(obs[:, :-1], actions), obs[:, :-1])


def test_kalman_update_is_the_product_of_gaussians(params):
    belief = bkf.Belief(mean=jnp.array([0.3, -1.0, 2.0, 0.0]), var=jnp.array([1.0, 0.5, 2.0, 1e-3]))
    m = jnp.array([1.0, 1.0, -1.0, 5.0])
    r = jnp.array([0.5, 2.0, 1e-2, 10.0])
    new = MODEL.kalman_update(belief, m, r)
    precision = 1 / belief.var + 1 / r
    np.testing.assert_allclose(new.var, 1 / precision, rtol=1e-5)
    np.testing.assert_allclose(new.mean, (belief.mean / belief.var + m / r) / precision, rtol=1e-5)


def test_filtered_sequence_equals_closed_form_posterior(params):
    s = jax.random.normal(jax.random.PRNGKey(3), (6, 3))
    a = jax.random.normal(jax.random.PRNGKey(4), (6, 2))
    s_next = s + jax.random.normal(jax.random.PRNGKey(5), (6, 3))
    beliefs = MODEL.filter_sequence(params, s, a, s_next)
    m, r = MODEL.measure(params, s, a, s_next)
    prior = MODEL.prior(params)
    for n in range(7):
        precision = 1 / prior.var + jnp.sum(1 / r[:n], axis=0)
        mean = (prior.mean / prior.var + jnp.sum(m[:n] / r[:n], axis=0)) / precision
        np.testing.assert_allclose(beliefs.var[n], 1 / precision, rtol=1e-5)
        np.testing.assert_allclose(beliefs.mean[n], mean, rtol=1e-4, atol=1e-6)
    # update() is one step of the same filter, and observe() agrees with the pieces
    one = MODEL.update(params, prior, s[0], a[0], s_next[0])
    np.testing.assert_allclose(one.mean, beliefs.mean[1], rtol=1e-6)
    pre, post, via_observe = MODEL.observe(params, prior, s[0], a[0], s_next[0])
    np.testing.assert_allclose(via_observe.mean, one.mean, rtol=1e-6)
    np.testing.assert_allclose(pre, MODEL.prediction_error(params, prior, s[0], a[0], s_next[0]), rtol=1e-5)
    np.testing.assert_allclose(post, MODEL.prediction_error(params, one, s[0], a[0], s_next[0]), rtol=1e-5)


def test_process_noise_inflates_the_variance(params):
    noisy = bkf.BKF(3, 2, bkf.ModelConfig(latent_size=4, hidden=(16, 16), process_noise=0.1))
    belief = bkf.Belief(mean=jnp.zeros(4), var=jnp.ones(4))
    new = noisy.kalman_update(belief, jnp.ones(4), jnp.ones(4))
    np.testing.assert_allclose(new.var, 0.5 + 0.1)
    assert float(jnp.min(MODEL.measure(params, jnp.zeros(3), jnp.zeros(2), jnp.ones(3))[1])) >= MODEL.config.min_noise


class _SpyBKF(bkf.BKF):
    """Records every s' the measurement network (hence the belief) is built from."""

    seen: list

    def measure(self, params, s, a, s_next):
        type(self).seen.append(np.asarray(s_next).reshape(-1, self.obs_size))
        return super().measure(params, s, a, s_next)


def test_loss_never_scores_a_transition_with_a_belief_built_from_it(params):
    _SpyBKF.seen = []
    spy = _SpyBKF(3, 2, bkf.ModelConfig(latent_size=4, hidden=(16, 16)))
    context = jax.random.normal(jax.random.PRNGKey(6), (11, 3))
    target = 100.0 + jax.random.normal(jax.random.PRNGKey(7), (11, 3))  # distinguishable values
    actions = jnp.zeros((10, 2))
    pred, l2 = model_loss.pair_loss(spy, params, context, actions, target, actions, jax.random.PRNGKey(8), 64, 64, 1e-3)
    measured = np.concatenate(_SpyBKF.seen)
    assert measured.shape[0] == 10  # the whole context episode, once
    assert np.all(measured < 50.0)  # and nothing from the target episode
    assert float(pred) > 0 and float(l2) >= 0
    # Changing the target episode cannot change the beliefs: the loss only moves
    # through the residuals, so scoring the context against itself is a different number.
    self_scored = model_loss.pair_loss(spy, params, context, actions, context, actions, jax.random.PRNGKey(8), 64, 64, 1e-3)
    assert float(self_scored[0]) != float(pred)
    np.testing.assert_allclose(self_scored[1], l2)


class _IndexSpyBKF(bkf.BKF):
    """Records which transitions build beliefs (measure) and which are scored (head)."""

    context: list
    targets: list

    def measure(self, params, s, a, s_next):
        type(self).context.append(np.asarray(s[..., 0]).reshape(-1))
        return super().measure(params, s, a, s_next)

    def _target(self, params, s, a, s_next):
        type(self).targets.append(np.asarray(s[..., 0]).reshape(-1))
        return super()._target(params, s, a, s_next)


@pytest.mark.parametrize("seed", range(4))
def test_gapped_loss_keeps_targets_away_from_context(params, seed):
    _IndexSpyBKF.context, _IndexSpyBKF.targets = [], []
    spy = _IndexSpyBKF(3, 2, bkf.ModelConfig(latent_size=4, hidden=(16, 16)))
    steps = 20
    obs = jnp.broadcast_to(jnp.arange(steps + 1, dtype=jnp.float32)[:, None], (steps + 1, 3))  # s_t = t
    pred, _ = model_loss.gapped_loss(spy, params, obs, jnp.zeros((steps, 2)), jax.random.PRNGKey(seed), 1e-3)
    context = set(np.concatenate(_IndexSpyBKF.context).astype(int))
    targets = set(np.concatenate(_IndexSpyBKF.targets).astype(int))
    assert len(context) == len(targets) == steps // 4
    for t in targets:  # neither the transition itself nor a neighbour built a belief
        assert not {t - 1, t, t + 1} & context
    assert np.isfinite(float(pred))


def _past_beliefs(n, window):
    """The belief indices t that causal_loss scores target n with: n - W < t <= n."""
    return range(0 if window is None else max(0, n - window + 1), n + 1)


@pytest.mark.parametrize("window", [None, 1, 3])
def test_causal_loss_scores_each_target_only_with_beliefs_from_its_past(params, window):
    """Against a direct double loop: target n with beliefs phi_0..phi_n (built from
    transitions 0..t-1; with a window W only phi_{n-W+1}..phi_n), never a belief that
    has seen transition n or later."""
    model = bkf.BKF(3, 2, bkf.ModelConfig(latent_size=4, hidden=(16, 16)))
    steps = 12
    obs = jax.random.normal(jax.random.PRNGKey(3), (steps + 1, 3))
    actions = jax.random.normal(jax.random.PRNGKey(4), (steps, 2))
    pred, l2 = model_loss.causal_loss(model, params, obs, actions, jax.random.PRNGKey(5), 64, 64, 1e-3, window)
    beliefs = model.filter_sequence(params, obs[:-1], actions, obs[1:])
    errors = []
    for n in range(steps):
        for t in _past_beliefs(n, window):
            belief = bkf.Belief(mean=beliefs.mean[t], var=beliefs.var[t])
            errors.append(float(model.prediction_error(params, belief, obs[n], actions[n], obs[n + 1])))
    np.testing.assert_allclose(float(pred), np.mean(errors), rtol=1e-5)
    np.testing.assert_allclose(float(l2), 1e-3 * float(jnp.mean(jnp.sum(beliefs.mean**2, axis=-1))), rtol=1e-5)
    # A target's outcome never reaches the beliefs it is scored with: changing the last
    # state (the outcome of the last target only) moves the loss only through residuals.
    moved = obs.at[-1].add(5.0)
    grad = jax.grad(lambda o: model_loss.causal_loss(model, params, o, actions, jax.random.PRNGKey(5), 64, 64, 0.0, window)[0])
    g_direct = grad(moved)[-1]
    b, c = model.head.coefficients(params.nets["predict"], model._inputs(params.stats, moved[-2], actions[-1]))
    residuals = jnp.stack([
        params.stats.target.normalize(moved[-1] - moved[-2]) - b - c @ beliefs.mean[t]
        for t in _past_beliefs(steps - 1, window)
    ])
    expected = 2 * jnp.sum(residuals, axis=0) / len(errors) / params.stats.target.std
    np.testing.assert_allclose(g_direct, expected, rtol=1e-4, atol=1e-6)


def _direct_mean_error(model, params, beliefs, pairs, obs, actions, target_obs=None, target_actions=None):
    """Mean squared error over (belief index, target index) pairs, one prediction each."""
    target_obs = obs if target_obs is None else target_obs
    target_actions = actions if target_actions is None else target_actions
    return np.mean([
        float(model.prediction_error(
            params, bkf.Belief(mean=beliefs.mean[t], var=beliefs.var[t]),
            target_obs[n], target_actions[n], target_obs[n + 1],
        ))
        for t, n in pairs
    ])


def test_pair_loss_equals_the_mean_error_of_every_belief_on_every_target(params):
    """The expanded quadratic form in _score against one prediction per pair."""
    model = bkf.BKF(3, 2, bkf.ModelConfig(latent_size=4, hidden=(16, 16)))
    steps = 9
    context = jax.random.normal(jax.random.PRNGKey(20), (steps + 1, 3))
    target = 3.0 * jax.random.normal(jax.random.PRNGKey(21), (steps + 1, 3))
    ca = jax.random.normal(jax.random.PRNGKey(22), (steps, 2))
    ta = jax.random.normal(jax.random.PRNGKey(23), (steps, 2))
    pred, _ = model_loss.pair_loss(model, params, context, ca, target, ta, jax.random.PRNGKey(24), 64, 64, 1e-3)
    beliefs = model.filter_sequence(params, context[:-1], ca, context[1:])
    pairs = [(t, n) for t in range(steps + 1) for n in range(steps)]
    np.testing.assert_allclose(float(pred), _direct_mean_error(model, params, beliefs, pairs, context, ca, target, ta),
                               rtol=1e-5)


@pytest.mark.parametrize("num_beliefs,num_targets,window", [(4, 6, None), (13, 3, None), (1, 12, None),
                                                          (9, 10, 2), (13, 12, 5)])
def test_subsampled_causal_loss_scores_the_sampled_past_beliefs_of_each_sampled_target(
    params, num_beliefs, num_targets, window
):
    """causal_loss with sampled beliefs and targets against a direct loop over the pairs."""
    model = bkf.BKF(3, 2, bkf.ModelConfig(latent_size=4, hidden=(16, 16)))
    steps = 12
    obs = jax.random.normal(jax.random.PRNGKey(30), (steps + 1, 3))
    actions = jax.random.normal(jax.random.PRNGKey(31), (steps, 2))
    key = jax.random.PRNGKey(32)
    pred, _ = model_loss.causal_loss(model, params, obs, actions, key, num_beliefs, num_targets, 1e-3, window)
    k_belief, k_target = jax.random.split(key)  # the same draws as causal_loss
    ts = np.asarray(jax.random.permutation(k_belief, steps + 1)[:num_beliefs])
    ns = np.asarray(jax.random.permutation(k_target, steps)[:num_targets])
    beliefs = model.filter_sequence(params, obs[:-1], actions, obs[1:])
    if window is not None:  # a window scores every belief in it, sampled or not
        ts = range(steps + 1)
    pairs = [(t, n) for t in ts for n in ns if t in _past_beliefs(n, window)]
    assert pairs
    np.testing.assert_allclose(float(pred), _direct_mean_error(model, params, beliefs, pairs, obs, actions),
                               rtol=1e-5)


def _train(model, params, context_obs, context_act, target_obs, target_act, steps, lr=3e-3, batch=32):
    optimizer = optax.adam(lr)

    def loss(nets, key):
        p = params.replace(nets=nets)
        k_idx, k_loss = jax.random.split(key)
        idx = jax.random.randint(k_idx, (batch,), 0, context_obs.shape[0])
        pred, l2 = jax.vmap(lambda co, ca, to, ta, k: model_loss.pair_loss(model, p, co, ca, to, ta, k, 128, 128, 1e-3))(
            context_obs[idx], context_act[idx], target_obs[idx], target_act[idx], jax.random.split(k_loss, batch)
        )
        return jnp.mean(pred + l2)

    @jax.jit
    def run(nets, opt_state, key):
        def step(carry, k):
            nets, opt_state = carry
            value, grads = jax.value_and_grad(loss)(nets, k)
            updates, opt_state = optimizer.update(grads, opt_state, nets)
            return (optax.apply_updates(nets, updates), opt_state), value

        (nets, opt_state), values = jax.lax.scan(step, (nets, opt_state), jax.random.split(key, steps))
        return nets, values

    nets, values = run(params.nets, optimizer.init(params.nets), jax.random.PRNGKey(0))
    return params.replace(nets=nets), values


def test_bkf_learns_a_hidden_offset():
    """s' = s + xi + noise with xi per episode: the belief must carry xi."""
    model = bkf.BKF(1, 1, bkf.ModelConfig(latent_size=2, hidden=(32, 32)))
    pairs, steps = 256, 20
    xi = jax.random.uniform(jax.random.PRNGKey(0), (pairs, 1, 1), minval=-1, maxval=1)

    def episodes(key):
        inc = xi + 0.05 * jax.random.normal(key, (pairs, steps, 1))
        return jnp.concatenate([jnp.zeros((pairs, 1, 1)), jnp.cumsum(inc, axis=1)], axis=1)

    a, b = episodes(jax.random.PRNGKey(1)), episodes(jax.random.PRNGKey(2))
    actions = jnp.zeros((pairs, steps, 1))
    p = model.update_stats(model.init_params(jax.random.PRNGKey(3)), a, actions)
    p, values = _train(model, p, a, actions, b, actions, steps=400)
    assert float(values[-20:].mean()) < 0.1 * float(values[:5].mean())
    # After observing one episode the prediction error is near the noise floor.
    belief = model.filter_sequence(p, a[0, :-1], actions[0], a[0, 1:])
    last = jax.tree.map(lambda x: x[-1], belief)
    err = model.prediction_error(p, last, b[0, :-1], actions[0], b[0, 1:])
    prior_err = model.prediction_error(p, model.prior(p), b[0, :-1], actions[0], b[0, 1:])
    assert float(err.mean()) < 0.2 * float(prior_err.mean()) + 0.05


# --- SpotsAndHoneypots: r_cur of a trained model -----------------------------------
SPOTS = envs.make("spots")


spots_tour = functools.partial(collectors.spots_tour, SPOTS)  # (key, xi) -> (obs, actions)


def _shipped_losses() -> list[tuple[str, str, int | None]]:
    """(prediction head, context, causal window) of every preset's model loss."""
    from experiments.configs import presets

    return sorted({(p.train.model.prediction, p.train.model.context, p.train.model.causal_window)
                   for env_name in ("spots", "findbox", "fetchslide") for name in ("cpu", "gpu", "paper")
                   for p in [presets.get(env_name, name)]}, key=str)


def _random_walk_pairs(key, xi, steps):
    """Pairs of spots episodes with Gaussian actions (the initial policy's std) and one xi each."""
    act = lambda _, obs, t, k: 0.5 * SPOTS.action_limit * jax.random.normal(k, (2,))  # noqa: E731
    run = collectors.make_controller_collect(SPOTS, act, xi.shape[0])
    k_a, k_b = jax.random.split(key)
    (oa, aa, _), (ob, ab, _) = run(k_a, xi, jnp.zeros(xi.shape[0])), run(k_b, xi, jnp.zeros(xi.shape[0]))
    return oa, aa, ob, ab


# Adam steps of the honeypot models. The causal loss scores one belief per target, fewer
# scored pairs per step than the pair loss, so it gets more; its margins at these counts are
# in benchmarks/HISTORY.md#the-test-suites-time-cpu.
CAUSAL_STEPS, PAIR_STEPS = 2500, 2000


@functools.lru_cache(maxsize=4)
def trained_spots_model(prediction="affine", context="pair", window=None):
    """A BKF trained with one of the shipped Eq. 6 losses on the data it learns spots from:
    scripted tours for the pair loss (the other episode of a pair shows the spot), random
    walks for the causal loss (it learns from revisits within an episode, which tours,
    entering each spot once, do not have)."""
    config = bkf.ModelConfig(latent_size=8, hidden=(64, 64), prediction=prediction, context=context,
                             causal_window=window, num_beliefs=128, num_targets=128)
    model = bkf.BKF.from_config(3, 2, config)
    pairs = 512
    xi = jax.vmap(SPOTS.sample_domain)(jax.random.split(jax.random.PRNGKey(0), pairs))
    if context == "causal":
        oa, aa, ob, ab = _random_walk_pairs(jax.random.PRNGKey(1), xi, SPOTS.episode_length)
    else:
        tour = jax.jit(jax.vmap(spots_tour))
        oa, aa = tour(jax.random.split(jax.random.PRNGKey(1), pairs), xi)
        ob, ab = tour(jax.random.split(jax.random.PRNGKey(2), pairs), xi)
    p = model.update_stats(model.init_params(jax.random.PRNGKey(3)), jnp.concatenate([oa, ob]), jnp.concatenate([aa, ab]))
    obs, actions = jnp.stack([oa, ob], axis=1), jnp.stack([aa, ab], axis=1)  # (P, 2, ...)
    optimizer = optax.adam(3e-3)

    def loss(nets, key):
        k_idx, k_loss = jax.random.split(key)
        idx = jax.random.randint(k_idx, (32,), 0, pairs)
        return model_loss.batch_loss(model, config, p.replace(nets=nets), obs[idx], actions[idx], jnp.ones(32), k_loss)[0]

    @functools.partial(jax.jit, compiler_options=FULL_OPTIMISATION)  # minutes of training
    def run(nets):
        def step(carry, k):
            nets, opt_state = carry
            grads = jax.grad(loss)(nets, k)
            updates, opt_state = optimizer.update(grads, opt_state, nets)
            return (optax.apply_updates(nets, updates), opt_state), None

        steps = CAUSAL_STEPS if context == "causal" else PAIR_STEPS
        return jax.lax.scan(step, (nets, optimizer.init(nets)), jax.random.split(jax.random.PRNGKey(0), steps))[0][0]

    return model, p.replace(nets=run(p.nets))


@pytest.mark.parametrize("prediction,context,window", _shipped_losses())
def test_trained_model_rewards_first_spot_visits_not_the_honeypot(prediction, context, window):
    """For every model loss a preset ships: r_cur ~ 0 in the honeypot, large on entering a spot."""
    model, p = trained_spots_model(prediction, context, window)
    n = 256
    xi = jax.vmap(SPOTS.sample_domain)(jax.random.split(jax.random.PRNGKey(10), n))
    obs, actions = jax.jit(jax.vmap(spots_tour))(jax.random.split(jax.random.PRNGKey(11), n), xi)

    def errors(o, a):
        def step(belief, x):
            s, act, s_next = x
            pre = model.prediction_error(p, belief, s, act, s_next)
            belief = model.update(p, belief, s, act, s_next)
            return belief, (pre, model.prediction_error(p, belief, s, act, s_next))

        return jax.lax.scan(step, model.prior(p), (o[:-1], a, o[1:]))[1]

    pre, post = jax.jit(jax.vmap(errors))(obs, actions)
    r_cur = np.asarray(pre - post)
    region = np.asarray(jax.vmap(jax.vmap(SPOTS.region))(obs[:, 1:, :2]))
    first = np.zeros_like(region, bool)
    for i in range(3):
        inside = region == i
        idx = inside.argmax(axis=1)
        first[np.arange(n)[inside.any(axis=1)], idx[inside.any(axis=1)]] = True
    honey = region == 3
    assert honey.sum() > 500 and first.sum() > 600
    first_mean, honey_mean = r_cur[first].mean(), r_cur[honey].mean()
    first_pre, honey_pre = np.asarray(pre)[first].mean(), np.asarray(pre)[honey].mean()
    print(f"r_cur first spot visits {first_mean:.3f} (eps_pre {first_pre:.3f}), "
          f"honeypot {honey_mean:.4f} (eps_pre {honey_pre:.3f})")
    # Entering a spot: the update explains a good share of the surprise ...
    assert first_mean > 0.15 * first_pre
    # ... in the honeypot, larger surprises, and the update explains none of them: r_cur
    # there is at most 2 % of the surprise (the causal loss's model even predicts the noise
    # worse after an update, which pays less than nothing).
    assert honey_pre > first_pre
    assert honey_mean < 0.02 * honey_pre
