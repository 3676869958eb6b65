"""--deterministic (domcur_jax.xla_flags): XLA's deterministic GPU operations join XLA_FLAGS
once, beside the user's own flags, before JAX starts its backend; config.json records it; and
the same tiny run twice gives the same summary.json and metrics.jsonl, timings aside.

The two end-to-end runs are child processes (XLA reads XLA_FLAGS once, when the backend
starts, and a run is only repeated when nothing is shared but the disk cache of compiles)."""
import argparse
import json
import os
import subprocess
import sys

import pytest

from domcur_jax import xla_cpu, xla_flags
from experiments import cli, run

FLAG = xla_flags.DETERMINISTIC_FLAGS[0]
USER_FLAG = "--xla_cpu_enable_fast_math=false"  # a flag of the user's own, to be kept
# A tiny spots run; its preset's model warm-up cut to 1 iteration, so that iterations 2-3 run PPO too.
TINY = ["--env", "spots", "--iterations", "3", "--num-envs", "8", "--eval-episodes", "6", "--checkpoint-every", "0",
        "--deterministic"]
CHILD = """
import dataclasses, json, os, sys
from jax._src import xla_bridge
at_start = []  # XLA_FLAGS as the backend is created
xla_bridge.register_backend_initialization_hook(lambda backend: at_start.append(os.environ.get("XLA_FLAGS", "")))
from experiments.configs import presets
spots = presets._BUILDERS["spots"]
presets._BUILDERS["spots"] = lambda size: (lambda p: dataclasses.replace(
    p, train=dataclasses.replace(p.train, model_warmup=1)))(spots(size))
from experiments import run
code = run.main(sys.argv[1:])
print(json.dumps({"code": code, "at_start": at_start}))
"""
TIMINGS = {"wall_s", "train_seconds"}


def _child_run(out, xla_flags_text: str) -> dict:
    env = {**os.environ, "XLA_FLAGS": xla_flags_text, "JAX_PLATFORMS": "cpu"}
    done = subprocess.run([sys.executable, "-c", CHILD, *TINY, "--out", str(out)], env=env, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """The same run twice: first with the user's flags only, then with the flag already named."""
    root = tmp_path_factory.mktemp("deterministic")
    user = f"{os.environ.get('XLA_FLAGS', '')} {USER_FLAG}".strip()  # conftest's fast-compile flag and one more
    first = _child_run(root / "a", user)
    second = _child_run(root / "b", f"{user} {FLAG}")
    return root, user, first, second


def test_the_flag_joins_xla_flags_once_beside_the_users_before_the_backend_starts(two_runs):
    root, user, first, second = two_runs
    assert first["code"] == second["code"] == 0
    assert first["at_start"] == [f"{user} {FLAG}"]  # the user's flags kept, the flag appended, at backend start
    assert second["at_start"] == [f"{user} {FLAG}"]  # already named: not twice
    for name in ("a", "b"):
        assert json.loads((root / name / "config.json").read_text())["deterministic"] is True


def _without_timings(record):
    if isinstance(record, dict):
        return {k: _without_timings(v) for k, v in record.items() if k not in TIMINGS}
    return record


def test_the_same_run_twice_gives_the_same_summary_and_metrics(two_runs):
    root, _, _, _ = two_runs
    a, b = (json.loads((root / name / "summary.json").read_text()) for name in ("a", "b"))
    assert a["iterations"] == 3 and a["final_metrics"]["policy_loss"] != 0.0  # PPO ran, not only the warm-up
    assert _without_timings(a) == _without_timings(b)
    lines = [[json.loads(line) for line in (root / name / "metrics.jsonl").read_text().splitlines()] for name in "ab"]
    assert len(lines[0]) == 3 and [_without_timings(m) for m in lines[0]] == [_without_timings(m) for m in lines[1]]


def test_add_flags_keeps_the_users_flags_and_names_none_twice(monkeypatch):
    monkeypatch.setattr(xla_cpu.xla_bridge, "backends_are_initialized", lambda: False)
    monkeypatch.setenv("XLA_FLAGS", USER_FLAG)
    assert xla_flags.use_deterministic_flags() == [FLAG]
    assert xla_flags.use_deterministic_flags() == []
    assert os.environ["XLA_FLAGS"] == f"{USER_FLAG} {FLAG}" and xla_flags.deterministic()
    monkeypatch.setenv("XLA_FLAGS", FLAG.split("=")[0])  # a bare boolean flag reads as true
    assert xla_flags.use_deterministic_flags() == [] and os.environ["XLA_FLAGS"] == FLAG.split("=")[0]
    assert not xla_flags.deterministic(USER_FLAG) and not xla_flags.deterministic(f"{FLAG.split('=')[0]}=false")


def test_after_the_backend_started_the_flag_is_refused(monkeypatch):
    monkeypatch.setattr(xla_cpu.xla_bridge, "backends_are_initialized", lambda: True)
    monkeypatch.setenv("XLA_FLAGS", USER_FLAG)
    with pytest.raises(xla_cpu.FlagsTooLate, match="cannot apply"):
        xla_flags.use_deterministic_flags()
    assert os.environ["XLA_FLAGS"] == USER_FLAG


def _call(argv, capsys):
    code = run.main(argv)
    return code, capsys.readouterr().err.strip()


def test_a_users_flag_that_turns_it_off_is_one_error_line(monkeypatch, tmp_path, capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("XLA_FLAGS", f"{FLAG.split('=')[0]}=false")
    # --num-envs 7 would stop the planning after it: a check that let the run go on fails at once
    code, err = _call(["--env", "spots", "--num-envs", "7", "--deterministic"], capsys)
    assert code == 2 and err.startswith("error: --deterministic needs") and "\n" not in err
    assert os.listdir(tmp_path) == []


def test_a_resume_keeps_the_recorded_setting_and_refuses_to_turn_it_on(tmp_path, capsys):
    on, off = tmp_path / "on", tmp_path / "off"
    for path, value in ((on, True), (off, False)):
        (path / "seed0").mkdir(parents=True)
        (path / "seed0" / "config.json").write_text(json.dumps({"env": "spots", "deterministic": value}))
    assert cli.asks_deterministic(argparse.Namespace(resume=str(on), deterministic=False))
    assert not cli.asks_deterministic(argparse.Namespace(resume=str(off), deterministic=False))
    assert cli.asks_deterministic(argparse.Namespace(run_dir=str(on)))  # a replay of it, too
    code, err = _call(["--resume", str(off), "--deterministic"], capsys)
    assert code == 2 and "--deterministic conflicts with the run's deterministic false" in err and "\n" not in err
