"""Exact Bayes posterior over xi in SpotsAndHoneypots (domcur_jax/evaluation/bayes_spots.py)."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.special import erf, erfcx

import envs
from domcur_jax.evaluation import bayes_spots as bs

LOG_UNIFORM_3 = -3 * math.log(16.0)
SPOT_CENTRES = np.array(
    [[6 * math.cos(math.radians(a)), 6 * math.sin(math.radians(a))] for a in (90, 210, 330)]
)
HONEYPOT = np.array([4 * math.cos(math.radians(30)), 4 * math.sin(math.radians(30))])


# --- references (float64 numpy, independent of the implementation) ------------------------


_GRIDS = {}


def _grid(low, high, extra):
    key = (low, high, tuple((float(g[0]), float(g[-1]), len(g)) for g in extra))
    if key not in _GRIDS:
        grid = np.unique(np.concatenate([np.linspace(low, high, 400_001), *extra]))
        _GRIDS[key] = grid[(grid >= low) & (grid <= high)]
    return _GRIDS[key]


def grid_log_density(obs, n, component, points, noise_var, rho=2.0, low=-8.0, high=8.0, extra_grid=()):
    """log p(xi_component = points | obs[0..n]) by numerical integration on a 1-D grid.

    The unnormalised log posterior is the (flat) log prior plus the Gaussian log likelihoods
    of the observations inside spot ``component``; it is normalised by trapezoid integration
    on a fine grid over the box (plus finer grids where the mass is, ``extra_grid``).
    """
    obs = np.asarray(obs, np.float64)[: n + 1]
    d = np.linalg.norm(obs[:, :2] - SPOT_CENTRES[component], axis=-1)
    inside = d < rho
    w, alpha = 1.0 - d[inside] / rho, obs[inside, 2]

    def log_unnorm(x):
        x = np.asarray(x, np.float64)[..., None]
        return np.sum(-0.5 * (alpha - w * x) ** 2 / noise_var, axis=-1)

    grid = _grid(low, high, tuple(extra_grid))
    lg = log_unnorm(grid)
    top = lg.max()
    log_z = top + np.log(np.trapezoid(np.exp(lg - top), grid))
    points = np.asarray(points, np.float64)
    return np.where((points >= low) & (points <= high), log_unnorm(points) - log_z, -np.inf)


def reference_truncnorm(x, loc, prec, low=-8.0, high=8.0):
    """float64 log density at x and mean of N(loc, 1/prec) truncated to [low, high].

    Reflected so the mode lies at or above the box centre; if it lies beyond the upper end,
    the density is written in y = high - x as exp(-lam y - prec y^2 / 2) whose integral over
    [0, W] is an erfcx expression (no tail CDFs); otherwise Z is a sum of two positive erfs.
    """
    x = np.asarray(x, np.float64)
    loc, prec = float(loc), float(prec)
    width, mid = high - low, 0.5 * (low + high)
    if prec == 0:
        return np.full_like(x, -np.log(width)), mid
    if loc < mid:
        lp, mn = reference_truncnorm(2 * mid - x, 2 * mid - loc, prec, low, high)
        return lp, 2 * mid - mn
    sp = math.sqrt(prec)
    lam = prec * (loc - high)
    if lam >= 0:
        y = high - x
        tail = math.exp(-lam * width - 0.5 * prec * width**2)
        integral = math.sqrt(math.pi / 2) / sp * (
            erfcx(lam / sp / math.sqrt(2)) - tail * erfcx((lam / sp + sp * width) / math.sqrt(2))
        )
        mean_y = (1 - tail) / (prec * integral) - lam / prec
        return -0.5 * prec * y * y - lam * y - math.log(integral), high - mean_y
    a, b = (low - loc) * sp, (high - loc) * sp
    z = 0.5 * (erf(b / math.sqrt(2)) - erf(a / math.sqrt(2)))
    lp = -0.5 * prec * (x - loc) ** 2 - 0.5 * math.log(2 * math.pi / prec) - math.log(z)
    phi = lambda t: math.exp(-0.5 * t * t) / math.sqrt(2 * math.pi)
    return lp, loc + (phi(a) - phi(b)) / z / sp


# --- a hand-made trajectory ----------------------------------------------------------------


def handmade_obs(xi0=3.0, xi1_target=8.05):
    """T = 11 observations: reset, background, honeypot, 3x spot 0, honeypot, 3x spot 1,
    then (after n = 9) one more spot-0 step and a background step. Alpha is synthetic."""
    c0, c1 = SPOT_CENTRES[0], SPOT_CENTRES[1]
    rows = [
        (0.0, 0.0, 0.004),  # reset, outside every region
        (1.0, 1.0, -0.01),  # background
        (*(HONEYPOT + [-0.06, 0.1]), 6.0),  # honeypot: loud, uninformative
    ]
    for offset, noise in (([0.0, 0.3], 0.004), ([0.5, -0.5], -0.006), ([-1.2, 0.9], -0.003)):
        w = 1 - np.linalg.norm(offset) / 2
        rows.append((*(c0 + offset), w * xi0 + noise))
    rows.append((*(HONEYPOT + [0.14, -0.5]), -9.0))
    for offset, noise in (([0.2, 0.0], 0.002), ([0.0, -0.8], -0.003), ([1.9, 0.0], 0.001)):
        w = 1 - np.linalg.norm(offset) / 2
        rows.append((*(c1 + offset), w * xi1_target + noise))
    rows.append((*c0, xi0 + 1.0))  # step 10: would move the spot-0 posterior a lot
    rows.append((9.99, 9.99, 0.0))
    return jnp.asarray(np.array(rows, np.float32))


@pytest.mark.parametrize(
    "noise_var, xi1_target",
    [(1e-4, 8.05), (1.0, 8.05), (1.0, 12.0), (4.0, -11.0)],
    ids=["sharp-loc-just-above", "broad-loc-above", "broad-loc-far-above", "broad-loc-far-below"],
)
def test_posterior_matches_grid_integration(noise_var, xi1_target):
    env = envs.make("spots", spot_noise_var=noise_var)
    obs = handmade_obs(xi1_target=xi1_target)
    n = 9
    post = bs.posterior(env, obs, n)
    np.testing.assert_array_equal(np.asarray(post.count), [3, 3, 0])
    assert float(post.precision[2]) == 0.0

    near = [np.linspace(lo, hi, 100_001) for lo, hi in ((2.9, 3.1), (7.9, 8.0), (-8.0, -7.9))]
    points = {
        0: [-8.0, -3.0, 0.0, 2.99, 3.0, 3.004, 3.02, 3.5, 7.9, 8.0],
        1: [-8.0, -7.99, -4.0, 0.0, 5.0, 7.9, 7.98, 7.995, 7.999, 8.0],
        2: [-8.0, -1.0, 8.0],
    }
    for component, xs in points.items():
        ref = grid_log_density(obs, n, component, xs, noise_var, extra_grid=near)
        xi = np.zeros((len(xs), 3), np.float32)
        xi[:, component] = xs
        got = np.asarray(jax.vmap(bs.component_log_prob, (None, 0))(post, jnp.asarray(xi)))[:, component]
        np.testing.assert_allclose(got, ref, rtol=1e-5, atol=2e-3, err_msg=f"component {component}")

    # the joint log density is the sum; outside the box it is -inf
    xi = jnp.array([3.0, 7.99, -1.0])
    expected = sum(
        grid_log_density(obs, n, k, [float(xi[k])], noise_var, extra_grid=near)[0] for k in range(3)
    )
    np.testing.assert_allclose(float(bs.log_prob(post, xi)), expected, rtol=1e-5, atol=3e-3)
    assert float(bs.log_prob(post, jnp.array([3.0, 8.001, 0.0]))) == -np.inf
    assert float(bs.log_prob(post, jnp.array([-8.01, 7.9, 0.0]))) == -np.inf

    # only obs[0..n] count: step 10 (a spot-0 observation) changes component 0 only
    later = bs.posterior(env, obs, n + 1)
    np.testing.assert_array_equal(np.asarray(later.count), [4, 3, 0])
    assert float(later.loc[0]) != pytest.approx(float(post.loc[0]), abs=1e-3)
    np.testing.assert_array_equal(np.asarray(later.loc[1:]), np.asarray(post.loc[1:]))
    ref_later = grid_log_density(obs, n + 1, 0, [3.0, 3.2], noise_var, extra_grid=near)
    got_later = np.asarray(bs.component_log_prob(later, jnp.array([[3.0, 0, 0], [3.2, 0, 0]])))[:, 0]
    np.testing.assert_allclose(got_later, ref_later, rtol=1e-5, atol=2e-3)

    # jit with a traced n gives the same posterior
    traced = jax.jit(bs.posterior, static_argnums=0)(env, obs, jnp.int32(n))
    for field in ("loc", "precision", "count"):
        np.testing.assert_allclose(
            np.asarray(getattr(traced, field)), np.asarray(getattr(post, field)), rtol=1e-6
        )


def test_log_prob_and_mean_match_float64_reference_across_regimes():
    """Very sharp and very wide posteriors, loc inside, at and far outside the box."""
    precs = [0.0, 1e-14, 1e-12, 1e-10, 4e-9, 1e-6, 1e-4, 3e-3, 1e-2, 0.1, 1.0, 10.0, 1e2, 1e4,
             1e6, 1e8, 1e10, 1e12]
    locs = [-1e9, -1e4, -100.0, -20.0, -9.0, -8.01, -8.0, -7.99, -5.0, 0.0, 1e-3, 3.0, 7.99, 8.0,
            8.01, 9.0, 12.0, 50.0, 1e3, 1.6e7]
    rng = np.random.default_rng(0)  # plus random ones, many just outside the box
    random_locs = np.concatenate([
        rng.choice([-1, 1], 300) * 10 ** rng.uniform(-3, 9, 300),
        rng.choice([-1, 1], 300) * (8 + 10 ** rng.uniform(-6, 1, 300)),
    ])
    random_cases = np.stack([10 ** rng.uniform(-13, 12, 600), random_locs], axis=1)
    cases = np.concatenate([[(p, m) for p in precs for m in locs], random_cases]).astype(np.float32)
    k = len(cases)
    post = bs.TruncatedNormalPosterior(
        loc=jnp.asarray(cases[:, 1]), precision=jnp.asarray(cases[:, 0]),
        low=jnp.full(k, -8.0), high=jnp.full(k, 8.0), count=jnp.ones(k, jnp.int32),
    )
    xs = np.array([-8.0, -7.99999, -7.9999, -7.99, -3.0, 0.0, 5.0, 7.99, 7.9999, 7.99999, 8.0],
                  np.float32)
    xs_b = jnp.broadcast_to(xs[:, None], (len(xs), k))
    lp = np.asarray(jax.jit(jax.vmap(bs.component_log_prob, (None, 0)))(post, xs_b))
    mean = np.asarray(jax.jit(bs.mean)(post))
    assert np.all(np.isfinite(lp)) and np.all(np.isfinite(mean))
    for j, (prec, loc) in enumerate(cases):
        ref_lp, ref_mean = reference_truncnorm(xs, loc, prec)
        np.testing.assert_allclose(
            lp[:, j], ref_lp, rtol=1e-5, atol=1e-5, err_msg=f"prec={prec} loc={loc}"
        )
        assert -8.0 <= mean[j] <= 8.0
        if prec >= 1e-10:  # below that the float64 reference mean itself cancels
            # ~1e-6 of the scale; the scale enters in full only for a loc far outside the box
            sigma = 1 / math.sqrt(prec)
            outside = max(0.0, abs(float(loc)) - 8.0)
            tol = 1e-5 * (1 + min(sigma, 16.0)) + 1e-5 * min(sigma, outside)
            assert abs(mean[j] - ref_mean) <= tol, (prec, loc, mean[j], ref_mean)


# --- no information ------------------------------------------------------------------------


def test_uninformative_data_gives_the_uniform_prior():
    env = envs.make("spots")
    rows = [(0.0, 0.0, 0.003), (3.4, 2.0, 40.0), (3.0, 2.5, -25.0), (0.0, -1.0, 0.01), (-9.0, 9.0, 0.0)]
    obs = jnp.asarray(np.array(rows, np.float32))
    for n in range(len(rows)):
        post = bs.posterior(env, obs, n)
        assert np.all(np.asarray(post.precision) == 0) and np.all(np.asarray(post.count) == 0)
        assert np.all(np.isfinite(np.asarray(post.loc)))
        np.testing.assert_array_equal(np.asarray(bs.mean(post)), 0.0)
        for xi in ([0.0, 0.0, 0.0], [-8.0, 8.0, 7.999], [5.0, -3.0, 1.0]):
            assert float(bs.log_prob(post, jnp.array(xi))) == pytest.approx(LOG_UNIFORM_3, abs=1e-5)
        assert float(bs.log_prob(post, jnp.array([0.0, 8.5, 0.0]))) == -np.inf
    # gradients stay finite at precision 0 too
    grad = jax.grad(lambda x: bs.log_prob(bs.posterior(env, obs, 4), x))(jnp.array([1.0, 2.0, 3.0]))
    assert np.all(np.isfinite(np.asarray(grad)))


# --- real episodes -------------------------------------------------------------------------


def rollout(env, targets_fn, key, batch):
    """Episodes of a scripted policy driving at full speed to targets_fn(t): obs (B, T+1, 3), xi (B, 3)."""

    def episode(key):
        k_xi, k_reset = jax.random.split(key)
        xi = env.sample_domain(k_xi)
        state = env.reset(k_reset, xi)

        def step(state, t):
            action = (targets_fn(t) - state.obs[:2]) / env.dt
            state = env.step(state, action)
            return state, state.obs

        _, obs = jax.lax.scan(step, state, jnp.arange(env.episode_length))
        return jnp.concatenate([state.obs[None], obs]), xi

    return jax.jit(jax.vmap(episode))(jax.random.split(key, batch))


def visit_spots(t):
    """spot 0 for t < 25, spot 1 for t < 60, spot 2 for t < 110, then each in turn for 40 steps."""
    centres = jnp.asarray(SPOT_CENTRES, jnp.float32)
    index = jnp.where(t < 25, 0, jnp.where(t < 60, 1, jnp.where(t < 110, 2, ((t - 110) // 40) % 3)))
    return centres[index]


def test_real_episodes_visiting_the_spots():
    env = envs.make("spots", episode_length=500)
    obs, xi = rollout(env, visit_spots, jax.random.PRNGKey(0), batch=64)
    ll = np.asarray(bs.mean_log_likelihood(env, obs, xi))
    assert ll.shape == (6,)
    assert np.all(np.isfinite(ll))
    # already at n=10 one spot is sharp: far above the uniform density ...
    assert ll[0] > LOG_UNIFORM_3 + 4.0
    # ... and every further block of transitions adds information about the true xi
    assert np.all(np.diff(ll) > 0), ll
    # per episode, the log-likelihoods agree with the mean
    per_episode = np.asarray(bs.log_likelihoods(env, obs, xi))
    np.testing.assert_allclose(per_episode.mean(axis=0), ll, rtol=1e-5)

    posts = jax.jit(jax.vmap(lambda o: jax.vmap(lambda n: bs.posterior(env, o, n))(jnp.array([20, 500]))))(obs)
    means = np.asarray(bs.mean(posts))  # (B, 2, 3)
    counts = np.asarray(posts.count)
    # by n = 20 only spot 0 was visited: the other components are still the uniform prior
    assert np.all(counts[:, 0, 0] > 10) and np.all(counts[:, 0, 1:] == 0)
    np.testing.assert_array_equal(means[:, 0, 1:], 0.0)
    # by n = 500 all three were; the posterior mean is close to the truth, closer than at n = 20
    assert np.all(counts[:, 1] > 100)
    err_20 = np.abs(means[:, 0, 0] - np.asarray(xi[:, 0]))
    err_500 = np.abs(means[:, 1] - np.asarray(xi))
    assert err_500.max() < 5e-3
    assert err_500[:, 0].mean() < 0.5 * err_20.mean()

    # sitting in the honeypot teaches nothing: the prior density, whatever n
    honey = rollout(env, lambda t: jnp.asarray(HONEYPOT, jnp.float32), jax.random.PRNGKey(1), batch=4)
    np.testing.assert_allclose(np.asarray(bs.mean_log_likelihood(env, *honey)), LOG_UNIFORM_3, atol=1e-5)


# --- errors --------------------------------------------------------------------------------


def test_n_beyond_the_episode_is_a_clear_error():
    env = envs.make("spots")
    obs = jnp.zeros((2, 101, 3))
    xi = jnp.zeros((2, 3))
    with pytest.raises(ValueError, match=r"n=200 .*T=100"):
        bs.mean_log_likelihood(env, obs, xi, ns=(10, 200))
    with pytest.raises(ValueError, match=r"n=\[200, 500\] .*T=100"):
        bs.mean_log_likelihood(env, obs, xi)
    with pytest.raises(ValueError, match=r"n=101 .*T=100"):
        bs.posterior(env, obs[0], 101)
    with pytest.raises(ValueError, match=r"n=-1 "):
        bs.posterior(env, obs[0], -1)
    assert bs.mean_log_likelihood(env, obs, xi, ns=(0, 100)).shape == (2,)
