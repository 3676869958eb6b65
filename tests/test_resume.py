"""experiments.run: resuming, interrupting and the logs across segments (tiny spots runs)."""
import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from experiments import run

REPO = Path(__file__).resolve().parents[1]
TINY = ["--env", "spots", "--num-envs", "8", "--eval-episodes", "6"]


def call(argv, capsys):
    try:
        code = run.main([str(a) for a in argv])
    except SystemExit as exit_:  # argparse errors
        code = exit_.code
    captured = capsys.readouterr()
    return code, captured.out, captured.err.strip()


def snapshot(directory: Path) -> dict:
    """Every file under ``directory``: relative path -> bytes."""
    return {str(p.relative_to(directory)): p.read_bytes() for p in sorted(directory.rglob("*")) if p.is_file()}


def iterations(directory: Path) -> list[int]:
    return [json.loads(line)["iteration"] for line in (directory / "metrics.jsonl").read_text().splitlines()]


def final_state(directory: Path):
    from domcur_jax import checkpoint
    from domcur_jax.train import make_train
    from experiments.run_dir import train_config_from_record
    import envs

    config = train_config_from_record(json.loads((directory / "config.json").read_text())["train"])
    init_fn, _ = make_train(envs.make("spots"), config)
    return checkpoint.restore(directory / "checkpoints", init_fn(jax.random.PRNGKey(0)))


