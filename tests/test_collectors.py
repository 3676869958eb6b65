"""domcur_jax.evaluation.collectors and arm_collectors: shapes, xi, and that every transition is the env's own.

The findbox reaching test compiles MJX on the CPU (~30-60 s cold, much less with the
persistent cache); the two MJX tests (reaching, sweeps) are marked mjx.
"""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from domcur_jax.evaluation import arm_collectors as A
from domcur_jax.evaluation import collectors as C
from domcur_jax.evaluation.dataset import TransitionDataset, split


@pytest.fixture(scope="module")
def spots():
    return envs.make("spots")


def alpha_z_scores(env, positions, alpha, xi):
    """(alpha - mean) / std under the env's law, for positions (..., 2) with their episode's xi."""
    flat_pos = positions.reshape(-1, 2)
    flat_xi = np.broadcast_to(xi[:, None], positions.shape[:-1] + (3,)).reshape(-1, 3)
    mean, var = jax.vmap(env.alpha_mean_and_var)(jnp.asarray(flat_pos), jnp.asarray(flat_xi))
    return (alpha.reshape(-1) - np.asarray(mean)) / np.sqrt(np.asarray(var))


def test_uniform_transitions_are_independent_true_env_transitions(spots):
    n, t = 64, 50
    u = C.collect_uniform(spots, n, jax.random.PRNGKey(0), num_steps=t)
    assert isinstance(u, C.IndependentTransitions)
    assert u.obs.shape == (n, t, 3) and u.next_obs.shape == (n, t, 3) and u.actions.shape == (n, t, 2)
    assert u.xi.shape == (n, 3) and np.all(np.abs(u.xi) <= 8) and len(np.unique(u.xi[:, 0])) == n
    # start positions: uniform over the arena, independent of the previous transition
    pos = u.obs[..., :2].reshape(-1, 2)
    assert np.all(np.abs(pos) <= spots.arena_half_width)
    np.testing.assert_allclose(pos.mean(0), 0.0, atol=0.35)  # std of the mean ~0.1
    np.testing.assert_allclose(pos.std(0), 20 / np.sqrt(12), rtol=0.05)
    quadrant = (pos[:, 0] > 0) * 2 + (pos[:, 1] > 0)
    np.testing.assert_allclose(np.bincount(quadrant, minlength=4) / len(pos), 0.25, atol=0.035)
    consecutive = np.corrcoef(u.obs[:, :-1, 0].ravel(), u.obs[:, 1:, 0].ravel())[0, 1]
    assert abs(consecutive) < 0.1
    # actions uniform over the action box; s' = clip(s + dt a)
    a = u.actions.reshape(-1, 2)
    assert np.all(np.abs(a) <= spots.action_limit)
    np.testing.assert_allclose(a.std(0), 25 / np.sqrt(3), rtol=0.06)
    expected = np.clip(u.obs[..., :2] + spots.dt * u.actions, -10, 10)
    np.testing.assert_allclose(u.next_obs[..., :2], expected, atol=1e-5)
    # alpha of s and of s' follows the env's law at their positions with the episode's xi
    for states in (u.obs, u.next_obs):
        z = alpha_z_scores(spots, states[..., :2], states[..., 2], u.xi)
        assert np.all(np.abs(z) < 6.0)
        assert abs(z.mean()) < 0.06 and abs(z.std() - 1.0) < 0.05
    in_spot = np.asarray(jax.vmap(spots.region)(jnp.asarray(pos))) >= 0
    assert 0.05 < in_spot.mean() < 0.2  # spots and honeypot cover 4 * 4 pi / 400 = 12.6 % of the arena
    # layout helpers
    obs_seq = u.observations()
    assert obs_seq.shape == (n, 2 * t, 3)
    np.testing.assert_array_equal(obs_seq[:, 0::2], u.obs)
    np.testing.assert_array_equal(obs_seq[:, 1::2], u.next_obs)
    train, held = split(u, 0.75, jax.random.PRNGKey(1))
    assert (train.num_episodes, held.num_episodes) == (48, 16)
    assert isinstance(train, C.IndependentTransitions) and train.next_obs.shape == (48, t, 3)
    short = C.truncate(u, 10)
    assert short.obs.shape == (n, 10, 3) and short.next_obs.shape == (n, 10, 3)
    # same key, same data
    again = C.collect_uniform(spots, n, jax.random.PRNGKey(0), num_steps=t)
    np.testing.assert_array_equal(again.next_obs, u.next_obs)


