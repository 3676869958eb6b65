"""The findbox box fit (domcur_jax.evaluation.box_fit) on hand-made contacts with exact answers,
and its host geometry against MuJoCo's own distances (no MJX stepping)."""
import functools

import jax
import mujoco
import numpy as np
import pytest

import envs
from domcur_jax.evaluation import box_fit as bf
from experiments.configs import presets

H = 0.1  # the box's half size
GRID = bf.FitGrid((0.5, 0.7), (-0.4, 0.4), 0.005)
TIGHT = 1e-4  # m: touch tolerance of the hand-made contacts (the grid adds its own slack)
# Box positions where the start pose's hand (FINDBOX_START) presses 2 mm into one face.
HAND_ON_PLUS_X = (0.078, -0.599)
HAND_ON_MINUS_Y = (0.341, -0.406)


def _evidence(points, free=(), free_radius=0.0):
    """One episode: each contact point a touch group of its own, each free sphere a free group."""
    points = np.asarray(points, np.float32).reshape(1, -1, 1, 3)
    m = points.shape[1]
    free = np.asarray(free, np.float32).reshape(1, -1, 1, 3) if len(free) else np.zeros((1, 1, 1, 3), np.float32)
    s = free.shape[1]
    return bf.Evidence(points, np.zeros((1, m, 1), np.float32), np.ones((1, m, 1), bool),
                       np.full((1, m), TIGHT, np.float32), np.full((1, m), TIGHT, np.float32),
                       free, np.full((1, s, 1), free_radius, np.float32), np.full((1, s, 1), len(free) > 0),
                       np.zeros((1, s), np.float32))


def _fit(ev):
    return jax.device_get(bf.fit_box(ev, GRID, H))


def _stack(*evidence):
    """Episodes of different sizes in one batch, padded with invalid members."""
    def pad(a, m, axis):
        width = [(0, 0)] * a.ndim
        width[axis] = (0, m - a.shape[axis])
        return np.pad(a, width)

    fields = []
    for i, name in enumerate(bf.Evidence._fields):
        group_axis = 1
        size = max(e[i].shape[group_axis] for e in evidence)
        fields.append(np.concatenate([pad(np.asarray(e[i]), size, group_axis) for e in evidence]))
    return bf.Evidence(*fields)


# Contacts: two on the +x face and one on the +y face of the box at (0.6, 0.1).
TWO_FACES = [(0.7, 0.05, 0.1), (0.7, 0.15, 0.05), (0.62, 0.2, 0.1)]
# Only the +x face: x = 0.6 is pinned, y anywhere in [0.05, 0.15] keeps both points on the face.
ONE_FACE = [(0.7, 0.05, 0.1), (0.7, 0.15, 0.1)]
# A free sphere (r 0.02) the box's +y face must stay clear of: y <= 0.12 on the grid.
CLEAR_OF = [(0.65, 0.2385, 0.1)]


def test_contacts_on_two_adjacent_faces_pin_the_box():
    fit = _fit(_evidence(TWO_FACES))
    np.testing.assert_allclose(fit.estimate[0], (0.6, 0.1), atol=1e-6)
    assert fit.feasible_points[0] == 1 and fit.consistent[0]
    assert fit.spread[0] < 1e-6


def test_one_face_leaves_the_other_coordinate_to_the_free_motion():
    open_fit = _fit(_evidence(ONE_FACE))
    np.testing.assert_allclose(open_fit.estimate[0], (0.6, 0.1), atol=1e-5)
    ys = np.arange(0.05, 0.15 + 1e-9, 0.005)  # the feasible grid points, all at x = 0.6
    assert open_fit.feasible_points[0] == len(ys)
    np.testing.assert_allclose(open_fit.spread[0], np.abs(ys - 0.1).mean(), atol=1e-5)

    fit = _fit(_evidence(ONE_FACE, CLEAR_OF, free_radius=0.02))
    ys = np.arange(0.05, 0.12 + 1e-9, 0.005)
    assert fit.feasible_points[0] == len(ys)
    np.testing.assert_allclose(fit.estimate[0], (0.6, np.median(ys)), atol=1e-5)
    np.testing.assert_allclose(fit.spread[0], np.abs(ys - np.median(ys)).mean(), atol=1e-5)


