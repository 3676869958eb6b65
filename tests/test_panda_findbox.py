"""PandaFindBox: kinematics, controller tracking, contact, limits, determinism.

Everything that steps the physics goes through one jitted rollout (compiled once per test
session and cached on disk), with a fixed length of 100 control steps (2 s). On the 2-core
dev CPU the file takes ~2.5 min cold / ~1.5 min warm; with
XLA_FLAGS=--xla_disable_hlo_passes=fusion ~75 s cold / ~15 s warm (see the CPU note in
envs/panda_findbox.py). The rollout's policy is a generic "PD toward a joint target plus an open-loop
sequence", a = clip(kp·(q_target − q) − kd·q̇ + u_t), which covers open-loop and reaching
motions with the same compiled code.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs.panda_findbox import (
    ASSET_PATH, BOX_HALF_SIZE, JOINT_VELOCITY_LIMITS, READY_POSE, ROBOT_GEOMS, PandaFindBox,
)

pytestmark = pytest.mark.mjx  # MuJoCo-MJX physics: run in the `-m mjx` process (conftest.py)

T = 100
# Joint configuration whose tool centre point is at (0.55, 0, 0.11): inside a box at x = 0.6,
# y = 0 (found by damped least-squares IK on the model; the reach beside the box checks it).
Q_IN_BOX = np.array([0.0, 0.447, 0.0, -2.012, 0.0, 2.203, 0.785], np.float32)
# Target whose tool centre point would be 4 cm below the table top at (0.45, 0).
Q_INTO_TABLE = np.array([0.0, 0.716, 0.0, -2.056, 0.0, 2.241, 0.785], np.float32)
XI_HIT = np.array([0.6, 0.0], np.float32)  # in the reaching path
XI_MISS = np.array([0.6, 0.35], np.float32)  # beside it
XI_MISS_2 = np.array([0.55, -0.35], np.float32)

# Stated tolerances for free-space tracking of the commanded (q, q̇) after one control step.
FREE_Q_TOL = 5e-4  # rad
FREE_QD_TOL = 2e-3  # rad/s


@pytest.fixture(scope="module")
def env() -> PandaFindBox:
    return PandaFindBox()


@pytest.fixture(scope="module")
def rollout(env):
    return _rollout_fn(env)


def _rollout_fn(env):
    @jax.jit
    def run(xi, key, q_target, kp, kd, u, t0):
        state = env.reset(key, xi)
        state = state.replace(t=jnp.asarray(t0, jnp.int32))

        def body(s, u_t):
            q, qd = s.obs[:7], s.obs[7:]
            a = kp * (q_target - q) - kd * qd + u_t
            nominal = env.nominal_next_obs(s.obs, a)
            q_ref, qd_ref = nominal[:7], nominal[7:]
            s2 = env.step(s, a)
            box_f, table_f = env.contact_forces(s2)
            out = {
                "obs": s2.obs,
                "action": a,
                "residual_ratio": jnp.linalg.norm(s2.obs - nominal) / jnp.linalg.norm(s2.obs - s.obs),
                "q_err": jnp.max(jnp.abs(s2.obs[:7] - q_ref)),
                "qd_err": jnp.max(jnp.abs(s2.obs[7:] - qd_ref)),
                "contact_cost": s2.info["contact_cost"],
                "control_cost": s2.info["control_cost"],
                "box_force": box_f,
                "table_force": table_f,
                "box": env.box_position(s2),
                "ee": env.ee_position(s2),
                "done": s2.done,
                "t": s2.t,
                "reward": s2.reward,
            }
            return s2, out

        _, outs = jax.lax.scan(body, state, u)
        return outs

    def call(xi, q_target=None, kp=0.0, kd=0.0, u=None, key=0, t0=0):
        q_target = np.asarray(READY_POSE if q_target is None else q_target, np.float32)
        u = np.zeros((T, 7), np.float32) if u is None else np.asarray(u, np.float32)
        outs = run(
            jnp.asarray(xi, jnp.float32), jax.random.PRNGKey(key), jnp.asarray(q_target),
            jnp.float32(kp), jnp.float32(kd), jnp.asarray(u), jnp.int32(t0),
        )
        return jax.tree.map(np.asarray, outs)

    return call


def _sinusoid(amplitude: float = 3.0) -> np.ndarray:
    t = np.arange(T) * 0.02
    return np.stack([amplitude * np.sin(2 * math.pi * 0.5 * t + j) for j in range(7)], -1)


def _reach(rollout, xi):
    return rollout(xi, q_target=Q_IN_BOX, kp=16.0, kd=8.0)


# --- model file ---------------------------------------------------------------------------


def _dh(a, d, alpha, theta):
    ca, sa, ct, st = math.cos(alpha), math.sin(alpha), math.cos(theta), math.sin(theta)
    return np.array(
        [
            [ct, -st, 0, a],
            [st * ca, ct * ca, -sa, -d * sa],
            [st * sa, ct * sa, ca, d * ca],
            [0, 0, 0, 1],
        ]
    )


def test_kinematics_match_published_dh(env):
    """Flange pose of the MJCF equals Franka's modified-DH chain at random configurations."""
    dh = [(0, 0.333, 0), (0, 0, -math.pi / 2), (0, 0.316, math.pi / 2), (0.0825, 0, math.pi / 2),
          (-0.0825, 0.384, -math.pi / 2), (0, 0, math.pi / 2), (0.088, 0, math.pi / 2)]
    m = env.mj_model
    d = mujoco.MjData(m)
    hand = m.body("hand").id
    rng = np.random.default_rng(0)
    lo, hi = env.joint_range.T
    for q in [np.zeros(7), np.array(READY_POSE)] + [rng.uniform(lo, hi) for _ in range(5)]:
        d.qpos[:7] = q
        mujoco.mj_forward(m, d)
        pose = np.eye(4)
        for (a, dd, alpha), theta in zip(dh, q):
            pose = pose @ _dh(a, dd, alpha, theta)
        pose = pose @ _dh(0, 0.107, 0, 0)
        np.testing.assert_allclose(d.xpos[hand], pose[:3, 3], atol=1e-6)
        # The hand's z axis is the flange's z axis.
        np.testing.assert_allclose(d.xmat[hand].reshape(3, 3)[:, 2], pose[:3, 2], atol=1e-6)


