"""benchmarks.findbox_seeds: the rows RESULTS.md's findbox figures come from."""
import json

from benchmarks import findbox_seeds


def _summary(seed: int, touched: float) -> dict:
    return {"seed": seed, "preset": "cpu", "box_touched_fraction": touched, "median_steps_to_first_contact": 24.0,
            "random_policy_box_touched_fraction": 0.1, "train_seconds": 600.0, "iterations": 180, "episodes": 100}


def test_rows_of_a_seeds_run_come_in_seed_order(tmp_path):
    for seed, touched in ((10, 0.5), (2, 0.9), (0, 0.7)):
        (tmp_path / f"seed{seed}").mkdir()
        (tmp_path / f"seed{seed}" / "summary.json").write_text(json.dumps(_summary(seed, touched)))
    out = findbox_seeds.rows(tmp_path, train_seconds=540.0)
    assert [r["seed"] for r in out] == [0, 2, 10]
    assert [r["box_touched_fraction"] for r in out] == [0.7, 0.9, 0.5]
    assert all(r["train_seconds"] == 540.0 and r["first_contact_step_median"] == 24.0 for r in out)


def test_a_single_run_gives_one_row_with_the_named_code(tmp_path):
    (tmp_path / "summary.json").write_text(json.dumps(_summary(0, 0.93)))
    (row,) = findbox_seeds.rows(tmp_path, train_seconds=None, code="abc1234")
    assert row["code"] == "abc1234" and row["box_touched_fraction"] == 0.93 and row["train_seconds"] == 600.0
    assert row["random_policy_box_touched_fraction"] == 0.1 and row["preset"] == "cpu"
