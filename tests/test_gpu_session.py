"""scripts/gpu_session.py: steps run in order while their expected time is left, each packed as
it ends, exit codes recorded; --smoke runs the real spots step at its smallest size; the
profile step's commands and packing, and benchmarks/profile_step.py, which it runs."""
import importlib.util
import json
import subprocess
import sys
import tarfile
import types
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


@pytest.fixture
def faked_commands(session, monkeypatch):
    """session.run faked: each command is recorded (without the interpreter) and succeeds at once."""
    commands = []

    def fake_run(command, log, timeout):
        commands.append(command[1:])
        return session._run([sys.executable, "-c", "pass"], log, 30)

    monkeypatch.setattr(session, "run", fake_run)
    return commands


def findbox_policies(tmp_path: Path) -> Path:
    """A folder that passes for a findbox_train 'runs' folder (its seed0 has a config.json)."""
    policies = tmp_path / "runs"
    (policies / "seed0").mkdir(parents=True)
    (policies / "seed0" / "config.json").write_text("{}")
    return policies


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


def test_every_step_has_a_gpu_and_a_smoke_budget(session):
    assert set(session.GPU.expected_s) == set(session.STEPS) == set(session.SMOKE.expected_s)
    assert all(session.GPU.expected_s[name] > 0 for name in session.STEPS)
    assert list(session.STEPS).index("profile") == list(session.STEPS).index("peers") + 1


def test_peers_and_profile_steps_run_their_benchmarks_and_bring_back_small_traces(session, tmp_path, monkeypatch):
    """The profile step traces spots, then findbox, cold, under --work; a perfetto trace comes
    back only within PACKED_TRACE_BYTES, the summaries always (commands faked: no JAX runs)."""
    commands = []

    def fake_run(command, log, timeout):
        commands.append(command[1:])
        args = command[3:]
        if command[2] == "benchmarks.profile_step":
            env, out, trace = (args[args.index(flag) + 1] for flag in ("--env", "--out", "--trace-dir"))
            (Path(out) / f"profile_{env}.json").write_text("{}")
            run_dir = Path(trace) / "plugins" / "profile" / "run"
            run_dir.mkdir(parents=True)
            (run_dir / "perfetto_trace.json.gz").write_bytes(b"x" * (10 if env == "spots" else 200))
            (run_dir / "host.xplane.pb").write_bytes(b"x")
        return session._run([sys.executable, "-c", "pass"], log, 30)

    monkeypatch.setattr(session, "run", fake_run)
    monkeypatch.setattr(session, "PACKED_TRACE_BYTES", 100)
    out, work = tmp_path / "out", tmp_path / "work"
    assert session.main([str(out), "--smoke", "--steps", "profile", "peers", "--work", str(work)]) == 0
    modules = [(c[1], c[c.index("--env") + 1]) for c in commands]
    assert modules == [("benchmarks.peers", "findbox"), ("benchmarks.peers", "spots")] + \
        [("benchmarks.profile_step", "spots")] * 3 + [("benchmarks.profile_step", "findbox")] * 2
    profiles = [c for c in commands if c[1] == "benchmarks.profile_step"]
    # Each env with the parallel and the stepwise filter; spots also with --deterministic.
    variants = [(c[c.index("--env") + 1], "stepwise" in c, "--deterministic" in c) for c in profiles]
    assert variants == [("spots", False, False), ("spots", True, False), ("spots", False, True),
                        ("findbox", False, False), ("findbox", True, False)]
    assert len({c[c.index("--trace-dir") + 1] for c in profiles}) == len(profiles)  # a new trace folder each
    assert all("--no-cache" in c and Path(c[c.index("--trace-dir") + 1]).is_relative_to(work) for c in profiles)
    assert profiles[0][profiles[0].index("--env") + 2:][:len(session.SMOKE.profile_spots)] == \
        list(session.SMOKE.profile_spots)
    with tarfile.open(out / "profile.tar.gz") as tar:
        names = set(tar.getnames())
        log = tar.extractfile("profile/log.txt").read().decode()
    assert {"profile/profile_spots.json", "profile/profile_findbox.json",
            "profile/trace_spots0/perfetto_trace.json.gz", "profile/trace_spots2/perfetto_trace.json.gz"} <= names
    assert not any("findbox/" in n or n.startswith("profile/trace_findbox") or n.endswith(".xplane.pb") for n in names)
    assert "stays on the machine" in log and "findbox" in log.split("stays on the machine")[0].splitlines()[-1]