def test_published_limits_and_masses(env):
    lo, hi = env.joint_range.T
    # Franka's published joint position limits (rad) and torque limits (N m).
    franka_hi = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]
    franka_lo = [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]
    np.testing.assert_allclose(hi, franka_hi, atol=1e-6)
    np.testing.assert_allclose(lo, franka_lo, atol=1e-6)
    np.testing.assert_allclose(env.torque_limit, [87, 87, 87, 87, 12, 12, 12])
    assert np.all(env.mj_model.jnt_limited[:7])
    masses = [env.mj_model.body(f"link{i}").mass[0] for i in range(1, 8)]
    np.testing.assert_allclose(
        masses, [4.970684, 0.646926, 3.228604, 3.587895, 1.225946, 1.666555, 0.735522], rtol=1e-6
    )
    assert env.box_half_size == BOX_HALF_SIZE == 0.1
    assert np.all(env.mj_model.geom_type[env._robot_geom] == mujoco.mjtGeom.mjGEOM_CAPSULE)
    assert env.mj_model.nmesh == 0


def test_bad_config_is_rejected():
    with pytest.raises(ValueError, match="kp"):
        PandaFindBox(kp=(1.0, 2.0))
    with pytest.raises(ValueError, match="substeps"):
        PandaFindBox(substeps=0)


# --- protocol -------------------------------------------------------------------------------


