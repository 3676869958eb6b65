"""A write that fails (a full disk, injected as OSError ENOSPC at the writer) stops the run
with one line and exit code 74, keeps the last complete checkpoint and no half-written one,
and a resume on a roomy disk reaches the metrics and state of an uninterrupted run."""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from domcur_jax import checkpoint
from experiments import run
from experiments.cli import WRITE_FAILED
from test_resume import TINY, assert_states_equal, call, final_state

REPO = Path(__file__).resolve().parents[1]
N = 4
ARGS = TINY + ["--iterations", str(N), "--checkpoint-every", "1"]


def without_wall(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in row.items() if k != "wall_s"} for row in rows]


def metrics(directory: Path) -> list[dict]:
    return without_wall([json.loads(line) for line in (directory / "metrics.jsonl").read_text().splitlines()])


def partial(directory: Path) -> list[Path]:
    return sorted(directory.rglob(f"*{checkpoint.TMP_SUFFIX}*"))


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    out = tmp_path_factory.mktemp("straight") / "run"
    assert run.main(ARGS + ["--out", str(out)]) == 0
    return out


@pytest.mark.parametrize("where, what, kept", [
    ("checkpoint:3", "the checkpoint {out}/checkpoints/3", 2),
    ("metrics:3", "the metrics line {out}/metrics.jsonl", 2),
    ("policy", f"the policy export {{out}}/policy/{N}", N),
])
def test_a_full_disk_is_one_line_exit_74_and_resumes_to_the_same_run(where, what, kept, tmp_path, straight, capsys):
    out = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    done = subprocess.run([sys.executable, str(REPO / "tests" / "enospc_run.py"), where] + ARGS + ["--out", str(out)],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == WRITE_FAILED, done.stderr[-3000:]
    lines = done.stderr.replace("\r", "\n").splitlines()
    after_bar = lines[max(i for i, line in enumerate(lines) if line.startswith("train:")) + 1:]
    assert len(after_bar) <= 3 and "Traceback" not in done.stdout + done.stderr, done.stderr[-3000:]
    error = [line for line in after_bar if line.startswith("error:")]
    assert error == [
        f"error: could not write {what.format(out=out)}: No space left on device (ENOSPC); the last complete "
        f"checkpoint is {out / 'checkpoints' / str(kept)}; once there is room, continue with: "
        f"python -m experiments.run --resume {out} (traceback: {out / 'write_error.log'})"
    ]
    assert "No space left on device" in (out / "write_error.log").read_text()  # the traceback went there
    assert partial(out) == [] and checkpoint.latest_step(out / "checkpoints") == kept
    assert int(final_state(out).iteration) == kept  # the last good checkpoint restores

    code, _, err = call(["--resume", out], capsys)  # the disk has room again
    assert code == 0, err
    assert partial(out) == []
    assert metrics(out) == metrics(straight)
    final = json.loads((out / "summary.json").read_text())["final_metrics"]
    assert without_wall([final]) == without_wall([json.loads((straight / "summary.json").read_text())["final_metrics"]])
    assert_states_equal(final_state(out), final_state(straight))


def test_resume_removes_a_half_written_checkpoint(tmp_path, straight, capsys):
    """A save killed mid-way (no exception to clean up after) leaves N.orbax-checkpoint-tmp."""
    out = tmp_path / "run"
    shutil.copytree(straight, out)
    (out / "summary.json").unlink()
    half = out / "checkpoints" / f"{N + 1}{checkpoint.TMP_SUFFIX}"
    shutil.copytree(out / "checkpoints" / str(N), half)
    code, out_text, err = call(["--resume", out, "--iterations", N + 1], capsys)
    assert code == 0, err
    assert f"removed the half-written checkpoint {half}" in out_text
    assert partial(out) == [] and checkpoint.latest_step(out / "checkpoints") == N + 1
