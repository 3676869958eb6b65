"""Evaluation summaries on hand-made rollouts with known answers."""
import functools
from types import SimpleNamespace

import numpy as np

import envs
from envs import fetch_slide
from experiments import summaries
from experiments.configs import presets


def test_first_true_step_is_one_based_and_zero_when_never():
    flags = np.array([[0, 0, 1], [1, 0, 1], [1, 0, 0]], bool)  # (T=3, B=3)
    np.testing.assert_array_equal(summaries.first_true_step(flags), [2, 0, 1])


HAND_ON_PLUS_X, HAND_ON_MINUS_Y = (0.078, -0.599), (0.341, -0.406)


@functools.lru_cache(maxsize=1)
def _findbox():
    return envs.make("findbox", **presets.FINDBOX_START)


def _findbox_rollout(box, table, xi):
    """A findbox rollout whose arm stays at the start pose; ``box``/``table`` forces (T, B)."""
    env = _findbox()
    T, B = box.shape
    obs = np.zeros((T + 1, B, 14), np.float32)
    obs[..., :7] = env.q_init
    return SimpleNamespace(obs=obs, xi=np.asarray(xi, np.float32),
                           info={"box_contact_force": box, "contact_cost": box + table})


def test_findbox_summary_counts_box_contacts_not_table_contacts():
    T, B = 5, 4
    box = np.zeros((T, B), np.float32)
    box[2, 0] = 3.0  # episode 0 touches at step 3
    box[0, 1] = 1.0  # episode 1 at step 1
    box[4, 3] = 2.0  # episode 3 at step 5
    table = np.zeros((T, B), np.float32)
    table[:, 2] = 5.0  # episode 2 only rubs the table
    rollout = _findbox_rollout(box, table, [(0.6, 0.0)] * B)
    s = summaries.findbox_summary(_findbox(), rollout)
    assert s["box_touched_fraction"] == 0.75
    assert s["mean_steps_to_first_contact"] == 3.0  # (3 + 1 + 5) / 3
    assert s["median_steps_to_first_contact"] == 3.0
    assert s["box_contact_step_fraction"] == 3 / (T * B)
    assert s["table_contact_step_fraction"] == T / (T * B)
    assert s["mean_box_contact_steps"] == 0.75 and s["median_box_contact_steps"] == 1.0
    none = _findbox_rollout(0 * box, table, [(0.6, 0.0)] * B)
    assert summaries.findbox_summary(_findbox(), none)["mean_steps_to_first_contact"] is None
    assert summaries.findbox_summary(_findbox(), none)["median_steps_to_first_contact"] is None


def test_findbox_summary_counts_the_box_faces_each_episode_touched():
    # The start pose's hand presses 2 mm into the box's +x face (box at HAND_ON_PLUS_X) or its
    # -y face (HAND_ON_MINUS_Y), as in tests/test_box_fit.py; the box at (0.6, 0) is nowhere near it.
    T, B = 3, 4
    box = np.zeros((T, B), np.float32)
    box[1:, 0] = 4.0  # +x face, two steps
    box[0, 1] = 4.0  # -y face, one step
    box[:, 3] = 4.0  # a force with no geometric contact at that pose: no face
    xi = [HAND_ON_PLUS_X, HAND_ON_MINUS_Y, (0.6, 0.0), (0.6, 0.0)]
    rollout = _findbox_rollout(box, 0 * box, xi)
    rollout.obs[0, :, 0] += 1.5  # the reset state swings the hand away: a step's contact is read at its end state
    s = summaries.findbox_summary(_findbox(), rollout)
    assert s["edges_touched_mean"] == 0.5
    assert s["edges_touched_fractions"] == {"0": 0.5, "1": 0.5, "2": 0.0, "3+": 0.0}
    assert s["box_top_touched_fraction"] == 0.0
    assert s["mean_box_contact_steps"] == (2 + 1 + 0 + 3) / 4


def test_fetchslide_summary_uses_the_xy_displacement_threshold():
    T, B = 4, 3
    obs = np.zeros((T + 1, B, 12), np.float32)
    tol = fetch_slide.PUCK_MOVED_TOL
    obs[2:, 0, 6] = 2 * tol  # episode 0: moves in x at step 2
    obs[1:, 1, 8] = 1.0  # episode 1: lifted in z only, does not count
    obs[4, 2, 7] = 0.5 * tol  # episode 2: below the threshold
    s = summaries.fetchslide_summary(None, SimpleNamespace(obs=obs))
    assert s["puck_moved_fraction"] == 1 / 3
    assert s["mean_steps_to_puck_moved"] == 2.0
    np.testing.assert_allclose(s["mean_final_puck_displacement_m"], (2 * tol + 0.5 * tol) / 3, rtol=1e-6)