def test_sizes_reset_and_domain(env):
    assert (env.name, env.obs_size, env.action_size, env.xi_size) == ("findbox", 14, 7, 2)
    assert env.episode_length == 250 and env.dt == pytest.approx(0.02)
    xi = jax.jit(jax.vmap(env.sample_domain))(jax.random.split(jax.random.PRNGKey(0), 512))
    xi = np.asarray(xi)
    assert xi.shape == (512, 2)
    assert xi[:, 0].min() >= 0.5 and xi[:, 0].max() <= 0.7
    assert xi[:, 1].min() >= -0.4 and xi[:, 1].max() <= 0.4
    assert xi[:, 0].std() > 0.04 and xi[:, 1].std() > 0.15  # spread over the ranges

    state = jax.jit(env.reset)(jax.random.PRNGKey(1), jnp.asarray(XI_HIT))
    assert state.obs.shape == (14,) and state.xi.shape == (2,)
    np.testing.assert_allclose(state.obs[:7], READY_POSE, atol=1e-6)
    np.testing.assert_array_equal(state.obs[7:], 0.0)
    np.testing.assert_allclose(env.box_position(state)[:2], XI_HIT)
    assert not bool(state.done) and int(state.t) == 0
    assert set(state.info) >= {"control_cost", "contact_cost"}
    # The start pose's tool centre point is clear of every possible box.
    ee = np.asarray(jax.jit(env.ee_position)(state))
    np.testing.assert_allclose(ee, [0.307, 0.0, 0.487], atol=2e-3)
    assert ee[0] < 0.5 - BOX_HALF_SIZE


def test_step_outputs_and_done(rollout, env):
    out = rollout(XI_MISS, u=_sinusoid(), t0=env.episode_length - 60)
    assert out["obs"].shape == (T, 14)
    np.testing.assert_array_equal(out["t"], np.arange(T) + env.episode_length - 59)
    np.testing.assert_array_equal(out["done"], out["t"] >= env.episode_length)
    assert out["done"][59] and not out["done"][58]
    np.testing.assert_array_equal(out["reward"], 0.0)
    clipped = np.clip(out["action"], -env.action_limit, env.action_limit)
    np.testing.assert_allclose(out["control_cost"], (clipped**2).sum(-1), rtol=1e-5)
    assert np.all(out["contact_cost"] >= 0) and np.all(np.isfinite(out["obs"]))


# --- controller and contact -----------------------------------------------------------------


def test_free_motion_tracks_command(rollout, env):
    """Away from box and table the arm ends each step where it was sent."""
    out = rollout(np.array([0.7, -0.4]), u=_sinusoid())
    assert np.all(out["contact_cost"] == 0.0), "test motion must stay contact-free"
    assert out["obs"][:, 7:].std(0).min() > 0.1, "all joints should actually move"
    assert out["q_err"].max() < FREE_Q_TOL
    assert out["qd_err"].max() < FREE_QD_TOL


def test_free_motion_residual_is_under_a_thousandth_of_the_state_change(rollout):
    """``nominal_next_obs`` is where free motion goes: what a residual model predicts is contact."""
    out = rollout(np.array([0.7, -0.4]), u=_sinusoid())
    assert np.all(out["contact_cost"] == 0.0)
    assert out["residual_ratio"].max() < 1e-3, out["residual_ratio"].max()
    pushed = _reach(rollout, XI_HIT)
    assert pushed["residual_ratio"][pushed["box_force"] > 1.0].min() > 1e-2


def test_pushing_into_box_raises_tracking_error_and_contact_cost(rollout):
    hit, miss = _reach(rollout, XI_HIT), _reach(rollout, XI_MISS)
    # Beside the box: no contact, the reach is tracked, the hand gets near the target point.
    assert np.all(miss["contact_cost"] == 0.0)
    assert miss["q_err"].max() < FREE_Q_TOL and miss["qd_err"].max() < FREE_QD_TOL
    assert miss["ee"][-1][2] < 0.13
    # Into the box: the hand stops on its top face, contact builds up and tracking suffers.
    touching = hit["box_force"] > 1.0
    assert touching.sum() > 20
    assert hit["contact_cost"].max() > 5.0
    assert hit["table_force"].max() == 0.0
    # contact_cost averages the substeps, contact_forces reads the last one: same in steady push.
    assert np.all(hit["contact_cost"][touching] > 0)
    assert 0.8 < np.median(hit["contact_cost"][touching] / hit["box_force"][touching]) < 1.2
    assert hit["qd_err"][touching].min() > 10 * FREE_QD_TOL
    assert hit["q_err"][touching].max() > FREE_Q_TOL
    assert hit["ee"][-1][2] > 2 * BOX_HALF_SIZE - 0.01  # held up by the box top (z = 0.2)
    # The box (infinitely heavy) does not move: it stays at ξ, standing on the table.
    expected_box = np.broadcast_to([*XI_HIT, BOX_HALF_SIZE], (T, 3))
    np.testing.assert_allclose(hit["box"], expected_box, atol=1e-7)