def assert_states_equal(a, b):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def tensorboard_steps(directory: Path, tag: str = "train/iteration") -> list[int]:
    """The steps of ``tag`` that TensorBoard shows: events read in file order, and a
    SessionLog.START at step s hides the earlier events at steps >= s (purge_step)."""
    from tensorboardX.proto import event_pb2

    steps: list[int] = []
    for path in sorted((directory / "tb").iterdir()):
        data = path.read_bytes()
        offset = 0
        while offset < len(data):
            (length,) = struct.unpack("<Q", data[offset:offset + 8])
            event = event_pb2.Event.FromString(data[offset + 12:offset + 12 + length])
            offset += 12 + length + 4
            if event.HasField("session_log") and event.session_log.status == event_pb2.SessionLog.START:
                steps = [s for s in steps if s < event.step]
            for value in event.summary.value:
                if value.tag == tag:
                    steps.append(event.step)
    return steps


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished 2-iteration run with a checkpoint after each iteration (read-only for tests)."""
    out = tmp_path_factory.mktemp("finished") / "run"
    assert run.main(TINY + ["--iterations", "2", "--checkpoint-every", "1", "--out", str(out)]) == 0
    return out


def test_resume_of_a_finished_run_changes_no_file(finished, capsys):
    before = snapshot(finished)
    code, out, err = call(["--resume", finished], capsys)
    assert code == 0, err
    assert "nothing to do" in out
    assert snapshot(finished) == before  # summary.json, metrics.jsonl, the figure, tb, checkpoints


def test_config_records_every_setting_that_shapes_the_run(finished):
    saved = json.loads((finished / "config.json").read_text())
    assert (saved["eval_episodes"], saved["eval_steps"], saved["checkpoint_every"]) == (6, None, 1)
    assert saved["train"]["num_envs"] == 8 and saved["iterations"] == 2


@pytest.mark.parametrize(
    "extra, expected",
    [
        (["--iterations", "1"], "--iterations 1 is below the run's 2; a resume can only extend a run"),
        (["--num-envs", "16"], "--num-envs 16 conflicts with the run's 8 (config.json); only --iterations may change"),
        (["--env", "findbox"], "--env findbox conflicts with the run's spots"),
        (["--method", "curiosity"], "--method curiosity conflicts with the run's domain_curiosity"),
        (["--seed", "3"], "--seed 3 conflicts with the run's 0"),
        (["--seeds", "0", "1"], "--seeds does not fit a single-seed run"),
        (["--eval-episodes", "7"], "--eval-episodes 7 conflicts with the run's 6"),
        (["--eval-steps", "50"], "--eval-steps 50 conflicts with the run's None"),
        (["--checkpoint-every", "5"], "--checkpoint-every 5 conflicts with the run's 1"),
        (["--preset", "gpu"], "--preset gpu (gpu) conflicts with the run's preset cpu"),
        (["--out", "elsewhere"], "do not combine it with --out"),
    ],
)
def test_conflicting_flags_on_resume_are_one_line_exit_2(extra, expected, finished, capsys):
    before = snapshot(finished)
    code, out, err = call(["--resume", finished] + extra, capsys)
    assert code == 2 and err.startswith("error: ") and "\n" not in err
    assert expected in err, err
    assert snapshot(finished) == before


def test_bad_directories_are_one_line_exit_2(tmp_path, finished, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("afile").write_text("not a directory")
    code, _, err = call(TINY + ["--out", "afile/sub"], capsys)
    assert code == 2 and "afile is a file, not a directory" in err and "\n" not in err

    Path("broken").mkdir()
    Path("broken/config.json").write_text("{not json")
    code, _, err = call(["--resume", "broken"], capsys)
    assert code == 2 and "unreadable config.json" in err and "\n" not in err

    Path("old").mkdir()
    Path("old/config.json").write_text(json.dumps({"env": "spots"}))
    code, _, err = call(["--resume", "old"], capsys)
    assert code == 2 and "does not describe a run of this version" in err and "\n" not in err

    # Unfinished and without full checkpoints (--checkpoint-every 0): nothing to continue from.
    shutil.copytree(finished, "lean")
    shutil.rmtree("lean/checkpoints")
    Path("lean/summary.json").unlink()
    code, _, err = call(["--resume", "lean"], capsys)
    assert code == 2 and "no full checkpoint" in err and "\n" not in err


def test_sigint_checkpoints_hints_and_resumes_bitwise(tmp_path, capsys):
    n = 4  # a stop after the first logged iteration leaves at least one to resume
    code, _, err = call(TINY + ["--iterations", n, "--out", tmp_path / "straight"], capsys)
    assert code == 0, err

    stopped = tmp_path / "stopped"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    argv = [sys.executable, "-m", "experiments.run"] + TINY + ["--iterations", str(n), "--out", str(stopped)]
    process = subprocess.Popen(argv, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    metrics = stopped / "metrics.jsonl"
    deadline = time.time() + 300
    while not (metrics.is_file() and metrics.read_text()) and time.time() < deadline and process.poll() is None:
        time.sleep(0.02)
    process.send_signal(signal.SIGINT)
    out, err = process.communicate(timeout=300)
    assert process.returncode == 130, err[-2000:]
    k = len(iterations(stopped))
    assert 1 <= k < n
    assert f"stopped at iteration {k} of {n}; continue with: python -m experiments.run --resume {stopped}" in err
    assert "Traceback" not in err and "Failed to import warp" not in out + err
    from domcur_jax import checkpoint

    assert checkpoint.latest_step(stopped / "checkpoints") == k
    assert not (stopped / "summary.json").exists()

    code, out, err = call(["--resume", stopped], capsys)
    assert code == 0, err
    assert f"resuming at iteration {k} of {n}" in out
    assert iterations(stopped) == list(range(1, n + 1))
    assert tensorboard_steps(stopped) == list(range(1, n + 1))
    assert_states_equal(final_state(stopped), final_state(tmp_path / "straight"))
    summary = json.loads((stopped / "summary.json").read_text())
    wall = [json.loads(line)["wall_s"] for line in (stopped / "metrics.jsonl").read_text().splitlines()]
    assert wall == sorted(wall) and summary["train_seconds"] >= wall[k - 1]  # time accumulates over segments


# orbax's dropped read coroutines would show up here as unraisable-exception warnings
@pytest.mark.filterwarnings("error::pytest.PytestUnraisableExceptionWarning")
def test_truncated_newest_checkpoint_falls_back_to_the_previous(tmp_path, capsys):
    out_dir = tmp_path / "run"
    assert call(TINY + ["--iterations", "3", "--checkpoint-every", "1", "--out", out_dir], capsys)[0] == 0
    original = (out_dir / "metrics.jsonl").read_text().splitlines()
    newest = out_dir / "checkpoints" / "3"
    largest = max((p for p in newest.rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)
    with open(largest, "r+b") as f:
        f.truncate(largest.stat().st_size // 2)

    code, out, err = call(["--resume", out_dir, "--iterations", "4"], capsys)
    assert code == 0, err
    assert f"checkpoint {newest} is unreadable" in out and f"continue from {out_dir / 'checkpoints' / '2'}" in out
    assert "Event loop is closed" not in out + err
    assert iterations(out_dir) == [1, 2, 3, 4]  # iteration 3 logged before the fallback and redone: once
    assert tensorboard_steps(out_dir) == [1, 2, 3, 4]
    redone = json.loads((out_dir / "metrics.jsonl").read_text().splitlines()[2])
    first = json.loads(original[2])
    assert {k: v for k, v in redone.items() if k != "wall_s"} == {k: v for k, v in first.items() if k != "wall_s"}
    assert (out_dir / "checkpoints.unreadable" / "3").is_dir()  # set aside, not deleted
    assert (out_dir / "summary.iteration3.json").is_file()  # the 3-iteration results are kept
    assert json.loads((out_dir / "summary.json").read_text())["iterations"] == 4


def test_sigterm_stops_like_sigint(tmp_path, capsys, monkeypatch):
    """What a cluster sends before taking the machine back: the same stop as Ctrl-C (checkpoint
    at the current iteration, the resume hint, 130); sent in-process once iteration 2 is logged.
    The bitwise resume after a stop is test_sigint_checkpoints_hints_and_resumes_bitwise's."""
    from domcur_jax import checkpoint
    from experiments.train.files import RunFiles

    record = RunFiles.record

    def record_then_sigterm(self, iteration, raw, segment_s):
        record(self, iteration, raw, segment_s)
        if iteration == 2:
            # Unhandled, SIGTERM would end pytest itself: fail the run instead.
            assert signal.getsignal(signal.SIGTERM) not in (signal.SIG_DFL, signal.SIG_IGN), "SIGTERM is not handled"
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.5)  # the main thread's handler runs while this worker waits

    monkeypatch.setattr(RunFiles, "record", record_then_sigterm)
    out_dir = tmp_path / "run"
    code, _, err = call(TINY + ["--iterations", "5", "--out", out_dir], capsys)
    assert code == 130, err
    assert "SIGTERM: stopping after the current iteration" in err and "Traceback" not in err
    assert f"stopped at iteration 2 of 5; continue with: python -m experiments.run --resume {out_dir}" in err
    assert iterations(out_dir) == [1, 2]
    assert checkpoint.latest_step(out_dir / "checkpoints") == 2 and not (out_dir / "summary.json").exists()
