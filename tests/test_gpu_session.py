"""scripts/gpu_session.py: steps run in order while their expected time is left, each packed as
it ends, exit codes recorded; --smoke runs the real spots step at its smallest size."""
import importlib.util
import json
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def session():
    spec = importlib.util.spec_from_file_location("gpu_session", REPO / "scripts" / "gpu_session.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["gpu_session"] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    yield module
    del sys.modules["gpu_session"]


def test_steps_run_in_order_while_time_is_left_and_are_packed(session, tmp_path, monkeypatch):
    ran = []

    def fake(name, code):
        def step(out, left, ctx):
            ran.append(name)
            (out / "result.json").write_text(json.dumps({"step": name}))
            session.run([sys.executable, "-c", f"raise SystemExit({code})"], out / "log.txt", 30)
        return step

    monkeypatch.setattr(session, "STEPS", {"a": fake("a", 0), "b": fake("b", 3), "c": fake("c", 0)})
    sizes = session.dataclasses.replace(session.SMOKE, expected_s={"a": 0, "b": 0, "c": 1e9})
    monkeypatch.setattr(session, "SMOKE", sizes)
    out = tmp_path / "out"
    code = session.main([str(out), "--smoke", "--steps", "c", "b", "a", "--work", str(tmp_path / "work")])
    assert ran == ["a", "b"]  # the STEPS order, not the command line's; c needs more time than is left
    record = json.loads((out / "session.json").read_text())
    assert [s["step"] for s in record["steps"]] == ["a", "b"] and [s["exit_codes"] for s in record["steps"]] == [[0], [3]]
    assert record["skipped"][0]["step"] == "c"
    assert code == 1  # a command failed
    with tarfile.open(out / "b.tar.gz") as tar:
        assert "b/result.json" in tar.getnames() and "b/log.txt" in tar.getnames()
    assert not (out / "a").exists()  # each step's folder is packed, then removed


def test_a_used_work_folder_is_refused(session, tmp_path):
    (tmp_path / "work").mkdir()
    (tmp_path / "work" / "earlier").write_text("keep")
    with pytest.raises(SystemExit) as exit_:
        session.main([str(tmp_path / "out"), "--smoke", "--work", str(tmp_path / "work")])
    assert exit_.value.code == 2 and (tmp_path / "work" / "earlier").read_text() == "keep"


def test_smoke_spots_step_trains_and_brings_back_the_run(tmp_path):
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, "scripts/gpu_session.py", str(out), "--smoke", "--steps", "spots",
                           "--work", str(tmp_path / "work")], cwd=REPO, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    with tarfile.open(out / "spots.tar.gz") as tar:
        names = tar.getnames()
    assert "spots/run/summary.json" in names and "spots/run/config.json" in names
    assert not any("checkpoints" in n for n in names)