# benchmarks/profile_step.py, which the profile step runs: what it counts as device time.

def _event(line, start, duration, name="op"):
    from benchmarks import profile_step
    return profile_step.Event(line, name, float(start), float(duration))


def test_own_times_subtract_only_the_events_nested_on_the_same_line():
    from benchmarks import profile_step
    events = [_event("a", 0, 100, "while"), _event("a", 10, 20), _event("a", 40, 20, "body"),
              _event("a", 45, 5), _event("b", 10, 50), _event("a", 120, 7)]
    assert profile_step.self_times(events) == [60.0, 20.0, 15.0, 5.0, 50.0, 7.0]


def test_device_events_count_a_gpus_streams_or_else_xlas_host_ops():
    from benchmarks import profile_step
    ns = types.SimpleNamespace
    ev = lambda name, stats=(): ns(name=name, start_ns=0.0, duration_ns=1.0, stats=list(stats))  # noqa: E731
    host = ns(name="/host:CPU", lines=[ns(name="python", events=[ev("jit", [("hlo_op", "x")])]),
                                       ns(name="tf_XLAEigen/1", events=[ev("fusion.1", [("hlo_op", "fusion.1")]),
                                                                        ev("StartRegion")])])
    gpu = ns(name="/device:GPU:0", lines=[ns(name="Stream #7(Compute)", events=[ev("loop_fusion")]),
                                          ns(name="XLA Ops", events=[ev("fusion.3")])])
    assert [(e.line, e.name) for e in profile_step.device_events([host])] == [("/host:CPU tf_XLAEigen/1", "fusion.1")]
    assert [(e.line, e.name) for e in profile_step.device_events([host, gpu])] == \
        [("/device:GPU:0 Stream #7(Compute)", "loop_fusion")]


def test_device_time_ranks_ops_by_own_time_per_iteration():
    from benchmarks import profile_step
    ms = 1e6  # ns
    events = [_event("s", 0, 15 * ms, "loop"), _event("s", 0, 10 * ms, "small"), _event("s", 20 * ms, 30 * ms, "big"),
              _event("s", 60 * ms, 30 * ms, "big"), _event("t", 0, 40 * ms, "mid")]  # "small" runs inside "loop"
    summary = profile_step.device_time(events, iterations=2, traced_s=0.2, top=2)
    assert [op["name"] for op in summary["top_ops"]] == ["big", "mid"]
    assert summary["top_ops"][0] == {"name": "big", "total_ms": 60.0, "count": 2, "share": round(60 / 115, 4)}
    assert summary["busy_s_per_iteration"] == pytest.approx(0.0575) and summary["events_per_iteration"] == 2.5
    assert summary["busy_fraction"] == pytest.approx(0.575)
    assert summary["lines"]["s"] == {"events": 4, "busy_ms": 75.0}


