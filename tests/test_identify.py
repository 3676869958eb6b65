"""domcur_jax.evaluation.dataset (weights, split, .npz layout) and experiments.identify (CLI)."""
import json
import os

import jax
import numpy as np
import pytest

from domcur_jax.evaluation.dataset import (
    TransitionDataset, group_weights, load_npz, save_npz, split, transitions_input,
)
from experiments import identify

N, T = 24, 12


def arrays(n=N, t=T, seed=0, groups=6):
    """Small identifiable episodes; ``groups`` xi settings with unequal episode counts."""
    rng = np.random.default_rng(seed)
    group = np.sort(rng.integers(0, groups, n))
    group[:groups] = np.arange(groups)  # every group present
    group = np.sort(group)
    xi_of_group = rng.uniform(-1, 1, (groups, 2))
    xi = xi_of_group[group]
    a = rng.uniform(-1, 1, (n, t, 3))
    obs = np.zeros((n, t + 1, 2))
    for k in range(t):
        obs[:, k + 1] = obs[:, k] + 0.1 * xi * a[:, k, :2] + 0.01 * rng.normal(size=(n, 2))
    return {"obs": obs.astype(np.float32), "actions": a.astype(np.float32), "xi": xi.astype(np.float32),
            "sequence_group": group}


def write(path, **named):
    with open(path, "wb") as f:
        np.savez(f, **named)
    return path


# --- weights -----------------------------------------------------------------------------


def test_group_weights_equalise_groups_and_have_mean_one():
    np.testing.assert_allclose(group_weights([0, 0, 0, 1]), [2 / 3, 2 / 3, 2 / 3, 2.0])
    w = group_weights([5, 7, 7, 9, 9, 9, 9])
    np.testing.assert_allclose(w.mean(), 1.0, rtol=1e-6)
    np.testing.assert_allclose([w[:1].sum(), w[1:3].sum(), w[3:].sum()], [7 / 3] * 3, rtol=1e-6)


def test_episode_weights_prefer_groups_then_the_files_weights_then_equal():
    a = arrays()
    ds = TransitionDataset(a["obs"], a["actions"], a["xi"], weights=np.full(N, 3.0, np.float32),
                           group=a["sequence_group"])
    w, source = identify.episode_weights(ds)
    assert source == "sequence_group"
    np.testing.assert_allclose(w, group_weights(a["sequence_group"]))
    w, source = identify.episode_weights(ds.replace(group=None))
    assert source == "weights" and np.all(w == 3.0)
    w, source = identify.episode_weights(TransitionDataset(a["obs"], a["actions"], a["xi"]))
    assert source == "equal" and np.all(w == 1.0)


# --- dataset -----------------------------------------------------------------------------


def test_transitions_input_is_state_action_and_change():
    a = arrays()
    ds = TransitionDataset(a["obs"], a["actions"], a["xi"])
    x = np.asarray(transitions_input(ds))
    assert x.shape == (N, T, 2 * 2 + 3)
    np.testing.assert_allclose(x[:, :, :2], a["obs"][:, :-1])
    np.testing.assert_allclose(x[:, :, 2:5], a["actions"])
    np.testing.assert_allclose(x[:, :, 5:], a["obs"][:, 1:] - a["obs"][:, :-1], atol=1e-6)
    assert np.all(np.asarray(ds.weights) == 1.0)  # default weights


def test_split_by_episode_and_by_group():
    a = arrays()
    ds = TransitionDataset(a["obs"], a["actions"], a["xi"], group=a["sequence_group"])
    train, held = split(ds, 0.6, jax.random.PRNGKey(1))
    assert (train.num_episodes, held.num_episodes) == (14, 10)
    rows = {tuple(r) for r in np.asarray(train.obs)[:, -1]} | {tuple(r) for r in np.asarray(held.obs)[:, -1]}
    assert len(rows) == N  # disjoint and complete
    train, held = split(ds, 0.6, jax.random.PRNGKey(1), by_group=True)
    assert len(set(train.group.tolist())) == 4 and len(set(held.group.tolist())) == 2
    assert not set(train.group.tolist()) & set(held.group.tolist())
    assert train.num_episodes + held.num_episodes == N
    again = split(ds, 0.6, jax.random.PRNGKey(1), by_group=True)[0]
    np.testing.assert_array_equal(again.obs, train.obs)  # same key, same split
    with pytest.raises(ValueError, match="at least 2 groups"):
        split(ds.replace(group=np.zeros(N, int)), 0.6, jax.random.PRNGKey(0), by_group=True)
    with pytest.raises(ValueError, match=r"fraction must be in \(0, 1\)"):
        split(ds, 1.0, jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="needs group ids"):
        split(ds.replace(group=None), 0.5, jax.random.PRNGKey(0), by_group=True)


