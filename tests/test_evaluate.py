"""experiments.evaluate: bad input, the evaluator adapters for independent transitions, and a
tiny end-to-end spots evaluation (policies trained by the tool itself, then reused with --runs)."""
import csv
import dataclasses
import json
import math
import os

import jax
import numpy as np
import pytest

from domcur_jax.evaluation import collectors as C
from domcur_jax.evaluation import sequence_models as sm
from domcur_jax.evaluation.dataset import TransitionDataset
from experiments import collectors
from experiments.evaluate import cli as evaluate
from experiments.evaluate.plan import plan_from_args

TINY = ["--env", "spots", "--episodes", "16", "--evaluator-steps", "3", "--train-iterations", "1",
        "--train-num-envs", "8"]


def call(argv, capsys):
    try:
        code = evaluate.main(argv)
    except SystemExit as exit_:  # argparse errors
        code = exit_.code
    captured = capsys.readouterr()
    return code, captured.err.strip()


def fake_run(path, **changes):
    """A run directory with a config.json (no checkpoint) as experiments.run writes it."""
    from experiments.train.cli import build_parser
    from experiments.train.plan import plan_from_args
    from experiments.train.start import config_record

    plan = plan_from_args(build_parser().parse_args(["--env", "spots", "--out", str(path)]))
    record = config_record(plan)
    record.update(changes)
    path.mkdir(parents=True)
    (path / "config.json").write_text(json.dumps(record))
    return path


