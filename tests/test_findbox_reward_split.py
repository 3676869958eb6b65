"""benchmarks.findbox_reward_split's bookkeeping on a hand-made case."""
import numpy as np

from benchmarks.findbox_reward_split import split


def test_split_sums_by_step_kind_and_sign():
    r_cur = np.array([[1.0, -2.0, 0.5], [-4.0, 8.0, 0.25]])  # (T=2, B=3)
    box = np.array([[True, False, False], [True, False, False]])
    table = np.array([[True, True, False], [False, False, False]])
    out = split(r_cur, box, table)
    assert out["box_contact"] == {"positive": 1.0, "negative": -4.0, "steps": 2}  # a box step with table contact too
    assert out["table_contact_only"] == {"positive": 0.0, "negative": -2.0, "steps": 1}
    assert out["free"] == {"positive": 8.75, "negative": 0.0, "steps": 3}
    assert out["episodes"]["touching_box"] == 1
    assert out["episodes"]["touching_with_negative_total"] == 1  # episode 0: 1 - 4
    assert out["episodes"]["totals_sorted"] == [-3.0, 0.8, 6.0]
