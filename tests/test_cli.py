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
    call.out = captured.out  # what the command printed, for the tests that read it
    return code, captured.err.strip()


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["--env", "nope"], "unknown environment 'nope'; allowed: fetchslide, findbox, scene, spots"),
        (["--env", "spots", "--method", "greedy"], "unknown method 'greedy'; allowed: domain_curiosity, curiosity, random, task"),
        (["--env", "spots", "--preset", "huge"], "unknown preset 'huge'; allowed: auto, cpu, gpu, paper"),
        (["--env", "spots", "--num-envs", "0"], "--num-envs must be a positive integer, got 0"),
        (["--env", "spots", "--num-envs", "7"], "num_envs must be even"),
        (["--env", "spots", "--iterations", "-3"], "--iterations must be a positive integer, got -3"),
        (["--env", "spots", "--seed", "x"], "invalid int value"),
        (["--env", "spots", "--bogus"], "unrecognized arguments: --bogus"),
        ([], "--env is required"),
        (["--env", "findbox", "--eval-episodes", "0"], "--eval-episodes must be a positive integer, got 0"),
        (["--resume", "nowhere"], "not a run directory"),
        (["--env", "spots", "--seed", "1", "--seeds", "0", "1"], "--seed and --seeds exclude each other"),
        (["--env", "spots", "--seeds", "0", "0"], "--seeds repeats a seed: 0 0"),
        (["--env", "spots", "--seeds", "0", "-1"], "seeds must be >= 0, got -1"),
        (["--env", "spots", "--seeds"], "expected at least one argument"),
        (["--env", "spots", "--checkpoint-every", "-1"], "--checkpoint-every must be >= 0, got -1"),
        (["--env", "spots", "--out", "/proc/domcur-jax/run"], "--out /proc/domcur-jax/run: cannot write in /proc"),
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
                   "--num-envs", "--eval-episodes", "--eval-steps", "--checkpoint-every", "--seeds"):
        assert option in text
    assert "environments: fetchslide, findbox, scene, spots" in text
    assert "methods: domain_curiosity, curiosity, random, task" in text
    assert "findbox: random, random_reach, curiosity, domain_curiosity, box_reach" in text  # collectors


def _final_state(directory, subdir="checkpoints"):
    from domcur_jax import checkpoint
    from experiments.configs import presets
    import envs
    import dataclasses
    from domcur_jax.train import make_train

    saved = json.loads((directory / "config.json").read_text())
    config = dataclasses.replace(presets.get("spots", saved["preset"]).train, num_envs=saved["train"]["num_envs"])
    init_fn, _ = make_train(envs.make("spots"), config)
    like = init_fn(jax.random.PRNGKey(0))
    return checkpoint.restore(directory / subdir, checkpoint.lean(like) if subdir == "policy" else like)


def test_tiny_run_writes_outputs_and_resumes_exactly(capsys, in_tmp):
    # checkpoint every iteration: the final save meets an existing step
    code, err = call(TINY + ["--iterations", "3", "--checkpoint-every", "1", "--out", "straight"], capsys)
    assert code == 0, err
    assert "[domcur-jax] preset cpu, as measured on a CPU:" in call.out  # the preset's claim, at start
    straight = in_tmp / "straight"
    for name in ("config.json", "metrics.jsonl", "summary.json", "trajectories.png", "learning_curves.png",
                 "checkpoints", "tb"):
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


def test_seed_keys_are_the_single_run_keys():
    from experiments.train.seeds import seed_keys

    keys = seed_keys([3, 0, 7])
    for i, seed in enumerate([3, 0, 7]):
        np.testing.assert_array_equal(np.asarray(keys[i]), np.asarray(jax.random.PRNGKey(seed)))


def test_seeds_train_together_and_match_single_runs(capsys, in_tmp):
    # Seed 0 in second place, so the test sees that row 1 of the batch is seed 0's run.
    code, err = call(TINY + ["--seeds", "2", "0", "--checkpoint-every", "0", "--out", "group"], capsys)
    assert code == 0, err
    group = in_tmp / "group"
    aggregate = json.loads((group / "summary.json").read_text())
    assert aggregate["seeds"] == [2, 0] and aggregate["key_figure"] == "all_spots_fraction"
    per_seed = {s: json.loads((group / f"seed{s}" / "summary.json").read_text()) for s in (2, 0)}
    assert aggregate["per_seed"] == {str(s): per_seed[s]["all_spots_fraction"] for s in (2, 0)}
    assert aggregate["min"] == min(aggregate["per_seed"].values())
    assert not (group / "learning_curves.png").exists()  # one per seed directory
    for s in (2, 0):
        seed_dir = group / f"seed{s}"
        for name in ("config.json", "metrics.jsonl", "summary.json", "trajectories.png", "learning_curves.png",
                     "tb", "policy"):
            assert (seed_dir / name).exists(), (s, name)
        assert not (seed_dir / "checkpoints").exists()  # --checkpoint-every 0: the policy export only
        assert json.loads((seed_dir / "config.json").read_text())["seed"] == s

    assert call(TINY + ["--seed", "0", "--out", "single"], capsys)[0] == 0
    # Batched float arithmetic differs from the single run's in the last bits: the first
    # iteration's metrics agree to rtol 1e-6, the state after two within rtol 1e-3 / atol 1e-5.
    batched_lines = (group / "seed0" / "metrics.jsonl").read_text().splitlines()
    single_lines = (in_tmp / "single" / "metrics.jsonl").read_text().splitlines()
    first_b, first_s = json.loads(batched_lines[0]), json.loads(single_lines[0])
    del first_b["wall_s"], first_s["wall_s"]
    assert first_b == pytest.approx(first_s, rel=1e-6, abs=1e-9)
    a = _final_state(group / "seed0", "policy")
    b = _final_state(in_tmp / "single", "checkpoints")
    assert int(a.iteration) == int(b.iteration) == 2
    for x, y in zip(jax.tree.leaves(a.replace(buffer=None)), jax.tree.leaves(b.replace(buffer=None))):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-3, atol=1e-5)
    # A seed directory resumes as a single run only from full checkpoints; the policy
    # export is what experiments.evaluate reads.
    from domcur_jax import checkpoint

    assert checkpoint.trained_state_dir(group / "seed0") == group / "seed0" / "policy"