def test_pressing_on_table_counts_as_contact(rollout):
    out = rollout(XI_MISS, q_target=Q_INTO_TABLE, kp=16.0, kd=8.0)
    touching = out["table_force"] > 1.0
    assert touching.sum() > 20 and out["box_force"].max() == 0.0
    assert np.all(out["contact_cost"][touching] > 0)
    assert out["qd_err"][touching].min() > 5 * FREE_QD_TOL
    assert out["ee"][:, 2].min() > -0.01  # the table holds the hand up (soft contact: mm)


def test_xi_changes_transitions_only_through_contact(rollout):
    hit, miss, miss2 = _reach(rollout, XI_HIT), _reach(rollout, XI_MISS), _reach(rollout, XI_MISS_2)
    # Two boxes the arm never touches: identical arm trajectories.
    np.testing.assert_allclose(miss["obs"], miss2["obs"], atol=1e-5)
    # A box in the way: identical until the first contact, different afterwards.
    first = int(np.argmax(hit["contact_cost"] > 0))
    assert 10 < first < T - 20
    np.testing.assert_allclose(hit["obs"][:first], miss["obs"][:first], atol=1e-5)
    assert np.abs(hit["obs"][first + 5 :] - miss["obs"][first + 5 :]).max() > 1e-2


def test_joint_limits_hold(rollout, env):
    lo, hi = env.joint_range.T
    vmax = np.array(JOINT_VELOCITY_LIMITS)
    saturate = np.full((T, 7), env.action_limit)
    rng = np.random.default_rng(0)
    cases = [
        rollout(np.array([0.7, 0.4]), u=saturate),
        rollout(np.array([0.7, 0.4]), u=-saturate),
        rollout(np.array([0.5, 0.0]), u=rng.uniform(-3, 3, (T, 7)) * env.action_limit),
    ]
    reached = np.zeros(7, bool)
    for out in cases:
        q, qd = out["obs"][:, :7], out["obs"][:, 7:]
        assert np.all(np.isfinite(out["obs"]))
        assert np.all(q >= lo - 1e-3) and np.all(q <= hi + 1e-3)
        assert np.all(np.abs(qd) <= vmax + 0.05)
        reached |= (q.max(0) > hi - 0.1) | (q.min(0) < lo + 0.1)
    assert reached.sum() >= 4, "the saturating commands should drive joints up to their limits"


def test_deterministic_for_fixed_inputs(rollout, env):
    a = rollout(XI_HIT, q_target=Q_IN_BOX, kp=16.0, kd=8.0, u=_sinusoid(1.0), key=3)
    b = rollout(XI_HIT, q_target=Q_IN_BOX, kp=16.0, kd=8.0, u=_sinusoid(1.0), key=3)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    keys = jax.random.split(jax.random.PRNGKey(7), 2)
    x1, x2 = env.sample_domain(keys[0]), env.sample_domain(keys[0])
    np.testing.assert_array_equal(x1, x2)
    assert not np.array_equal(x1, env.sample_domain(keys[1]))


def test_vmap_matches_single_rollout(rollout, env):
    """The protocol functions batch under jax.vmap (the GPU path) and agree with unbatched runs."""
    xis = jnp.asarray(np.stack([XI_HIT, XI_MISS]))
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    action = jnp.asarray(_sinusoid()[:1].repeat(2, 0))

    @jax.jit
    def batched(keys, xis, action):
        states = jax.vmap(env.reset)(keys, xis)
        return jax.vmap(env.step)(states, action)

    out = batched(keys, xis, action)
    assert out.obs.shape == (2, 14) and out.info["contact_cost"].shape == (2,)
    for i, xi in enumerate([XI_HIT, XI_MISS]):
        single = rollout(xi, u=_sinusoid())
        np.testing.assert_allclose(out.obs[i], single["obs"][0], atol=1e-5)


