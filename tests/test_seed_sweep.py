"""benchmarks.seed_sweep --together: a grid of settings x seeds in one vmapped train_step."""
import json

import pytest

from benchmarks import seed_sweep

SMOKE = {"num_envs": 8, "buffer_episodes": 64, "model_warmup": 1, "ppo": {"minibatches": 2}}


def _variants(tmp_path, *entries):
    path = tmp_path / "variants.json"
    path.write_text(json.dumps(list(entries)))
    return str(path)


def test_together_writes_one_line_per_variant_with_its_own_settings(tmp_path):
    slower = {**SMOKE, "ppo": {"minibatches": 2, "learning_rate": 1e-5}, "model_warmup": 0}
    out = tmp_path / "grid.jsonl"
    seed_sweep.main(["--env", "spots", "--preset", "cpu", "--variants", _variants(tmp_path, ["a", SMOKE], ["b", slower]),
                     "--seeds", "2", "--iterations", "2", "--eval-episodes", "2", "--together", "--json", str(out)])
    a, b = [json.loads(line) for line in out.read_text().splitlines()]
    assert (a["name"], b["name"]) == ("a", "b") and a["together"] == b["together"] == ["a", "b"]
    assert "learning_rate=1e-05" in b["config"] and "model_warmup=0" in b["config"]
    assert a["seed_list"] == b["seed_list"] == [0, 1] and len(a["summaries"]) == len(b["summaries"]) == 2
    assert len(a["progress"][-1]["r_cur"]) == 2  # each line keeps its own runs' metrics
    assert a["progress"][-1]["r_cur"] != b["progress"][-1]["r_cur"]  # trained with their own settings


def test_together_refuses_variants_that_differ_in_a_field_it_cannot_trace(tmp_path, capsys):
    wider = {**SMOKE, "num_envs": 16}
    with pytest.raises(SystemExit) as exit_info:
        seed_sweep.main(["--env", "spots", "--preset", "cpu", "--variants", _variants(tmp_path, ["a", SMOKE], ["b", wider]),
                         "--together"])
    assert exit_info.value.code == 2
    assert "--together: configs of one grid may differ only in" in capsys.readouterr().err