def assert_spots_chain(env, ds):
    """obs[:, t + 1] is env.step(obs[:, t], a_t): positions follow x' = clip(x + dt a)."""
    np.testing.assert_array_equal(ds.obs[:, 0, :2], 0.0)  # the reset position
    expected = np.clip(ds.obs[:, :-1, :2] + env.dt * ds.actions, -10, 10)
    np.testing.assert_allclose(ds.obs[:, 1:, :2], expected, atol=1e-5)
    z = alpha_z_scores(env, ds.obs[..., :2], ds.obs[..., 2], ds.xi)
    assert np.all(np.abs(z) < 6.0)


def test_random_collector_action_std_is_sigma(spots):
    ds = C.collect_random(spots, 5.0, 40, jax.random.PRNGKey(2), batch_size=16)  # 3 chunks, cut to 40
    assert isinstance(ds, TransitionDataset)
    assert ds.obs.shape == (40, 101, 3) and ds.actions.shape == (40, 100, 2) and ds.xi.shape == (40, 3)
    assert len(np.unique(ds.xi[:, 0])) == 40
    np.testing.assert_allclose(ds.actions.reshape(-1, 2).std(0), 5.0, rtol=0.03)
    np.testing.assert_allclose(ds.actions.reshape(-1, 2).mean(0), 0.0, atol=0.3)  # std of the mean 0.08
    assert_spots_chain(spots, ds)
    wide, info = C.collect_random(spots, 20.0, 8, jax.random.PRNGKey(3), return_info=True)
    a = wide.actions.reshape(-1, 2)
    assert np.all(np.abs(a) <= 25.0) and np.mean(np.abs(a) == 25.0) > 0.1  # stored as applied (clipped)
    assert info["control_cost"].shape == (8, 100)
    np.testing.assert_allclose(info["control_cost"], np.sum(wide.actions**2, -1), rtol=1e-5)
    assert_spots_chain(spots, wide)


def test_policy_collector_runs_a_trained_state():
    from domcur_jax.train import make_train
    from experiments.configs import presets

    train_env = envs.make("spots")
    config = dataclasses.replace(presets.get("spots", "cpu").train, num_envs=8)
    init_fn, train_step = make_train(train_env, config, buffer_episodes=16)
    ts, _ = train_step(init_fn(jax.random.PRNGKey(0)))
    assert int(ts.iteration) == 1
    env = envs.make("spots", episode_length=30)  # evaluation episodes may differ from training ones
    ds, info = C.collect_policy(env, config, ts, 10, jax.random.PRNGKey(4), batch_size=4, return_info=True)
    assert ds.obs.shape == (10, 31, 3) and ds.actions.shape == (10, 30, 2) and ds.xi.shape == (10, 3)
    assert info["control_cost"].shape == (10, 30)
    assert len(np.unique(ds.xi[:, 0])) == 10 and np.all(np.abs(ds.xi) <= 8)
    assert np.all(np.abs(ds.actions) <= 25.0) and ds.actions.std() > 1.0
    assert_spots_chain(env, ds)
    again = C.collect_policy(env, config, ts, 10, jax.random.PRNGKey(4), batch_size=4)
    np.testing.assert_array_equal(again.obs, ds.obs)
    view = C.rollout_view(ds, info)
    assert view.obs.shape == (31, 10, 3) and view.info["control_cost"].shape == (30, 10)


def test_collectors_refuse_the_wrong_environment(spots):
    with pytest.raises(ValueError, match="findbox"):
        A.collect_random_reach(spots, 2, jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="sigma must be > 0"):
        C.collect_random(spots, 0.0, 2, jax.random.PRNGKey(0))