def test_a_box_between_grid_points_keeps_its_nearest_grid_point_feasible():
    xi = np.array([0.6012, 0.1013])  # 1.2 and 1.3 mm off the grid
    points = np.array(TWO_FACES) + np.array([*(xi - (0.6, 0.1)), 0.0])
    fit = _fit(_evidence(points))
    assert fit.consistent[0]
    assert np.linalg.norm(fit.estimate[0] - xi) <= GRID.resolution / np.sqrt(2)


def test_the_estimate_is_the_geometric_median_not_the_mean():
    points = np.array([[0.0, 0.0], [1.0, 0.0], [10.0, 0.0], [0.0, 1.0], [0.0, 10.0]], np.float32)
    median = np.asarray(bf._geometric_median(points, np.ones(5, np.float32)))
    gradient = sum((median - p) / np.linalg.norm(median - p) for p in points if np.linalg.norm(median - p) > 1e-6)
    assert np.linalg.norm(gradient) < 1e-3  # the sum of unit vectors vanishes at the median
    assert np.linalg.norm(median - points.mean(axis=0)) > 1.0


def test_inconsistent_contacts_fall_back_to_the_least_squares_point():
    # 0.25 m apart in y at x = 0.7: no box holds both. The least squares split the breach in y
    # (0.025 m each) and leave x anywhere the points stay within the box's x extent, [0.6, 0.7].
    fit = _fit(_evidence([(0.7, 0.1, 0.1), (0.7, 0.35, 0.1)]))
    assert not fit.consistent[0] and fit.feasible_points[0] == 0 and fit.violation[0] > 0
    np.testing.assert_allclose(fit.estimate[0], (0.65, 0.225), atol=1e-5)
    xs = np.arange(0.6, 0.7 + 1e-9, 0.005)
    np.testing.assert_allclose(fit.spread[0], np.abs(xs - 0.65).mean(), atol=1e-5)


def test_no_evidence_gives_the_prior_median_and_batches_agree_with_single_fits():
    two, one = _evidence(TWO_FACES), _evidence(ONE_FACE, CLEAR_OF, 0.02)
    nothing = two._replace(touch_valid=np.zeros_like(two.touch_valid))  # no valid contact, no free sphere
    batch = _stack(two, one, nothing)
    fit = jax.device_get(bf.fit_box(batch, GRID, H, batch_size=2))
    for i, ev in enumerate((two, one, nothing)):
        alone = _fit(ev)
        np.testing.assert_allclose(fit.estimate[i], alone.estimate[0], atol=1e-6)
        assert fit.feasible_points[i] == alone.feasible_points[0]
    np.testing.assert_allclose(fit.estimate[2], (0.6, 0.0), atol=1e-5)
    assert fit.feasible_points[2] == len(GRID.xs) * len(GRID.ys)
    for power_of_two in (False, True):
        packed = bf.pack(batch, power_of_two)
        assert packed.touch.shape[1] == (4 if power_of_two else 3)  # the most contact points of an episode: 3
        np.testing.assert_allclose(jax.device_get(bf.fit_box(packed, GRID, H)).estimate, fit.estimate, atol=1e-6)


