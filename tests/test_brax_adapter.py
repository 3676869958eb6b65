"""envs.brax_adapter: a domcur env stepped the way brax's training wrappers step it."""
import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs.brax_adapter import BraxEnv


def test_spots_through_brax_training_wrappers():
    from brax.envs.wrappers import training

    spots = envs.make("spots", episode_length=5)
    env = training.wrap(BraxEnv(spots), episode_length=5)
    assert (env.observation_size, env.action_size, env.backend) == (3, 2, "jax")
    batch = 4
    state = jax.jit(env.reset)(jax.random.split(jax.random.PRNGKey(0), batch))
    assert state.obs.shape == (batch, 3) and state.info["xi"].shape == (batch, 3)
    xi0 = np.asarray(state.info["xi"])
    assert len(np.unique(xi0[:, 0])) == batch  # xi sampled per environment at reset
    step = jax.jit(env.step)
    action = jnp.full((batch, 2), 20.0)
    observations, dones = [], []
    for _ in range(7):
        state = step(state, action)
        observations.append(np.asarray(state.obs))
        dones.append(np.asarray(state.done))
    # Moving at 20 per axis for dt 0.05: +1 per step, reset after 5 steps.
    np.testing.assert_allclose(observations[0][:, :2], 1.0, atol=1e-6)
    np.testing.assert_allclose(observations[3][:, :2], 4.0, atol=1e-6)
    assert dones[4].all() and not dones[3].any()
    np.testing.assert_allclose(observations[4][:, :2], 0.0, atol=1e-6)  # auto-reset to the start
    np.testing.assert_allclose(observations[5][:, :2], 1.0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(state.metrics["control_cost"]), 800.0)
    np.testing.assert_array_equal(np.asarray(state.info["xi"]), xi0)