@pytest.mark.mjx
def test_findbox_reaching_moves_the_hand_to_its_target():
    from envs.panda_findbox import PandaFindBox
    from experiments.configs.presets import FINDBOX_START

    env = PandaFindBox(episode_length=60, **FINDBOX_START)
    targets = A.reach_targets(env, jax.random.PRNGKey(0), 500)
    lo, hi = np.asarray(targets).min(0), np.asarray(targets).max(0)
    assert lo[0] >= 0.5 and hi[0] <= 0.7 and lo[1] >= -0.4 and hi[1] <= 0.4 and lo[2] >= 0.05 and hi[2] <= 0.2
    # episode 0: a free-space target, the box far away; episode 1: into the top of a box
    xi = jnp.array([[0.6, 0.35], [0.6, 0.0]])
    goal = jnp.array([[0.55, -0.2, 0.12]])
    targets = jnp.concatenate([goal, A.box_reach_targets(env, xi[1:])])
    np.testing.assert_allclose(targets[1], [0.6, 0.0, 0.17], atol=1e-6)
    q_star = A.solve_ik(env, targets)
    np.testing.assert_allclose(A.ee_positions_host(env, q_star), targets, atol=0.01)  # IK reaches both
    np.testing.assert_allclose(A.ee_positions_host(env, q_star[:1]), np.asarray(env.ee_position_at(q_star[0]))[None],
                               atol=1e-5)  # host kinematics = the env's
    ds, info = A.collect_reach(env, targets, xi, jax.random.PRNGKey(1), batch_size=2, return_info=True)
    assert ds.obs.shape == (2, 61, 14) and ds.actions.shape == (2, 60, 7) and ds.xi.shape == (2, 2)
    assert np.all(np.isfinite(ds.obs)) and np.all(np.abs(ds.actions) <= env.action_limit)
    ee = A.ee_positions_host(env, ds.obs[..., :7])  # (2, 61, 3)
    start, end = (np.linalg.norm(ee[0, k] - np.asarray(goal[0])) for k in (0, -1))
    assert end < 0.3 * start, (start, end)
    d_box = np.linalg.norm(ee[1] - np.asarray(targets[1]), axis=-1)
    assert d_box.min() < 0.5 * d_box[0]
    assert info["box_contact_force"][1].max() > 0  # pressed on the box ...
    assert info["box_contact_force"][0].max() == 0  # ... which the free reach never touched


@pytest.mark.mjx
def test_sweeps_cross_the_box_range_at_box_height_whatever_the_box():
    """Sweep paths start at the start pose's hand and run at box height across the range
    (the first paths checked by geometry); the collected actions do not depend on xi until
    the hand meets a box, and a box on the way is met while one far away is not."""
    from envs.panda_findbox import PandaFindBox
    from experiments.configs.presets import FINDBOX_START

    env = PandaFindBox(episode_length=150, **FINDBOX_START)
    paths = A.sweep_paths(env, jax.random.PRNGKey(0), 64)
    assert paths.shape == (64, 151, 3)
    start = A.ee_positions_host(env, np.asarray(env.q_init))
    np.testing.assert_allclose(paths[:, 0], np.broadcast_to(start, (64, 3)), atol=1e-6)
    low = paths[:, :, 2] <= A.SWEEP_Z[1] + 1e-6  # the sweep itself, after the approach
    assert np.all(paths[:, -1, 2] >= A.SWEEP_Z[0] - 1e-6) and np.all(low[:, -1])
    swept_y = np.where(low, paths[:, :, 1], np.nan)
    assert np.nanmin(swept_y) < -0.4 and np.nanmax(swept_y) > 0.4  # sides of the box range
    assert {-1.0, 1.0} == set(np.sign(paths[:, -1, 1]).tolist())  # both directions
    # Three sweeps along one path: the box far away, on the way, far away again.
    path = A.sweep_paths(env, jax.random.PRNGKey(3), 1)
    sweeping = np.flatnonzero(path[0, :, 2] <= A.SWEEP_Z[1] + 1e-6)
    assert sweeping.size > 30
    on_the_way = np.clip(path[0, sweeping[2 * sweeping.size // 3], :2], [0.5, -0.4], [0.7, 0.4])
    xi = jnp.array([[0.6, 3.0], on_the_way, [0.6, 3.0]], jnp.float32)
    q_path = np.repeat(A.joint_paths(env, path), 3, axis=0)
    run = A._path_runner(env, 3, "auto", A.SWEEP_OMEGA)
    obs, actions, info = jax.device_get(run(jax.random.PRNGKey(1), xi, jnp.asarray(q_path)))
    touched = info["box_contact_force"] > 0
    assert not touched[0].any() and touched[1].any()
    first = int(touched[1].argmax())
    np.testing.assert_array_equal(actions[1, :first], actions[0, :first])  # blind to xi before contact
    np.testing.assert_array_equal(actions[2], actions[0])
    ee = A.ee_positions_host(env, obs[0, ::10, :7])
    assert np.linalg.norm(ee - path[0, ::10], axis=-1).max() < 0.15  # the hand follows its path, with some lag