def test_profile_step_traces_spots_on_the_cpu_and_summarises_it(tmp_path):
    from benchmarks import profile_step
    assert profile_step.main(["--env", "spots", "--preset", "cpu", "--num-envs", "8", "--warmup", "0",
                              "--iterations", "2", "--top", "5", "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "profile_spots_8.json").read_text())
    assert len(summary["iteration_s"]) == 2 and summary["iteration_s_median"] > 0
    assert summary["first_iteration"] > 0 and set(summary["compile"]) == {"lower_s", "compile_s"}
    device = summary["device_time"]
    assert len(device["top_ops"]) == 5 and device["events_per_iteration"] > 100
    assert 0 < device["busy_s_per_iteration"] and all(line.startswith("/host:CPU") for line in device["lines"])
    assert any(f["path"].endswith("perfetto_trace.json.gz") for f in summary["trace_files"])


@pytest.mark.parametrize("argv, message", [
    (["--num-envs", "7"], "--num-envs 7: num_envs must be even"),
    (["--num-envs", "8", "--phase", "train_step_warmup", "--iterations", "1000000"], "run past the model-only warm-up"),
    (["--iterations", "0"], "--iterations must be a positive integer"),
])
def test_profile_step_refuses_bad_input_in_one_line(tmp_path, capsys, argv, message):
    from benchmarks import profile_step
    with pytest.raises(SystemExit) as exit_:
        profile_step.main(["--env", "spots", "--preset", "cpu", *argv, "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip()
    assert exit_.value.code == 2 and message in err and "\n" not in err


def test_findbox_repeat_and_the_grids_run_deterministic_commands_into_new_folders(session, tmp_path, monkeypatch,
                                                                                  faked_commands):
    """findbox_train and findbox_repeat train the same command, --deterministic, into two run
    folders and number their rows 1 and 2; each grid sweeps its env's variants file (commands faked)."""
    commands = faked_commands
    monkeypatch.setattr(session, "copy_run_files", lambda runs, dest: None)
    out, work = tmp_path / "out", tmp_path / "work"
    steps = ["findbox_train", "findbox_repeat", "findbox_grid", "spots_grid"]
    assert session.main([str(out), "--smoke", "--steps", *steps, "--work", str(work)]) == 0
    trains = [c for c in commands if c[1] == "experiments.run"]
    rows = [c for c in commands if c[1] == "benchmarks.findbox_seeds"]
    grids = [c for c in commands if c[1] == "benchmarks.seed_sweep"]
    assert len(trains) == len(rows) == len(grids) == 2
    assert all("--deterministic" in c for c in trains + grids)
    assert trains[0][:trains[0].index("--out")] == trains[1][:trains[1].index("--out")]
    folders = [c[c.index("--out") + 1] for c in trains]
    assert folders[0] != folders[1] and [r[2] for r in rows] == folders
    assert [r[r.index("--run") + 1] for r in rows] == ["1", "2"]
    assert [g[g.index("--env") + 1] for g in grids] == ["findbox", "spots"]
    assert all(Path(g[g.index("--variants") + 1]).is_file() for g in grids)


def test_fetchslide_trains_its_three_policies_then_evaluates_them_by_runs(session, tmp_path, monkeypatch):
    """The fetchslide_train steps train each learned collector into its own folder; fetchslide evaluates
    exactly those (--runs) and brings back only small files (commands faked)."""
    commands = []

    def fake_run(command, log, timeout):
        commands.append(command[1:])
        if command[2] == "experiments.run":
            (Path(command[command.index("--out") + 1]) / "policy").mkdir(parents=True)
        if command[2] == "experiments.evaluate":
            evaluation = Path(command[command.index("--out") + 1])
            (evaluation / "episodes").mkdir(parents=True)
            for name in ("results.json", "table1_xi_error.md", "xi_error_vs_t.png", "episodes.npz"):
                (evaluation / name).write_text("x")
        return session._run([sys.executable, "-c", "pass"], log, 30)

    monkeypatch.setattr(session, "run", fake_run)
    monkeypatch.setattr(session, "copy_run_files", lambda runs, dest: None)
    out, work = tmp_path / "out", tmp_path / "work"
    assert session.main([str(out), "--smoke", "--steps", *session.FETCHSLIDE_TRAIN_STEPS, "fetchslide",
                         "--work", str(work)]) == 0
    trains = [c for c in commands if c[1] == "experiments.run"]
    assert [c[c.index("--method") + 1] for c in trains] == list(session.FETCHSLIDE_METHODS)
    folders = [c[c.index("--out") + 1] for c in trains]
    (evaluate,) = [c for c in commands if c[1] == "experiments.evaluate"]
    assert evaluate[evaluate.index("--runs") + 1:evaluate.index("--runs") + 4] == folders
    with tarfile.open(out / "fetchslide.tar.gz") as tar:
        names = set(tar.getnames())
    assert {"fetchslide/results.json", "fetchslide/table1_xi_error.md", "fetchslide/xi_error_vs_t.png"} <= names
    assert not any("npz" in n or "episodes" in n for n in names)


def test_parallel_variants_run_one_sweep_per_variant_at_once(session, tmp_path, monkeypatch):
    """--parallel-variants: one seed_sweep process per variant of --variants, each with its own
    one-variant file, JSONL and log, started before any ends (commands faked: each sleeps)."""
    variants = tmp_path / "v.json"
    variants.write_text(json.dumps([["a", {}], ["b", {"r_cur_min": 0.0}], ["c", {"ppo": {"epochs": 2}}]]))
    started = []
    real_popen = session.subprocess.Popen

    def fake_popen(command, **kwargs):
        started.append((command[1:], kwargs["env"]["XLA_PYTHON_CLIENT_MEM_FRACTION"]))
        return real_popen([sys.executable, "-c", "import time; time.sleep(1)"], **kwargs)

    monkeypatch.setattr(session.subprocess, "Popen", fake_popen)
    out, work = tmp_path / "out", tmp_path / "work"
    t0 = session.time.time()
    assert session.main([str(out), "--smoke", "--steps", "findbox_grid", "--variants", str(variants),
                         "--parallel-variants", "--work", str(work)]) == 0
    assert session.time.time() - t0 < 2.5  # three 1 s processes side by side, not one after another
    assert len(started) == 3 and all(fraction == "0.30" for _, fraction in started)
    with tarfile.open(out / "findbox_grid.tar.gz") as tar:
        tar.extractall(tmp_path / "unpacked")
    step = tmp_path / "unpacked" / "findbox_grid"
    for i, (command, _) in enumerate(started):
        one = json.loads((step / Path(command[command.index("--variants") + 1]).name).read_text())
        assert one == [json.loads(variants.read_text())[i]]
        assert command[command.index("--json") + 1].endswith(f"findbox_grid{i}.jsonl")
        assert "--deterministic" in command and (step / f"log{i}.txt").is_file()
    assert (step / "exit_codes").read_text().splitlines()[0].startswith("0 ")


def test_identifier_data_splits_seed0s_domain_curiosity_data_at_each_episode_count(session, tmp_path, monkeypatch):
    """findbox_identifier_data: one findbox_table1_split per episode count, smallest first, on
    the --policies run's seed 0 and domain curiosity alone, each into its own JSON (commands faked);
    without policies it says so and runs nothing."""
    commands = []

    def fake_run(command, log, timeout):
        commands.append((command[1:], timeout))
        return session._run([sys.executable, "-c", "pass"], log, 30)

    monkeypatch.setattr(session, "run", fake_run)
    policies = findbox_policies(tmp_path)
    out = tmp_path / "out"
    assert session.main([str(out), "--smoke", "--steps", "findbox_identifier_data", "--policies", str(policies),
                         "--work", str(tmp_path / "work")]) == 0
    splits = [c for c, _ in commands if c[1] == "benchmarks.findbox_table1_split"]
    assert len(splits) == len(commands) == len(session.SMOKE.identifier_episodes) == 2
    assert [c[c.index("--episodes") + 1] for c in splits] == list(session.SMOKE.identifier_episodes)
    assert all(c[c.index("--runs") + 1] == str(policies / "seed0") for c in splits)
    assert all(c[c.index("--collectors") + 1:c.index("--episodes")] == ["domain_curiosity"] for c in splits)
    outs = [Path(c[c.index("--out") + 1]).name for c in splits]
    assert outs == [f"split_{n}_episodes.json" for n in session.SMOKE.identifier_episodes]
    assert all(t > 0 for _, t in commands)

    commands.clear()
    assert session.main([str(tmp_path / "out2"), "--smoke", "--steps", "findbox_identifier_data",
                         "--work", str(tmp_path / "work2")]) == 0
    assert commands == []
    with tarfile.open(tmp_path / "out2" / "findbox_identifier_data.tar.gz") as tar:
        log = tar.extractfile("findbox_identifier_data/log.txt").read().decode()
    assert "no findbox policies" in log


def test_the_two_findbox_eval_steps_evaluate_seed_0s_policy_at_evaluation_seeds_0_and_1(session, tmp_path,
                                                                                      faked_commands):
    """findbox_eval and findbox_eval_second run the same evaluation of the --policies run's seed 0,
    one evaluation seed each (0, then 1), into their own folders (commands faked)."""
    commands = faked_commands
    policies = findbox_policies(tmp_path)
    assert session.main([str(tmp_path / "out"), "--smoke", "--steps", "findbox_eval_second", "findbox_eval",
                         "--policies", str(policies), "--work", str(tmp_path / "work")]) == 0
    assert [c[1] for c in commands] == ["experiments.evaluate"] * 2
    assert [c[c.index("--first-seed") + 1] for c in commands] == ["0", "1"]
    assert all(c[c.index("--runs") + 1] == str(policies / "seed0") for c in commands)
    drop = lambda c: [a for i, a in enumerate(c) if "--first-seed" not in (a, c[i - 1]) and "--out" not in (a, c[i - 1])]  # noqa: E731
    assert drop(commands[0]) == drop(commands[1])
    outs = [Path(c[c.index("--out") + 1]).parent.name for c in commands]
    assert outs == ["findbox_eval", "findbox_eval_second"]


def test_a_grid_of_one_variant_sweeps_that_entry_alone(session, tmp_path, faked_commands, capsys):
    """--variant K: the grid's seed_sweep gets a file holding only the K-th entry of --variants
    (commands faked); a K outside the file, or one without --variants, is refused before anything runs."""
    variants = tmp_path / "v.json"
    variants.write_text(json.dumps([["a", {}], ["b", {"r_cur_min": 0.0}], ["c", {"ppo": {"epochs": 2}}]]))
    commands = faked_commands
    out = tmp_path / "out"
    assert session.main([str(out), "--smoke", "--steps", "findbox_grid", "--variants", str(variants),
                         "--variant", "1", "--work", str(tmp_path / "work")]) == 0
    (command,) = commands
    with tarfile.open(out / "findbox_grid.tar.gz") as tar:
        picked = json.load(tar.extractfile(f"findbox_grid/{Path(command[command.index('--variants') + 1]).name}"))
    assert picked == [["b", {"r_cur_min": 0.0}]]
    for bad in (["--variants", str(variants), "--variant", "3"], ["--variant", "0"]):
        with pytest.raises(SystemExit) as exit_:
            session.main([str(tmp_path / "out2"), "--smoke", "--steps", "findbox_grid", *bad,
                          "--work", str(tmp_path / "work2")])
        assert exit_.value.code == 2 and "--variant" in capsys.readouterr().err
    assert len(commands) == 1 and not (tmp_path / "out2").exists()


def test_together_hands_the_grid_to_one_seed_sweep_and_excludes_parallel_variants(session, tmp_path, faked_commands,
                                                                                   capsys):
    """--together: one seed_sweep command with --together over the whole file (commands
    faked); with --parallel-variants it is refused before anything runs."""
    variants = tmp_path / "v.json"
    variants.write_text(json.dumps([["a", {}], ["b", {"ppo": {"learning_rate": 1e-4}}]]))
    commands = faked_commands
    assert session.main([str(tmp_path / "out"), "--smoke", "--steps", "findbox_grid", "--variants", str(variants),
                         "--together", "--work", str(tmp_path / "work")]) == 0
    (command,) = commands
    assert "--together" in command and command[command.index("--variants") + 1] == str(variants)
    with pytest.raises(SystemExit) as exit_:
        session.main([str(tmp_path / "out2"), "--smoke", "--steps", "findbox_grid", "--variants", str(variants),
                      "--together", "--parallel-variants", "--work", str(tmp_path / "work2")])
    assert exit_.value.code == 2 and "choose one" in capsys.readouterr().err
    assert len(commands) == 1 and not (tmp_path / "out2").exists()