# --- the fast physics settings against the earlier, slower ones ------------------------------

# The settings before the collision pairs were pruned and the solver iterations lowered.
REFERENCE_PHYSICS = dict(solver_iterations=6, ls_iterations=8, substeps=4, colliding_geoms=ROBOT_GEOMS)
# Stated tolerances of the defaults against REFERENCE_PHYSICS over the 2 s scenarios below:
# well inside one free-motion tracking step (FREE_Q_TOL, FREE_QD_TOL).
SETTINGS_Q_TOL = 1e-4  # rad
SETTINGS_QD_TOL = 1e-3  # rad/s
SETTINGS_CONTACT_RTOL = 0.02  # mean contact cost over the scenario


@pytest.fixture(scope="module")
def reference_rollout():
    return _rollout_fn(PandaFindBox(**REFERENCE_PHYSICS))


@pytest.mark.parametrize("scenario", ["free", "box", "table"])
def test_default_physics_match_the_reference_settings(rollout, reference_rollout, scenario):
    """Free motion, pushing into the box and pressing on the table, as with the old settings."""
    cases = {
        "free": dict(xi=np.array([0.7, -0.4]), u=_sinusoid()),
        "box": dict(xi=XI_HIT, q_target=Q_IN_BOX, kp=16.0, kd=8.0),
        "table": dict(xi=XI_MISS, q_target=Q_INTO_TABLE, kp=16.0, kd=8.0),
    }
    new, ref = rollout(**cases[scenario]), reference_rollout(**cases[scenario])
    touching = (ref["contact_cost"] > 1.0).sum()
    assert touching == 0 if scenario == "free" else touching > 20
    np.testing.assert_allclose(new["obs"][:, :7], ref["obs"][:, :7], rtol=0, atol=SETTINGS_Q_TOL)
    np.testing.assert_allclose(new["obs"][:, 7:], ref["obs"][:, 7:], rtol=0, atol=SETTINGS_QD_TOL)
    np.testing.assert_allclose(new["contact_cost"].mean(), ref["contact_cost"].mean(),
                               rtol=SETTINGS_CONTACT_RTOL, atol=1e-6)
    np.testing.assert_array_equal(new["contact_cost"] > 1.0, ref["contact_cost"] > 1.0)


def test_geoms_without_collision_pairs_cannot_reach_box_or_table(env):
    """Robot geoms left out of ``colliding_geoms`` stay clear of the table and of every box
    position, over random configurations in the joint range (the pairs are not needed)."""
    m = mujoco.MjModel.from_xml_path(str(ASSET_PATH))
    box = m.geom("box").id
    # One box covering all box positions: x in 0.5 +- 0.1 .. 0.7 +- 0.1, y in +-0.4 +- 0.1.
    m.body_pos[m.body("box").id] = [
        sum(env.box_x_range) / 2, sum(env.box_y_range) / 2, BOX_HALF_SIZE]
    m.geom_size[box] = [
        (env.box_x_range[1] - env.box_x_range[0]) / 2 + BOX_HALF_SIZE,
        (env.box_y_range[1] - env.box_y_range[0]) / 2 + BOX_HALF_SIZE, BOX_HALF_SIZE]
    d = mujoco.MjData(m)
    lo, hi = env.joint_range.T
    rng = np.random.default_rng(0)
    left_out = [m.geom(g).id for g in ROBOT_GEOMS if g not in env.colliding_geoms]
    clearance = np.inf
    fromto = np.zeros(6)
    for q in rng.uniform(lo - 1e-3, hi + 1e-3, (20000, 7)):
        d.qpos[:7] = q
        mujoco.mj_kinematics(m, d)
        for g in left_out:
            for other in (box, m.geom("table").id):
                clearance = min(clearance, mujoco.mj_geomDistance(m, d, g, other, 1.0, fromto))
    assert clearance > 0.02, f"a geom without collision pairs came within {clearance:.3f} m"
    # Those geoms have no collision bits in the env's model; the others keep theirs.
    for g in ROBOT_GEOMS:
        gid = env.mj_model.geom(g).id
        assert (env.mj_model.geom_contype[gid] != 0) == (g in env.colliding_geoms), g
