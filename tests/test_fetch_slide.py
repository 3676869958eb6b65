"""FetchSlide (MJX) behaviour tests, kept small for a 2-core CPU.

Every physics test goes through one compiled function (``rollout``: reset_to + a 20-step scan,
jax.lax.map over 3 environments), so the file compiles MJX once.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("mujoco.mjx")

from envs import fetch_slide  # noqa: E402
from envs.fetch_slide import FetchSlide  # noqa: E402

pytestmark = pytest.mark.mjx  # MuJoCo-MJX physics: run in the `-m mjx` process (conftest.py)

B, T = 3, 20
GOAL_XY = jnp.array([0.4, 0.0])
FAR_PUCK_XY = jnp.array([[0.7, -0.5]] * B)  # out of the gripper's way


@pytest.fixture(scope="module")
def env():
    return FetchSlide()


@pytest.fixture(scope="module")
def rollout(env):
    """(xi (B,1), puck_xy (B,2), actions (B,T,4)[, t0 (B,)]) -> (start states, T-step trajectory).

    t0 sets the start's step counter (to reach the episode's end in a short scan).
    """

    def one(args):
        xi, puck_xy, actions, t0 = args
        start = env.reset_to(xi, puck_xy, GOAL_XY).replace(t=t0)

        def body(state, action):
            state = env.step(state, action)
            return state, state

        _, trajectory = jax.lax.scan(body, start, actions)
        return start, trajectory

    compiled = jax.jit(lambda *args: jax.lax.map(one, args))

    def run(xi, puck_xy, actions, t0=(0,) * B):
        args = (xi, puck_xy, actions)
        out = compiled(*(jnp.asarray(a, jnp.float32) for a in args), jnp.asarray(t0, jnp.int32))
        return jax.device_get(out)

    return run


def push_actions():
    """Push +x at full speed for 5 steps with closed fingers, then hold still."""
    actions = np.zeros((B, T, 4), np.float32)
    actions[:, :5, 0] = 1.0
    actions[:, :, 3] = -1.0
    return actions


# --- sizes, reset, domain -----------------------------------------------------------------
def test_sizes_and_reset_distribution(env):
    assert (env.name, env.obs_size, env.action_size, env.xi_size) == ("fetchslide", 12, 4, 1)
    assert env.episode_length == 50 and env.dt == pytest.approx(0.04)
    assert env.mj_model.opt.timestep * env.substeps == pytest.approx(env.dt)

    keys = jax.random.split(jax.random.PRNGKey(0), 256)
    xis = jax.vmap(env.sample_domain)(keys)
    assert xis.shape == (256, 1)
    assert float(xis.min()) >= 0.05 and float(xis.max()) <= 0.45
    assert float(xis.max() - xis.min()) > 0.3  # actually spread over the range

    states = jax.jit(jax.vmap(env.reset))(keys, xis)
    assert states.obs.shape == (256, 12) and states.xi.shape == (256, 1)
    assert states.obs.dtype == jnp.float32
    np.testing.assert_allclose(states.obs[:, 0:3], np.tile(env.gripper_home, (256, 1)), atol=1e-6)
    np.testing.assert_array_equal(states.obs[:, 3:6], 0.0)
    np.testing.assert_array_equal(states.obs[:, 9:12], 0.0)
    puck = fetch_slide.puck_position(states)
    dist = np.linalg.norm(puck[:, :2] - np.asarray(env.gripper_home[:2]), axis=1)
    assert dist.min() >= 0.06 - 1e-6 and dist.max() <= 0.1 + 1e-6
    np.testing.assert_allclose(puck[:, 2], 0.02, atol=1e-6)
    goal = fetch_slide.goal_position(states)
    assert np.all(np.abs(goal[:, 0] - 0.4) <= 0.3 + 1e-6) and np.all(np.abs(goal[:, 1]) <= 0.3 + 1e-6)
    assert goal[:, 0].std() > 0.1 and goal[:, 1].std() > 0.1
    np.testing.assert_allclose(states.reward, -np.linalg.norm(puck - goal, axis=1), rtol=1e-5)
    assert not np.any(states.done) and np.all(states.t == 0)
    assert not np.any(fetch_slide.puck_moved(states))


def test_reset_is_deterministic_per_key(env):
    reset = jax.jit(env.reset)
    xi = jnp.array([0.2])
    a, b = reset(jax.random.PRNGKey(3), xi), reset(jax.random.PRNGKey(3), xi)
    c = reset(jax.random.PRNGKey(4), xi)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a.obs, c.obs)


def test_only_geom_friction_is_batched(env):
    xis = jnp.array([[0.05], [0.3], [0.45]])
    # out_axes=None on every other field: vmap raises if any of them depended on xi.
    models = jax.vmap(env.domain_model, out_axes=env.model_in_axes())(xis)
    base = env.mjx_model
    assert models.geom_friction.shape == (3,) + base.geom_friction.shape
    table, puck = env._ids["table"], env._ids["puck_geom"]
    for i, xi in enumerate(np.asarray(xis)[:, 0]):
        f = np.asarray(models.geom_friction[i])
        np.testing.assert_allclose(f[[table, puck], 0], xi, rtol=1e-6)
        others = np.ones(f.shape, bool)
        others[[table, puck], 0] = False
        np.testing.assert_array_equal(f[others], np.asarray(base.geom_friction)[others])
    shared = models.replace(geom_friction=base.geom_friction)
    for x, y in zip(jax.tree.leaves(shared), jax.tree.leaves(base), strict=True):
        np.testing.assert_array_equal(x, y)

    # The check has teeth: a domain model that also touches another field is rejected.
    def leaky(xi):
        return env.domain_model(xi).replace(body_mass=base.body_mass * xi[0])

    with pytest.raises(ValueError):
        jax.vmap(leaky, out_axes=env.model_in_axes())(xis)


# --- physics ------------------------------------------------------------------------------
def test_lower_friction_slides_further_and_contacts_use_xi(env, rollout):
    xis = np.array([[0.05], [0.2], [0.45]], np.float32)
    puck_xy = np.array([[0.07, 0.0]] * B, np.float32)  # just ahead of the fingers
    start, traj = rollout(xis, puck_xy, push_actions())
    final = traj.obs[:, -1]
    slide = final[:, 6] - start.obs[:, 6]
    assert np.all(np.isfinite(traj.obs))
    assert np.all(fetch_slide.puck_moved(jax.tree.map(lambda x: x[:, -1], traj)))
    # Strictly monotone, with margin: lower friction, further.
    assert slide[0] > 1.3 * slide[1] > 1.3 * 1.3 * slide[2] > 0.25
    # The gripper is the same in all three (it stopped at 5 x 0.05 = 0.25 m).
    np.testing.assert_allclose(final[:, 0], 0.25, atol=0.01)
    # At the highest friction the puck has come to rest by the end of the episode.
    assert abs(final[2, 9]) < 0.02
    # Puck-table contacts of the MJX data carry exactly xi.
    contact = traj.physics.data._impl.contact
    for i in range(B):
        g = np.asarray(contact.geom[i, -1])
        pair = ((g[:, 0] == env._ids["puck_geom"]) & (g[:, 1] == env._ids["table"])) | (
            (g[:, 1] == env._ids["puck_geom"]) & (g[:, 0] == env._ids["table"])
        )
        assert pair.any()
        np.testing.assert_allclose(np.asarray(contact.friction[i, -1])[pair, 0], xis[i, 0], rtol=1e-6)
    # Same inputs, same bits.
    start2, traj2 = rollout(xis, puck_xy, push_actions())
    for x, y in zip(jax.tree.leaves(traj), jax.tree.leaves(traj2)):
        np.testing.assert_array_equal(x, y)


def test_gripper_follows_commanded_displacement(env, rollout):
    move = np.array(
        [[0.8, 0.3, 0.2, -1.0], [-0.5, -0.6, 0.4, 1.0], [0.0, 0.0, -1.0, 0.0]], np.float32
    )
    actions = np.zeros((B, T, 4), np.float32)
    actions[:, :10] = move[:, None]
    actions[:, 10:, 3] = move[:, None, 3]  # then hold still, keeping the gripper command
    xis = np.full((B, 1), 0.2, np.float32)
    start, traj = rollout(xis, FAR_PUCK_XY, actions)
    grip = traj.obs[:, :, 0:3]
    home = np.asarray(env.gripper_home)
    # Steady-state per-step displacement = 0.05 * action (after a one-step lag).
    per_step = np.diff(grip[:, 2:10], axis=1)
    np.testing.assert_allclose(per_step[:2], np.broadcast_to(0.05 * move[:2, None, :3], per_step[:2].shape), atol=3e-3)
    # After holding still, the gripper sits at home + the summed commands.
    np.testing.assert_allclose(grip[:2, -1], home + 10 * 0.05 * move[:2, :3], atol=2e-3)
    np.testing.assert_allclose(traj.obs[:2, -1, 3:6], 0.0, atol=0.02)
    # Commanding down clamps at the workspace floor: fingertips stay off the table.
    assert grip[2, :, 2].min() > 0.036 and grip[2, -1, 2] < 0.039
    np.testing.assert_allclose(grip[2, -1, :2], home[:2], atol=2e-3)
    assert np.all(traj.info["contact_cost"] >= 0.0)
    # Gripper command: -1 closed, +1 fully open, 0 half open.
    fingers = env.finger_positions(jax.tree.map(lambda x: x[:, -1], traj))
    np.testing.assert_allclose(fingers, [[0.0, 0.0], [0.04, 0.04], [0.02, 0.02]], atol=2e-3)
    # The puck far away was not touched, and the task reward is -|puck - goal|.
    np.testing.assert_allclose(traj.obs[:, -1, 6:9], start.obs[:, 6:9], atol=1e-3)
    expected = -np.linalg.norm(traj.obs[:, :, 6:9] - traj.physics.goal, axis=-1)
    np.testing.assert_allclose(traj.reward, expected, rtol=1e-5)
    np.testing.assert_allclose(traj.info["control_cost"][:, 0], np.sum(move**2, axis=1), rtol=1e-6)
    assert not np.any(traj.done) and np.array_equal(traj.t[0], np.arange(1, T + 1))


def test_nominal_next_obs_is_the_commanded_gripper_motion_and_leaves_the_puck(env, rollout):
    actions = np.zeros((B, T, 4), np.float32)
    actions[:, :, :3] = [0.8, -0.4, 0.2]
    start, traj = rollout(np.full((B, 1), 0.2, np.float32), FAR_PUCK_XY, actions)
    obs = np.concatenate([start.obs[:, None], traj.obs], axis=1)  # (B, T+1, 12)
    nominal = np.asarray(jax.vmap(jax.vmap(env.nominal_next_obs))(obs[:, :-1], actions))
    step = 0.05 * np.array([0.8, -0.4, 0.2])
    np.testing.assert_allclose(nominal[..., 0:3], obs[:, :-1, 0:3] + step, rtol=0, atol=1e-6)
    np.testing.assert_allclose(nominal[..., 3:6], np.broadcast_to(step / env.dt, nominal[..., 3:6].shape), rtol=1e-6)
    np.testing.assert_array_equal(nominal[..., 6:], obs[:, :-1, 6:])
    # Once the gripper moves at the commanded speed, the residual of its part is its lag alone.
    moving = slice(5, T)
    residual = np.abs(obs[:, 1:, 0:3] - nominal[..., 0:3])[:, moving]
    assert residual.max() < 0.1 * np.abs(step).max()
    clipped = np.asarray(env.nominal_next_obs(obs[0, 0], jnp.array([3.0, 0.0, 0.0, 0.0])))
    np.testing.assert_allclose(clipped[0], obs[0, 0, 0] + 0.05, atol=1e-6)


def test_random_and_extreme_actions_stay_finite_and_nan_does_not_crash(env, rollout):
    key = jax.random.PRNGKey(7)
    k1, k2 = jax.random.split(key)
    # Extreme (+-1 corners, plus out-of-range values that get clipped) at both ends of xi.
    actions = np.asarray(2.0 * jnp.sign(jax.random.normal(k1, (B, T, 4))))
    puck_xy = np.asarray(0.08 * jax.random.normal(k2, (B, 2)))
    xis = np.array([[0.05], [0.45], [0.25]], np.float32)
    t0 = np.array([0, 30, 40])  # episodes 1 and 2 reach episode_length = 50 inside the scan
    start, traj = rollout(xis, puck_xy, actions, t0)
    np.testing.assert_array_equal(traj.done, (t0[:, None] + np.arange(1, T + 1)) >= 50)
    assert np.all(np.isfinite(traj.obs)) and np.all(fetch_slide.is_finite(traj))
    assert np.all(np.isfinite(traj.info["contact_cost"])) and np.all(traj.info["contact_cost"] >= 0)
    np.testing.assert_allclose(traj.info["control_cost"], 4.0)  # clipped to +-1 per component
    assert np.abs(traj.obs[:, :, 8] - 0.02).max() < 0.05  # the puck stays on the table

    # A NaN action breaks only its own environment, visibly, and raises nothing.
    actions = push_actions()
    actions[0, 3, :] = np.nan
    start, traj = rollout(xis, np.array([[0.07, 0.0]] * B, np.float32), actions)
    finite = np.asarray(fetch_slide.is_finite(traj))
    assert finite[0, :3].all() and not finite[0, 3:].any()
    assert finite[1:].all()
