"""SpotsAndHoneypots semantics."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs

ENV = envs.make("spots")
XI = jnp.array([5.0, -3.0, 7.0])


def sample_alpha(position, n=4000, seed=0):
    """n independent alpha draws after stepping onto ``position`` (from itself, zero action)."""
    keys = jax.random.split(jax.random.PRNGKey(seed), n)

    def one(key):
        state = ENV.reset(key, XI)
        state = state.replace(obs=jnp.concatenate([jnp.asarray(position, jnp.float32), state.obs[2:]]))
        return ENV.step(state, jnp.zeros(2)).obs

    return np.asarray(jax.jit(jax.vmap(one))(keys))


def test_sizes_and_registry():
    assert (ENV.obs_size, ENV.action_size, ENV.xi_size, ENV.episode_length) == (3, 2, 3, 100)
    assert ENV.dt == 0.05
    with pytest.raises(ValueError, match="unknown environment 'nope'; allowed: .*spots"):
        envs.make("nope")
    with pytest.raises(ValueError, match="no option"):
        envs.make("spots", not_a_field=1)
    assert envs.make("spots", episode_length=500).episode_length == 500


@pytest.mark.parametrize("spot", [0, 1, 2])
def test_alpha_in_each_spot(spot):
    angle = math.radians((90.0, 210.0, 330.0)[spot])
    d = 0.5  # distance from the spot's centre
    centre = 6.0 * np.array([math.cos(angle), math.sin(angle)])
    position = centre + d * np.array([1.0, 0.0])
    alpha = sample_alpha(position)[:, 2]
    expected_mean = (1 - d / 2.0) * float(XI[spot])
    assert abs(alpha.mean() - expected_mean) < 0.002
    assert abs(alpha.var() - 1e-4) < 1e-5


def test_alpha_in_honeypot_and_elsewhere():
    centre = 4.0 * np.array([math.cos(math.radians(30)), math.sin(math.radians(30))])
    d = 1.0
    alpha = sample_alpha(centre + np.array([0.0, d]))[:, 2]
    assert abs(alpha.mean()) < 0.15
    assert abs(alpha.var() / ((1 - d / 2.0) ** 2 * 25.0) - 1.0) < 0.1
    far = sample_alpha([-8.0, 8.0])[:, 2]
    assert abs(far.mean()) < 0.002 and abs(far.var() - 1e-4) < 1e-5


def test_regions_geometry():
    assert int(ENV.region(jnp.array([0.0, 6.0]))) == 0
    assert int(ENV.region(jnp.array([0.0, 0.0]))) == -1
    assert int(ENV.region(ENV.honeypot_centre)) == 3
    assert int(ENV.region(jnp.array([0.0, 3.9]))) == -1  # just outside spot 0


def test_walls_and_action_clipping():
    state = ENV.reset(jax.random.PRNGKey(0), XI)
    for _ in range(30):
        state = ENV.step(state, jnp.array([1000.0, -5.0]))
    assert float(state.obs[0]) == pytest.approx(10.0)
    first = ENV.step(ENV.reset(jax.random.PRNGKey(0), XI), jnp.array([1000.0, 0.0]))
    assert float(first.obs[0]) == pytest.approx(0.05 * 25.0)  # clipped to 25
    assert float(first.info["control_cost"]) == pytest.approx(25.0**2)
    assert float(first.info["contact_cost"]) == 0.0


def test_done_and_determinism():
    def rollout(key):
        state = ENV.reset(key, ENV.sample_domain(key))

        def step(state, k):
            state = ENV.step(state, 10 * jax.random.normal(k, (2,)))
            return state, (state.obs, state.done)

        return jax.lax.scan(step, state, jax.random.split(key, ENV.episode_length))[1]

    obs1, done = jax.jit(rollout)(jax.random.PRNGKey(3))
    obs2, _ = jax.jit(rollout)(jax.random.PRNGKey(3))
    obs3, _ = jax.jit(rollout)(jax.random.PRNGKey(4))
    np.testing.assert_array_equal(obs1, obs2)
    assert not np.array_equal(obs1, obs3)
    assert not bool(done[:-1].any()) and bool(done[-1])


def test_sample_domain_range():
    xi = jax.vmap(ENV.sample_domain)(jax.random.split(jax.random.PRNGKey(0), 2000))
    assert xi.shape == (2000, 3)
    assert float(xi.min()) >= -8.0 and float(xi.max()) <= 8.0
    assert abs(float(xi.mean())) < 0.3
