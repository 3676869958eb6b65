"""experiments.run: bad input handling, the outputs of a (tiny) run, and exact resume."""
import json
import os

import jax
import numpy as np
import pytest

from experiments import run

TINY = ["--env", "spots", "--iterations", "2", "--num-envs", "8", "--eval-episodes", "6"]


@pytest.fixture(autouse=True)
def in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


def call(argv, capsys):
    try:
        code = run.main(argv)
    except SystemExit as exit_:  # argparse errors
        code = exit_.code
    captured = capsys.readouterr()
    return code, captured.err.strip()


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["--env", "nope"], "unknown environment 'nope'; allowed: fetchslide, findbox, scene, spots"),
        (["--env", "spots", "--method", "greedy"], "unknown method 'greedy'; allowed: domain_curiosity, curiosity, random, task"),
        (["--env", "spots", "--preset", "huge"], "unknown preset 'huge'; allowed: auto, cpu, gpu"),
        (["--env", "spots", "--num-envs", "0"], "--num-envs must be a positive integer, got 0"),
        (["--env", "spots", "--num-envs", "7"], "num_envs must be even"),
        (["--env", "spots", "--iterations", "-3"], "--iterations must be a positive integer, got -3"),
        (["--env", "spots", "--seed", "x"], "invalid int value"),
        (["--env", "spots", "--bogus"], "unrecognized arguments: --bogus"),
        ([], "--env is required"),
        (["--env", "findbox", "--eval-episodes", "0"], "--eval-episodes must be a positive integer, got 0"),
        (["--resume", "nowhere"], "not a run directory"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(argv, expected, capsys, in_tmp):
    code, err = call(argv, capsys)
    assert code == 2
    assert expected in err and err.startswith("error: ") and "\n" not in err
    assert os.listdir(in_tmp) == []


def test_out_that_is_not_a_run_directory_is_refused(capsys, in_tmp):
    (in_tmp / "precious").mkdir()
    (in_tmp / "precious" / "notes.txt").write_text("keep me")
    code, err = call(TINY + ["--out", "precious"], capsys)
    assert code == 2 and "exists and is not a run directory" in err and "\n" not in err
    assert os.listdir(in_tmp / "precious") == ["notes.txt"]


def test_help_explains_every_option(capsys):
    with pytest.raises(SystemExit) as exit_:
        run.main(["--help"])
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    for option in ("--env", "--method", "--preset", "--seed", "--out", "--resume", "--iterations",
                   "--num-envs", "--eval-episodes", "--eval-steps", "--checkpoint-every"):
        assert option in text


def _final_state(directory):
    from domcur_jax import checkpoint
    from experiments.configs import presets
    import envs
    import dataclasses
    from domcur_jax.train import make_train

    saved = json.loads((directory / "config.json").read_text())
    config = dataclasses.replace(presets.get("spots", saved["preset"]).train, num_envs=saved["train"]["num_envs"])
    init_fn, _ = make_train(envs.make("spots"), config)
    return checkpoint.restore(directory / "checkpoints", init_fn(jax.random.PRNGKey(0)))


def test_tiny_run_writes_outputs_and_resumes_exactly(capsys, in_tmp):
    # checkpoint every iteration: the final save meets an existing step
    code, err = call(TINY + ["--iterations", "3", "--checkpoint-every", "1", "--out", "straight"], capsys)
    assert code == 0, err
    straight = in_tmp / "straight"
    for name in ("config.json", "metrics.jsonl", "summary.json", "trajectories.png", "checkpoints", "tb"):
        assert (straight / name).exists(), name
    summary = json.loads((straight / "summary.json").read_text())
    assert len(summary["spot_entry_fraction"]) == 3
    assert 0.0 <= summary["all_spots_fraction"] <= 1.0
    assert 0.0 <= summary["honeypot_step_fraction"] <= 1.0
    assert summary["episodes"] == 6
    lines = (straight / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(line)["iteration"] for line in lines] == [1, 2, 3]

    # An existing run directory is not overwritten ...
    code, err = call(TINY + ["--out", "straight"], capsys)
    assert code == 2 and "--resume" in err
    # ... and 2 iterations + resume to 3 end bit-for-bit where 3 straight ones did.
    assert call(TINY + ["--out", "split"], capsys)[0] == 0
    assert call(["--resume", "split", "--iterations", "3"], capsys)[0] == 0
    lines = (in_tmp / "split" / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(line)["iteration"] for line in lines] == [1, 2, 3]
    a, b = _final_state(straight), _final_state(in_tmp / "split")
    assert int(a.iteration) == int(b.iteration) == 3
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
