"""benchmarks.spots_table2_floor: the Bayes floor of Table II over seeds, end to end at a small size."""
from __future__ import annotations

import json

import pytest

from benchmarks import spots_table2_floor


def test_the_floor_benchmark_writes_both_floors_per_collector_and_seed(tmp_path, capsys):
    out = tmp_path / "floor.json"
    spots_table2_floor.main(["--collectors", "random_1", "uniform", "--seeds", "2", "--episodes", "40",
                             "--out", str(out)])
    result = json.loads(out.read_text())
    assert result["seeds"] == 2 and result["episodes"] == 40 and set(result["collectors"]) == {"random_1", "uniform"}
    for name, row in result["collectors"].items():
        for floor in ("floor", "context_floor"):
            assert len(row[floor]["seeds"]) == 2 and len(row[floor]["no_context"]["seeds"]) == 2
            contributions = sum(row[floor]["by_region"].values())
            assert contributions == pytest.approx(row[floor]["mean"], rel=1e-6)
        # reading the target's own alpha can only help the best predictor
        assert row["floor"]["mean"] < row["context_floor"]["mean"]
    uniform = result["collectors"]["uniform"]["context_floor"]
    assert uniform["mean"] < uniform["no_context"]["mean"]  # 50 Uniform transitions inform the spots
    assert "| Uniform |" in capsys.readouterr().out


def test_a_learned_collector_without_its_run_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit) as stop:
        spots_table2_floor.main(["--collectors", "domain_curiosity", "--out", str(tmp_path / "x.json")])
    assert stop.value.code == 2 and not (tmp_path / "x.json").exists()
    assert capsys.readouterr().err.count("\n") == 1
