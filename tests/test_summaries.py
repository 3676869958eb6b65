"""Evaluation summaries on hand-made rollouts with known answers."""
from types import SimpleNamespace

import numpy as np

from envs import fetch_slide
from experiments import summaries


def test_first_true_step_is_one_based_and_zero_when_never():
    flags = np.array([[0, 0, 1], [1, 0, 1], [1, 0, 0]], bool)  # (T=3, B=3)
    np.testing.assert_array_equal(summaries.first_true_step(flags), [2, 0, 1])


def test_findbox_summary_counts_box_contacts_not_table_contacts():
    T, B = 5, 4
    box = np.zeros((T, B), np.float32)
    box[2, 0] = 3.0  # episode 0 touches at step 3
    box[0, 1] = 1.0  # episode 1 at step 1
    box[4, 3] = 2.0  # episode 3 at step 5
    table = np.zeros((T, B), np.float32)
    table[:, 2] = 5.0  # episode 2 only rubs the table
    rollout = SimpleNamespace(info={"box_contact_force": box, "contact_cost": box + table})
    s = summaries.findbox_summary(None, rollout)
    assert s["box_touched_fraction"] == 0.75
    assert s["mean_steps_to_first_contact"] == 3.0  # (3 + 1 + 5) / 3
    assert s["median_steps_to_first_contact"] == 3.0
    assert s["box_contact_step_fraction"] == 3 / (T * B)
    assert s["table_contact_step_fraction"] == T / (T * B)
    none = SimpleNamespace(info={"box_contact_force": 0 * box, "contact_cost": table})
    assert summaries.findbox_summary(None, none)["mean_steps_to_first_contact"] is None
    assert summaries.findbox_summary(None, none)["median_steps_to_first_contact"] is None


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