@pytest.mark.parametrize(
    "argv, expected",
    [
        ([], "--env is required; allowed: fetchslide, findbox, scene, spots"),
        (["--env", "nope"], "unknown environment 'nope'; allowed: fetchslide, findbox, scene, spots"),
        (["--env", "spots", "--preset", "huge"], "unknown preset 'huge'; allowed: auto, cpu, gpu, paper"),
        (["--env", "spots", "--seeds", "0"], "--seeds must be a positive integer, got 0"),
        (["--env", "spots", "--episodes", "2"], "--episodes must be >= 4"),
        (["--env", "spots", "--evaluator-steps", "-1"], "--evaluator-steps must be a positive integer"),
        (["--env", "spots", "--prediction-after", "0"], "--prediction-after must be a positive integer, got 0"),
        (["--env", "spots", "--episodes", "x"], "invalid int value"),
        (["--env", "spots", "--collectors", "greedy"], "unknown collector(s) greedy for spots; allowed: random_1"),
        (["--env", "spots", "--collectors", "random_10"], "--collectors must include 'uniform'"),
        (["--env", "fetchslide", "--collectors", "uniform"], "unknown collector(s) uniform for fetchslide"),
        (["--env", "spots", "--runs", "nowhere"], "--runs nowhere: not a run directory (no config.json)"),
        (["--env", "spots", "--train-num-envs", "7"], "training domain_curiosity: num_envs must be even"),
        (["--env", "spots", "--bogus"], "unrecognized arguments: --bogus"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(argv, expected, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, err = call(argv, capsys)
    assert code == 2
    assert err.startswith("error: ") and expected in err and "\n" not in err, err
    assert os.listdir(tmp_path) == []


def test_bad_run_directories_are_refused(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    spots_run = fake_run(tmp_path / "spots-run")
    before = sorted(os.listdir(tmp_path))
    code, err = call(["--env", "fetchslide", "--runs", str(spots_run)], capsys)
    assert code == 2 and f"--runs {spots_run} is a 'spots' run, but --env is 'fetchslide'" in err
    random_run = fake_run(tmp_path / "random-run", method="random")
    code, err = call(["--env", "spots", "--runs", str(random_run)], capsys)
    assert code == 2 and "trained method 'random'; for spots the evaluated policies are: domain_curiosity, curiosity" in err
    code, err = call(["--env", "spots", "--runs", str(spots_run)], capsys)
    assert code == 2 and "no checkpoint" in err and "\n" not in err
    moved = fake_run(tmp_path / "moved-run", env_overrides={"episode_length": 50})
    code, err = call(["--env", "spots", "--runs", str(moved)], capsys)
    assert code == 2 and "was trained with env overrides {'episode_length': 50}" in err
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "notes.txt").write_text("keep")
    code, err = call(["--env", "spots", "--out", str(tmp_path / "full")], capsys)
    assert code == 2 and "exists and is not empty" in err
    assert sorted(os.listdir(tmp_path)) == sorted(before + ["random-run", "moved-run", "full"])
    assert os.listdir(tmp_path / "full") == ["notes.txt"]


def test_paper_preset_trains_paper_policies_and_sizes_the_evaluation_like_auto(tmp_path):
    from experiments.configs import presets
    from experiments.evaluate.settings import default_settings

    args = evaluate.build_parser().parse_args(["--env", "spots", "--preset", "paper", "--out", str(tmp_path / "e")])
    plan = plan_from_args(args)
    assert plan.preset_name == "paper" and plan.settings == default_settings("spots", presets.backend_size())
    trained = plan.policies["domain_curiosity"].run.config
    assert trained == dataclasses.replace(presets.get("spots", "paper").train, method="domain_curiosity")
    assert not (tmp_path / "e").exists()  # planning writes nothing


def test_the_spots_context_model_gets_the_presets_sizes_and_other_envs_keep_the_defaults():
    from domcur_jax.evaluation.sequence_models import NextStateConfig
    from experiments.evaluate.seed import context_config, model_configs
    from experiments.evaluate.settings import default_settings

    for preset in ("cpu", "gpu"):
        _, next_state = model_configs(default_settings("spots", preset), seed=3)
        context = context_config(next_state)
        assert (context.lstm_size, context.post_hidden, context.seed) == (64, (256, 256, 256), 3)
        assert context.steps == default_settings("spots", preset).next_state_steps
    _, findbox = model_configs(default_settings("findbox", "cpu"), seed=0)
    assert (findbox.lstm_size, findbox.post_hidden) == (NextStateConfig.lstm_size, NextStateConfig.post_hidden)


def test_table2_n_is_a_setting_with_the_papers_50():
    from experiments.configs import presets
    from experiments.evaluate import plan
    from experiments.evaluate.settings import default_settings, make_protocol

    for env_name in ("spots", "fetchslide", "findbox"):
        for preset in ("cpu", "gpu"):
            settings = default_settings(env_name, preset)
            assert settings.prediction_after == 50
            assert make_protocol(env_name, ["random"], "random", settings).pred_after == 50
    settings = default_settings("findbox", "cpu")
    args = evaluate.build_parser().parse_args(["--env", "findbox", "--prediction-after", "120"])
    assert plan._settings(args, "findbox", presets.get("findbox", "cpu")).prediction_after == 120
    assert make_protocol("findbox", ["random"], "random", dataclasses.replace(settings, prediction_after=120)).pred_after == 120
    short = dataclasses.replace(settings, sequence_steps=30)
    assert make_protocol("findbox", ["random"], "random", short).pred_after == 30  # at most T


def test_a_bad_table2_n_is_one_line_exit_2(capsys, tmp_path, monkeypatch):
    from experiments.evaluate import plan, settings

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(plan, "default_settings",
                        lambda *a: dataclasses.replace(settings.default_settings(*a), prediction_after=-1))
    code, err = call(["--env", "spots"], capsys)
    assert code == 2 and err == "error: prediction_after (Table II's n) must be an integer >= 0, got -1"
    assert os.listdir(tmp_path) == []


def test_train_config_round_trips_through_config_json():
    from experiments.configs import presets
    from experiments.run_dir import train_config_from_record

    config = dataclasses.replace(presets.get("findbox", "gpu").train, method="curiosity")
    record = json.loads(json.dumps(dataclasses.asdict(config)))
    assert train_config_from_record(record) == config


# --- sequence_models give the same on both layouts of the same transitions -------------


def _chained_as_pairs(ds):
    obs = np.asarray(ds.obs)
    return C.IndependentTransitions(obs=obs[:, :-1], actions=ds.actions, next_obs=obs[:, 1:], xi=ds.xi,
                                    weights=ds.weights)


def test_sequence_models_agree_on_both_layouts():
    import envs

    ds = C.collect_random(envs.make("spots", episode_length=12), 10.0, 12, jax.random.PRNGKey(0))
    ds = ds.replace(weights=np.linspace(0.5, 1.5, 12).astype(np.float32))
    pairs = _chained_as_pairs(ds)
    id_config = sm.IdentifierConfig(steps=4, batch_size=8, input_noise=0.1, seed=3)
    a, b = sm.train_identifier(ds, id_config), sm.train_identifier(pairs, id_config)
    np.testing.assert_allclose(a.losses, b.losses, rtol=1e-5)
    np.testing.assert_allclose(sm.identification_error(a, ds), sm.identification_error(b, pairs), rtol=1e-5)
    ns_config = sm.NextStateConfig(steps=4, batch_size=8, input_noise=0.1, seed=3)
    a, b = sm.train_next_state(ds, ns_config), sm.train_next_state(pairs, ns_config)
    np.testing.assert_allclose(a.losses, b.losses, rtol=1e-5)
    common = sm.delta_statistics(ds)
    mine = sm.delta_statistics(pairs)
    np.testing.assert_allclose(mine.mean, common.mean, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(mine.var, common.var, rtol=1e-5)
    np.testing.assert_allclose(sm.next_state_error(a, ds, common), sm.next_state_error(b, pairs, common),
                               rtol=1e-4)
    np.testing.assert_allclose(sm.next_state_error(a, ds), sm.next_state_error(a, ds, a.delta_stats), rtol=1e-4)
    per_dim = [sm.next_state_error(a, ds, common, dims=[k]) for k in range(3)]
    np.testing.assert_allclose(np.mean(per_dim, axis=0), sm.next_state_error(a, ds, common), rtol=1e-5)
    assert isinstance(ds, TransitionDataset)


# --- end to end --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval") / "spots"
    assert evaluate.main(TINY + ["--out", str(out), "--seeds", "2"]) == 0
    return out


def test_end_to_end_spots_writes_tables_figures_and_results(evaluated):
    out = evaluated
    names = collectors.names("spots")
    for name in ["table1_xi_error.md", "table1_xi_error.csv", "table2_next_state.md", "table2_next_state.csv",
                 "table2_bayes_floor.md", "table2_bayes_floor.csv",
                 "bayes_loglik.png", "bayes_loglik.csv", "xi_error_vs_t.png", "next_state_error_vs_t.png",
                 "validation_curves.png", "next_state_error_by_region.png", "results.json"] + [f"trajectories_{n}.png" for n in names]:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    for method in ("domain_curiosity", "curiosity"):  # trained here, once
        assert (out / "runs" / f"spots-{method}" / "config.json").is_file()
    results = json.loads((out / "results.json").read_text())
    assert results["settings"]["episodes"] == 16 and results["settings"]["seeds"] == 2
    assert results["settings"]["sequence_steps"] == 60 and results["settings"]["episode_length"] == 500
    assert results["xi_error_after_samples"] == 50 and results["next_state_error_after_samples"] == 50
    assert results["bayes_ns"] == [10, 20, 50, 100, 200, 500] and results["reference"] == "uniform"
    assert all(p["trained_here"] and p["iteration"] == 1 for p in results["policies"].values())
    # curiosity continued from domain curiosity's warm-up (here the whole 1-iteration run)
    assert results["policies"]["domain_curiosity"]["warm_start"] is None
    assert "spots-domain_curiosity" in results["policies"]["curiosity"]["warm_start"]
    curiosity_run = out / "runs" / "spots-curiosity"
    record = json.loads((curiosity_run / "config.json").read_text())
    assert record["method"] == "curiosity" and record["warm_start"]["iteration"] == 1
    assert (curiosity_run / "metrics.jsonl").read_text() == ""  # no iteration of its own
    for name in names:
        rec = results["per_collector"][name]
        assert len(rec["xi_error_after"]) == 2 and all(math.isfinite(v) for v in rec["xi_error_after"])
        assert np.shape(rec["xi_error_vs_t"]) == (2, 60) and np.shape(rec["next_state_error_vs_t"]) == (2, 10)
        assert rec["xi_error_after"][0] == rec["xi_error_vs_t"][0][49]
        # Table II: after adapting on 50 of the collector's transitions (the curve's lengths are recorded)
        lengths = rec["next_state_curve_lengths"][1]
        assert lengths[0] == 0 and lengths[-1] == 60
        assert rec["next_state_error_after"][1] == rec["next_state_error_vs_t"][1][lengths.index(50)]
        by_region = rec["next_state_error_by_region"][0]
        assert sum(r["share"] for r in by_region.values()) == pytest.approx(1.0)
        assert sum(r["contribution"] for r in by_region.values()) == pytest.approx(rec["next_state_error_after"][0])
        assert sum(rec["next_state_error_by_dim"][0]) == pytest.approx(rec["next_state_error_after"][0])
        # Table II's floor, on the same targets: the Bayes-optimal error cannot be reached by a 3-update model
        floor = rec["next_state_floor_after"]
        assert floor[1] == rec["next_state_floor_vs_t"][1][lengths.index(50)]
        assert all(0 < f < e for f, e in zip(floor, rec["next_state_error_after"]))
        assert results["table2_floor"][name]["values"] == floor
        assert sum(r["contribution"] for r in rec["next_state_floor_by_region"][0].values()) == pytest.approx(floor[0])
        # the validation curves of both models and the updates they ran
        for model in ("identifier", "next_state"):
            v = rec[f"{model}_validation"][0]
            assert v["steps"][0] == 0 and v["steps"][-1] == rec[f"{model}_updates_run"][0] == 3
            assert len(v["losses"]) == len(v["steps"])
        assert np.shape(rec["bayes_loglik"]) == (2, 6) and np.all(np.isfinite(rec["bayes_loglik"]))
        t1 = results["table1"][name]
        assert t1["mean"] == pytest.approx(np.mean(rec["xi_error_after"]))
        assert t1["std"] == pytest.approx(np.std(rec["xi_error_after"], ddof=1))
        # the update count each model kept (early stopping), per seed, out of --evaluator-steps 3
        assert t1["updates_kept"] == rec["identifier_best_step"] and all(0 <= k <= 3 for k in t1["updates_kept"])
        assert results["table2"][name]["updates_kept"] == rec["next_state_best_step"]
    # the Bayes posterior learns from Uniform data: more samples, more log-likelihood
    uniform = np.mean(results["per_collector"]["uniform"]["bayes_loglik"], axis=0)
    assert uniform[-1] > uniform[0]
    rows = list(csv.DictReader(open(out / "table1_xi_error.csv")))
    assert [r["collector"] for r in rows] == names + ["mean_guess"]
    assert all(r["seeds"] == "2" and len(r["values"].split(";")) == 2 for r in rows)
    assert all(len(r["updates_kept"].split(";")) == 2 for r in rows if r["collector"] != "mean_guess")
    assert "updates kept (of 3)" in (out / "table1_xi_error.md").read_text()
    md = (out / "table2_next_state.md").read_text()
    assert "| Uniform (reference) |" in md and "| Domain curiosity |" in md and "±" in md


def test_runs_are_reused_instead_of_trained(evaluated, tmp_path, capsys):
    runs = [str(evaluated / "runs" / f"spots-{m}") for m in ("curiosity", "domain_curiosity")]
    out = tmp_path / "again"
    argv = ["--env", "spots", "--runs", *runs, "--out", str(out), "--seeds", "1", "--episodes", "8",
            "--evaluator-steps", "2", "--episode-length", "60", "--collectors", "uniform", "domain_curiosity"]
    assert evaluate.main(argv) == 0
    assert not (out / "runs").exists()
    results = json.loads((out / "results.json").read_text())
    assert results["collectors"] == ["uniform", "domain_curiosity"]
    assert results["policies"]["domain_curiosity"]["trained_here"] is False
    assert results["policies"]["domain_curiosity"]["iteration"] == 1
    assert "curiosity" not in results["policies"]  # given but not chosen: ignored, said so
    assert any("not among the chosen collectors" in n for n in results["notes"])
    assert results["settings"]["sequence_steps"] == 60 and results["bayes_ns"] == [10, 20, 50]
    assert np.shape(results["per_collector"]["uniform"]["xi_error_vs_t"]) == (1, 60)
    assert results["per_collector"]["uniform"]["next_state_curve_lengths"] == [[0, 1, 2, 5, 10, 20, 30, 40, 50, 60]]
    # a non-empty --out is refused, pointing at the runs to reuse
    code, err = call(["--env", "spots", "--out", str(evaluated)], capsys)
    assert code == 2 and f"--runs {evaluated / 'runs'}/*" in err


def test_a_later_seed_run_alone_repeats_that_seed_and_merges_into_one_table(evaluated, tmp_path):
    """--first-seed 1 --seeds 1 gives seed 1 of the 2-seed evaluation exactly (the CPU repeats
    runs), and spots_tables joins it with seed 0 into the 2-seed table."""
    from benchmarks import spots_tables

    runs = [str(evaluated / "runs" / f"spots-{m}") for m in ("curiosity", "domain_curiosity")]
    out = tmp_path / "seed1"
    assert evaluate.main(TINY + ["--runs", *runs, "--out", str(out), "--first-seed", "1", "--seeds", "1"]) == 0
    both = json.loads((evaluated / "results.json").read_text())
    later = json.loads((out / "results.json").read_text())
    assert later["settings"]["first_seed"] == 1
    for name in collectors.names("spots"):
        for metric in ("xi_error_after", "next_state_error_after", "identifier_best_step"):
            assert later["per_collector"][name][metric] == both["per_collector"][name][metric][1:], (name, metric)
    # seed 0 alone, cut from the 2-seed results, merged with the separate seed-1 run
    first = {**both, "settings": {**both["settings"], "seeds": 1},
             **{t: {n: {**row, **{k: row[k][:1] for k in spots_tables.PER_SEED if k in row}}
                    for n, row in both[t].items()} for t in spots_tables.TABLES}}
    merged = spots_tables.merge_results([later, first])
    for table in spots_tables.TABLES:
        for name, row in both[table].items():
            assert merged[table][name]["values"] == row["values"]
            assert merged[table][name]["mean"] == pytest.approx(row["mean"])
            assert merged[table][name]["std"] == pytest.approx(row["std"])
    assert merged["seed_numbers"] == [0, 1] and merged["settings"]["seeds"] == 2
    with pytest.raises(ValueError, match="overlap"):
        spots_tables.merge_results([later, later])
    with pytest.raises(ValueError, match="episodes"):
        spots_tables.merge_results([first, {**later, "settings": {**later["settings"], "episodes": 8}}])


@pytest.mark.mjx
def test_end_to_end_findbox_table2_predicts_box_reach_in_each_episodes_domain(tmp_path):
    """findbox's Table II on the shared protocol: the context of each collector's episode, the
    targets from box-reach episodes in its domain (checked against the reach collector)."""
    import envs
    from domcur_jax.evaluation import arm_collectors as arm
    from experiments.evaluate.seed import reference_in_domains

    out = tmp_path / "findbox"
    argv = ["--env", "findbox", "--collectors", "random", "box_reach", "--episodes", "4", "--episode-length", "6",
            "--evaluator-steps", "2", "--seeds", "1", "--out", str(out)]
    assert evaluate.main(argv) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["reference"] == "box_reach" and results["next_state_error_after_samples"] == 6
    for name in ("random", "box_reach"):
        rec = results["per_collector"][name]
        assert rec["next_state_curve_lengths"] == [[0, 1, 2, 5, 6]]
        assert rec["next_state_error_after"][0] == rec["next_state_error_vs_t"][0][-1] > 0
        assert len(rec["next_state_error_by_dim"][0]) == 14
        assert rec["next_state_floor_after"] == []  # the Bayes floor is spots'
    md = (out / "table2_next_state.md").read_text()
    assert "predicts transitions of Reach into box (reference, knows xi) drawn in that episode's domain" in md
    assert not (out / "table2_bayes_floor.md").exists()
    # the reference: box reach at the asked-for xi (deterministic: the reach collector's transitions)
    env = envs.make("findbox", episode_length=6)
    xi = np.array([[0.55, -0.3], [0.65, 0.25], [0.6, 0.0], [0.5, 0.35]], np.float32)
    targets = reference_in_domains("box_reach", env, collectors.Sources({}, 1.0), 4)(xi, jax.random.PRNGKey(0), 3)
    episodes = arm.collect_reach(env, arm.box_reach_targets(env, xi), xi, jax.random.PRNGKey(1))
    obs = np.asarray(episodes.obs)
    for i in range(4):
        for s, s_next in zip(targets.obs[i], targets.next_obs[i]):
            t = int(np.argmin(np.abs(obs[i, :-1] - s).sum(axis=-1)))
            np.testing.assert_allclose(obs[i, t], s, atol=1e-6)
            np.testing.assert_allclose(obs[i, t + 1], s_next, atol=1e-6)


@pytest.mark.parametrize("size", ["cpu", "gpu"])
def test_the_findbox_identifier_stops_on_its_validation_plateau(size):
    """Findbox's xi identifier early-stops (a budget large enough to converge then costs no
    overfitting), as the spots cpu evaluation's does."""
    from experiments.evaluate.settings import default_settings

    s = default_settings("findbox", size)
    assert s.identifier_patience and s.eval_every <= s.identifier_steps and s.lr_decays > 0