def test_npz_round_trip(tmp_path):
    a = arrays()
    ds = TransitionDataset(a["obs"], a["actions"], a["xi"], weights=np.linspace(0.5, 2, N).astype(np.float32),
                           group=a["sequence_group"])
    back = load_npz(save_npz(ds, tmp_path / "episodes.data"))
    for name in ("obs", "actions", "xi", "weights", "group"):
        np.testing.assert_array_equal(getattr(back, name), getattr(ds, name))
    with np.load(tmp_path / "episodes.data") as raw:
        assert sorted(raw.files) == ["actions", "obs", "sequence_group", "weights", "xi"]
    plain = load_npz(write(tmp_path / "plain.npz", obs=a["obs"], actions=a["actions"], xi=a["xi"][:, 0]))
    assert plain.group is None and np.all(plain.weights == 1.0) and plain.xi.shape == (N, 1)


def _bad(a, **changes):
    named = {k: v for k, v in a.items()}
    for k, v in changes.items():
        if v is None:
            named.pop(k)
        else:
            named[k] = v
    return named


A = arrays()
OBJ = np.empty(N, object)


@pytest.mark.parametrize(
    "named, expected",
    [
        (_bad(A, xi=None), "lacks array(s) 'xi'; required: obs, actions, xi"),
        (_bad(A, obs=None, actions=None), "lacks array(s) 'obs', 'actions'; required: obs, actions, xi"),
        (_bad(A, obs=A["obs"][0]), "array 'obs' has shape (13, 2); expected (N, T+1, obs_size)"),
        (_bad(A, actions=A["actions"][:, :-2]), "array 'actions' has shape (24, 10, 3); expected (N, T, action_size) = (24, 12,"),
        (_bad(A, actions=A["actions"][:5]), "array 'actions' has shape (5, 12, 3); expected (N, T, action_size) = (24, 12,"),
        (_bad(A, obs=A["obs"][:, :-1]), "array 'actions' has shape (24, 12, 3); expected (N, T, action_size) = (24, 11,"),
        (_bad(A, xi=A["xi"][:3]), "array 'xi' has shape (3, 2); expected (N, xi_size) = (24, xi_size >= 1)"),
        (_bad(A, weights=np.ones(3)), "array 'weights' has shape (3,); expected (N,) = (24,)"),
        (_bad(A, weights=-np.ones(N)), "array 'weights' must be >= 0 with a positive sum"),
        (_bad(A, sequence_group=np.zeros((N, 2), int)), "array 'sequence_group' has shape (24, 2); expected (N,) = (24,)"),
        (_bad(A, sequence_group=np.zeros(N) + 0.5), "array 'sequence_group' must hold integer ids"),
        (_bad(A, obs=np.where(np.arange(T + 1)[None, :, None] == 4, np.nan, A["obs"])),
         "array 'obs' has 48 non-finite value(s) (NaN or inf), first at index (0, 4, 0)"),
        (_bad(A, xi=np.full((N, 2), np.inf)), "array 'xi' has 48 non-finite value(s)"),
        (_bad(A, actions=A["actions"].astype(str)), "array 'actions' must hold real numbers"),
        (_bad(A, weights=OBJ), "array 'weights' in"),
    ],
)
def test_malformed_npz_is_one_clear_value_error(tmp_path, named, expected):
    path = write(tmp_path / "bad.npz", **named)
    with pytest.raises(ValueError) as info:
        load_npz(path)
    assert expected in str(info.value), str(info.value)