def test_touched_faces_and_edges_on_synthetic_contacts():
    box = np.array([[0.6, -0.1], [0.6, -0.1], [0.6, -0.1]])
    points = np.array([
        [(0.7, -0.05, 0.1), (0.7, -0.15, 0.05), (0.55, -0.2, 0.1), (0.62, -0.1, 0.2)],  # +x twice, -y, top
        [(0.5, 0.0, 0.1), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)],  # on the -x/+y vertical edge
        [(0.7, -0.1, 0.1), (0.9, 0.3, 0.1), (0.6, -0.1, 0.1), (0.0, 0.0, 0.0)],  # padding, far, inside
    ])[:, :, None]  # (N=3, T=4, P=1, 3)
    valid = np.array([[1, 1, 1, 1], [1, 0, 0, 0], [0, 1, 1, 0]], bool)[:, :, None]
    faces = bf.touched_faces(points, box[:, None, None], H, valid)
    per_step = faces[0, :, 0]
    np.testing.assert_array_equal(per_step, [[1, 0, 0, 0, 0], [1, 0, 0, 0, 0], [0, 0, 0, 1, 0], [0, 0, 0, 0, 1]])
    np.testing.assert_array_equal(bf.episode_faces(faces), [[1, 0, 0, 1, 1], [0, 1, 1, 0, 0], [0, 0, 0, 0, 0]])
    np.testing.assert_array_equal(bf.edges_touched(faces), [2, 2, 0])


@functools.lru_cache(maxsize=1)
def _env():
    return envs.make("findbox", **presets.FINDBOX_START)


def test_box_contact_points_lie_on_the_face_the_hand_presses():
    env = _env()
    q = np.broadcast_to(np.asarray(env.q_init), (2, 1, 7))
    xi = np.array([HAND_ON_PLUS_X, HAND_ON_MINUS_Y])
    points, valid = bf.box_contact_points(env, q, xi, np.ones((2, 1), bool))
    assert valid[:, 0].any(axis=-1).all()
    faces = bf.episode_faces(bf.touched_faces(points, xi[:, None, None], H, valid))
    np.testing.assert_array_equal(faces, [[1, 0, 0, 0, 0], [0, 0, 0, 1, 0]])
    none, none_valid = bf.box_contact_points(env, q, xi, np.zeros((2, 1), bool))  # no step asked for
    assert not none_valid.any()


def test_robot_spheres_give_mujocos_distance_to_the_box_within_half_their_spacing():
    env, spacing = _env(), 0.01
    q = np.asarray(env.q_init)
    centres, radii = bf.robot_spheres(env, q[None, None], spacing)
    model = env.mj_model
    data = mujoco.MjData(model)
    data.qpos[:] = q
    rng = np.random.default_rng(0)
    robot = [model.geom(n).id for n in env.colliding_geoms]
    box = model.geom("box").id
    for xi in np.array(HAND_ON_PLUS_X) + rng.uniform(-0.03, 0.03, (6, 2)):
        data.mocap_pos[0] = (*xi, H)
        mujoco.mj_forward(model, data)
        fromto = np.zeros(6)
        exact = min(mujoco.mj_geomDistance(model, data, g, box, 1.0, fromto) for g in robot)
        sd = bf._signed_distance(centres[0, 0], np.array([xi[0]], np.float32), np.array([xi[1]], np.float32), H)
        sampled = float(np.min(np.asarray(sd)[:, 0, 0] - radii))
        assert exact - 1e-4 <= sampled <= exact + spacing / 2, (xi, exact, sampled)


def test_free_groups_allow_depth_next_to_contact_steps_only():
    spheres = np.zeros((1, 4, 2, 3), np.float32)
    spheres[..., 0], spheres[..., 2] = 0.6, 0.1  # inside every box of the grid's region
    contact = np.array([[False, True, False]])  # step 1: states 1 and 2 touch it; state 3 is the last
    (c, r, valid, depth), dropped = bf.free_groups(spheres, np.array([0.01, 0.01], np.float32), contact, GRID, H)
    np.testing.assert_allclose(depth[0], [bf.FREE_SLACK, bf.MAX_PENETRATION, bf.MAX_PENETRATION, bf.MAX_PENETRATION])
    assert valid.all() and dropped == 0
    far = spheres.copy()
    far[..., 2] = 0.5  # 0.3 m above the box: constrains nothing, left out
    assert not bf.free_groups(far, np.array([0.01, 0.01], np.float32), contact, GRID, H)[0][2].any()


