"""envs.brax_adapter: a domcur env stepped by brax's training wrappers and trained by brax's PPO."""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.brax_adapter import BRAX_PMAP_AXIS, BraxEnv, _device_put_replicated, install_jax_compat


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


def test_step_keeps_the_metrics_wrappers_add():
    """brax's EvalWrapper adds metrics["reward"]; a step that dropped it broke ppo.train's scan."""
    from brax.envs.wrappers import training

    env = training.EvalWrapper(training.wrap(BraxEnv(envs.make("spots", episode_length=5)), episode_length=5))
    state = jax.jit(env.reset)(jax.random.split(jax.random.PRNGKey(0), 2))
    stepped = jax.jit(env.step)(state, jnp.ones((2, 2)))
    assert jax.tree.structure(stepped) == jax.tree.structure(state)
    assert set(stepped.metrics) == {"reward", "control_cost", "contact_cost"}
    np.testing.assert_allclose(np.asarray(stepped.metrics["control_cost"]), 2.0)


def _carry_types(tree):
    return jax.tree.map(lambda x: (x.shape, x.dtype, x.weak_type), tree)


@pytest.mark.parametrize("name", ["spots", pytest.param("findbox", marks=pytest.mark.mjx),
                                  pytest.param("fetchslide", marks=pytest.mark.mjx)])
def test_eval_wrapped_step_keeps_the_scan_carry(name):
    """What a trainer's scan needs of every env: step returns reset's pytree, shapes and dtypes.

    Traced only (jax.eval_shape), so the MJX envs cost no compile; spots also trains for real
    below, and benchmarks/peers.py runs brax's PPO on the MJX envs on the GPU."""
    from brax.envs.wrappers import training

    domcur_env = envs.make(name)
    env = training.EvalWrapper(training.wrap(BraxEnv(domcur_env), episode_length=domcur_env.episode_length))
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    state = jax.eval_shape(env.reset, keys)
    stepped = jax.eval_shape(env.step, state, jnp.zeros((2, domcur_env.action_size)))
    assert jax.tree.structure(stepped) == jax.tree.structure(state)
    assert _carry_types(stepped) == _carry_types(state)
    assert {"reward", "control_cost", "contact_cost"} <= set(stepped.metrics)


def test_device_put_replicated_stand_in():
    install_jax_compat()
    assert callable(jax.device_put_replicated)
    assert install_jax_compat() is False  # present now: nothing installed twice
    tree = {"w": jnp.arange(3.0), "n": jnp.int32(7)}
    out = _device_put_replicated(tree, jax.local_devices())
    n = len(jax.local_devices())
    np.testing.assert_array_equal(out["w"], np.tile(np.arange(3.0), (n, 1)))
    assert out["n"].shape == (n,) and out["n"].dtype == jnp.int32
    with pytest.raises(ValueError):
        _device_put_replicated(tree, [])
    # Placed as brax's pmapped epoch returns its state, so the epoch compiles once, not twice.
    epoch = jax.pmap(lambda t: jax.tree.map(lambda v: v + 1, t), axis_name=BRAX_PMAP_AXIS)
    assert jax.tree.map(lambda v: v.sharding, epoch(out)) == jax.tree.map(lambda v: v.sharding, out)


def _brax_ppo(env, num_timesteps: int, num_envs: int = 8, unroll_length: int = 10):
    """A tiny real run of brax's own PPO with evaluations (the EvalWrapper path)."""
    from brax.training.agents.ppo import networks
    from brax.training.agents.ppo import train as ppo

    install_jax_compat()
    progress = []
    small = functools.partial(networks.make_ppo_networks, policy_hidden_layer_sizes=(16,),
                              value_hidden_layer_sizes=(16,))
    _, params, _ = ppo.train(
        BraxEnv(env), num_timesteps=num_timesteps, num_envs=num_envs, episode_length=env.episode_length,
        unroll_length=unroll_length, batch_size=num_envs, num_minibatches=2, num_updates_per_batch=1,
        num_evals=2, num_eval_envs=4, network_factory=small, seed=0,
        progress_fn=lambda step, metrics: progress.append((step, dict(metrics))),
    )
    return params, progress


def _check_run(progress, num_timesteps):
    (step0, first), (step1, last) = progress
    assert step0 == 0 and step1 >= num_timesteps
    assert last["training/sps"] > 0
    # The eval episodes ran through the adapter and summed its costs.
    assert {"eval/episode_control_cost", "eval/episode_contact_cost"} <= set(last)
    assert np.isfinite(last["eval/episode_control_cost"]) and last["eval/episode_control_cost"] > 0


def test_brax_ppo_trains_on_spots():
    params, progress = _brax_ppo(envs.make("spots"), num_timesteps=3000)
    _check_run(progress, 3000)
    assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(params))