def test_not_an_npz(tmp_path):
    (tmp_path / "notes.npz").write_text("not an archive")
    with pytest.raises(ValueError, match="not a readable .npz archive"):
        load_npz(tmp_path / "notes.npz")
    np.save(tmp_path / "single.npy", np.zeros(3))
    with pytest.raises(ValueError, match="single .npy array"):
        load_npz(tmp_path / "single.npy")
    with pytest.raises(FileNotFoundError):
        load_npz(tmp_path / "missing.npz")


# --- command line ------------------------------------------------------------------------


def call(argv, capsys):
    try:
        code = identify.main(argv)
    except SystemExit as exit_:  # argparse errors
        code = exit_.code
    return code, capsys.readouterr().err.strip()


def test_cli_writes_json_and_figure(tmp_path, capsys):
    data = write(tmp_path / "real.npz", **A)
    code, _ = call(["--data", str(data), "--steps", "30", "--seed", "3"], capsys)
    assert code == 0
    out = tmp_path / "real_identify"
    assert sorted(os.listdir(out)) == ["identify.json", "xi_error_vs_t.png"]
    record = json.loads((out / "identify.json").read_text())
    held = record["held_out"]
    assert len(held["error_vs_t"]) == T and np.isfinite(held["error_vs_t"]).all()
    assert held["final_error"] == pytest.approx(held["error_vs_t"][-1], abs=1e-5)
    assert set(held["error_after"]) == {"1", "10"} and held["mean_prediction_error"] > 0
    assert record["weights"] == "sequence_group" and record["split"]["by"] == "group"
    assert record["split"]["train_episodes"] + record["split"]["held_out_episodes"] == N
    assert not set(record["split"]["train_groups"]) & set(record["split"]["held_out_groups"])
    config = record["config"]
    assert (config["weight_decay"], config["input_noise"], config["steps"], config["seed"]) == (1e-5, 1e-2, 30, 3)
    assert config["pre_hidden"] == [16, 16, 16] and config["post_hidden"] == [16, 16] and config["lstm_size"] == 8
    # the same output directory again is refused, untouched
    code, err = call(["--data", str(data), "--steps", "30"], capsys)
    assert code == 2 and err.startswith("error: ") and "exists and is not empty" in err and "\n" not in err
    assert sorted(os.listdir(out)) == ["identify.json", "xi_error_vs_t.png"]


@pytest.mark.parametrize(
    "named, extra, expected",
    [
        (_bad(A, xi=None), [], "lacks array(s) 'xi'"),
        (_bad(A, actions=A["actions"][:, :-1]), [], "array 'actions' has shape (24, 11, 3)"),
        (_bad(A, obs=np.full_like(A["obs"], np.nan)), [], "non-finite"),
        (_bad(A, sequence_group=None), ["--split", "group"], "--split group needs a sequence_group array"),
        (_bad(A, sequence_group=np.zeros(N, int)), [], "at least 2 groups, got 1"),
        (A, ["--steps", "0"], "--steps must be a positive integer, got 0"),
        (A, ["--split", "random"], "invalid choice: 'random'"),
    ],
)
def test_cli_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, named, extra, expected):
    data = write(tmp_path / "bad.npz", **named)
    code, err = call(["--data", str(data)] + extra, capsys)
    assert code == 2 and err.startswith("error: ") and "\n" not in err and expected in err, err
    assert os.listdir(tmp_path) == ["bad.npz"]


def test_cli_missing_or_unreadable_file(tmp_path, capsys):
    code, err = call(["--data", str(tmp_path / "nowhere.npz")], capsys)
    assert code == 2 and "nowhere.npz: no such file" in err and "\n" not in err
    (tmp_path / "junk.npz").write_bytes(b"PK\x03\x04 truncated zip")
    code, err = call(["--data", str(tmp_path / "junk.npz")], capsys)
    assert code == 2 and "not a readable .npz archive" in err and "\n" not in err
    code, err = call([], capsys)
    assert code == 2 and "--data" in err
    assert os.listdir(tmp_path) == ["junk.npz"]