@pytest.mark.parametrize("resolution", [0.0, -0.01])
def test_fit_grid_refuses_a_bad_resolution(resolution):
    with pytest.raises(ValueError, match="resolution"):
        bf.FitGrid((0.5, 0.7), (-0.4, 0.4), resolution)


def test_the_split_benchmark_bins_episodes_by_contact_steps_and_edges():
    from benchmarks import findbox_table1_split as split

    steps = np.array([0, 1, 5, 6, 20, 21, 50, 51, 200])
    np.testing.assert_array_equal(split.step_bin_labels(steps),
                                  ["0", "1-5", "1-5", "6-20", "6-20", "21-50", "21-50", "51+", "51+"])
    np.testing.assert_array_equal(split.edge_bin_labels(np.array([0, 1, 2, 3, 4])), ["0", "1", "2", "3+", "3+"])
    table = split.split_by(np.array(["a", "b", "a"], object), ["a", "b", "c"], {"error": np.array([1.0, 2.0, 3.0])})
    assert table == {"a": {"episodes": 2, "fraction": 2 / 3, "error": 2.0},
                     "b": {"episodes": 1, "fraction": 1 / 3, "error": 2.0},
                     "c": {"episodes": 0, "fraction": 0.0, "error": None}}


@pytest.mark.parametrize("argv, message", [
    (["--collectors", "nope"], "unknown collector(s) nope"),
    (["--collectors", "domain_curiosity"], "need their policy's run directory in --runs"),
    (["--resolution", "0"], "--resolution must be in (0, 0.05]"),
    (["--episodes", "0"], "--episodes must be a positive integer"),
])
@pytest.mark.filterwarnings("ignore:JAX's backend already started")  # the MJX flags: nothing steps here
def test_the_split_benchmark_refuses_bad_input_in_one_line(argv, message, tmp_path, capsys):
    from benchmarks import findbox_table1_split as split

    try:
        code = split.main([*argv, "--out", str(tmp_path / "out.json")])
    except SystemExit as exit_:  # argparse's own checks exit from parse_args
        code = exit_.code
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out.json").exists()


@pytest.mark.mjx  # forward kinematics through MJX
def test_the_split_benchmarks_identifier_inputs_add_the_residual_and_the_hand_position():
    """Against per-step references: the residual s_t - nominal(s_{t-1}, a_{t-1}) (zero at t = 0)
    and the tool centre point by MuJoCo's own CPU kinematics."""
    from benchmarks import findbox_table1_split as split
    from domcur_jax.evaluation import arm_collectors as arm
    from domcur_jax.evaluation.dataset import TransitionDataset

    env = _env()
    rng = np.random.default_rng(0)
    q = np.asarray(env.q_init) + 0.2 * rng.standard_normal((2, 4, 7))
    obs = np.concatenate([q, rng.standard_normal((2, 4, 7))], -1).astype(np.float32)
    actions = rng.uniform(-1, 1, (2, 3, 7)).astype(np.float32)
    data = TransitionDataset(obs=obs, actions=actions, xi=np.zeros((2, 2), np.float32))
    assert split.with_identifier_inputs(env, data, "transitions") is data
    residual = np.zeros_like(obs)
    for i, t in np.ndindex(2, 3):
        residual[i, t + 1] = obs[i, t + 1] - np.asarray(env.nominal_next_obs(obs[i, t], actions[i, t]))
    hand = arm.ee_positions_host(env, q)
    expected = {"residual": [residual], "hand": [hand], "residual_hand": [residual, hand]}
    for inputs, extra in expected.items():
        got = np.asarray(split.with_identifier_inputs(env, data, inputs).obs)
        np.testing.assert_allclose(got, np.concatenate([obs, *extra], -1), rtol=1e-5, atol=1e-5, err_msg=inputs)
