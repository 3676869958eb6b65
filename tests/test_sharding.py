"""train_step on several devices (domcur_jax.sharding): equal to one device, really split,
and the CLI on 2 devices with a resume on 1. The 2-device parts run in subprocesses with
two (or four) CPU devices, since XLA_FLAGS must be set before JAX starts and this process
has one device."""
import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from domcur_jax import distributed
from domcur_jax.sharding import Layout, make_mesh, num_envs_error
from experiments import run

REPO = Path(__file__).resolve().parents[1]
# Float tolerance of a 2-device result against the 1-device one: XLA sums a batch split
# over devices in another order, a few float32 ulps per reduction (measured: <= 3e-6 relative).
RTOL, ATOL = 1e-4, 1e-5
TINY = ["--env", "spots", "--num-envs", "8", "--eval-episodes", "6"]


def on_devices(count: int, argv: list[str], cwd: Path) -> subprocess.CompletedProcess:
    """``python argv...`` in a process with ``count`` CPU devices."""
    flags = " ".join(f for f in os.environ.get("XLA_FLAGS", "").split() if "device_count" not in f)
    env = dict(os.environ, XLA_FLAGS=f"{flags} --xla_force_host_platform_device_count={count}",
               PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable] + argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=900)


def test_num_envs_must_split_evenly_over_the_devices():
    assert num_envs_error(8, 2) is None and num_envs_error(12, 4) is None
    assert num_envs_error(10, 4) == ("num_envs 10 does not divide evenly over 4 devices; allowed: a multiple of 4 "
                                     "(e.g. 8 or 12), or fewer devices (--devices)")
    assert "a multiple of 6 (e.g. 6)" in num_envs_error(4, 3)


def test_one_device_layout_constrains_nothing():
    mesh = make_mesh(1)
    assert mesh.axis_names == ("envs",) and mesh.size == 1
    x = jax.numpy.ones((4, 3))
    for layout in (Layout(), Layout(mesh)):
        assert layout.split(x) is x and layout.replicate(x) is x
    with pytest.raises(ValueError, match="devices must be between 1 and the 1 visible, got 2"):
        make_mesh(2)


def test_buffer_capacity_splits_its_pairs_evenly():
    import envs
    from domcur_jax.config import TrainConfig
    from domcur_jax.train import buffer_capacity

    env = envs.make("spots", episode_length=20)
    config = TrainConfig(num_envs=8, buffer_episodes=66)  # 33 pairs
    assert buffer_capacity(env, config) == (66, None)
    capacity, message = buffer_capacity(env, config, num_devices=4)
    assert capacity == 64 and "64 episodes, not 66, so that its pairs split evenly over 4 devices" in message


@pytest.mark.parametrize("environ, kind", [
    ({}, None),
    ({"JAX_COORDINATOR_ADDRESS": "h0:1234", "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "1"}, "explicit"),
    ({"SLURM_JOB_ID": "7", "SLURM_STEP_NODELIST": "n[1-2]", "SLURM_NTASKS": "2", "SLURM_PROCID": "0",
      "SLURM_LOCALID": "0"}, "slurm"),
    ({"SLURM_JOB_ID": "7", "SLURM_STEP_NODELIST": "n1", "SLURM_NTASKS": "1", "SLURM_PROCID": "0",
      "SLURM_LOCALID": "0"}, None),  # one task: nothing to join
    ({"OMPI_MCA_orte_hnp_uri": "123.0;tcp://h0:5"}, "openmpi"),
])
def test_multihost_environments_are_recognised(environ, kind):
    assert distributed.describes_multihost(environ) == kind


def test_half_an_explicit_multihost_set_up_is_refused():
    with pytest.raises(ValueError, match="JAX_COORDINATOR_ADDRESS set but not JAX_NUM_PROCESSES, JAX_PROCESS_ID"):
        distributed.describes_multihost({"JAX_COORDINATOR_ADDRESS": "h0:1234"})
    assert distributed.initialize({}) is None  # no multi-host run: nothing joined


def test_cli_refuses_more_devices_than_visible(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert run.main(TINY + ["--devices", "3"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "error: --devices 3: only 1 device(s) visible"
    assert os.listdir(tmp_path) == []


def test_cli_refuses_num_envs_that_do_not_split_over_the_devices(tmp_path):
    argv = ["-m", "experiments.run", "--env", "spots", "--num-envs", "6", "--out", "never"]
    result = on_devices(4, argv, tmp_path)
    assert result.returncode == 2, result.stderr[-2000:]
    assert result.stderr.strip() == ("error: num_envs 6 does not divide evenly over 4 devices; allowed: a multiple "
                                     "of 4 (e.g. 4 or 8), or fewer devices (--devices)")
    assert os.listdir(tmp_path) == []


@pytest.fixture(scope="module")
def two_device_step(tmp_path_factory):
    out = tmp_path_factory.mktemp("two") / "step.npz"
    result = on_devices(2, [str(REPO / "tests" / "two_device_step.py"), str(out)], REPO)
    assert result.returncode == 0, result.stderr[-3000:]
    return dict(np.load(out)), json.loads(out.with_suffix(".json").read_text())


def test_two_device_train_steps_equal_one_device(two_device_step):
    arrays, _ = two_device_step
    names = sorted(k.split("/", 1)[1] for k in arrays if k.startswith("one/"))
    assert any("buffer.obs" in n for n in names) and any("metrics/policy_loss" in n for n in names)
    for name in names:
        one, two = arrays["one/" + name], arrays["two/" + name]
        if one.dtype.kind == "f":
            np.testing.assert_allclose(two, one, rtol=RTOL, atol=ATOL, err_msg=name)
        else:  # integers, booleans, keys: exactly
            np.testing.assert_array_equal(two, one, err_msg=name)


def test_two_device_run_really_splits_the_work(two_device_step):
    _, facts = two_device_step
    # The buffer's pairs and a rollout's episodes: half on each device.
    assert facts["buffer_devices"] == 2 and facts["buffer_spec"] == ["envs"]
    assert facts["buffer_shard_pairs"] == [facts["buffer_pairs"] // 2] * 2
    assert facts["rollout_shard_episodes"] == [8, 8]
    assert facts["policy_replicated"]
    # The gradients of the policy, value and model nets are summed over the devices (each
    # computes its minibatch share), so the all-reduces carry at least that many floats.
    assert facts["all_reduced_floats"] >= facts["gradient_floats"] > 0
    # Seeds vmapped on a mesh: the seed axis stays whole, the pairs are split.
    assert facts["seeds_buffer_spec"] == [None, "envs"]


def _states(directory: Path, seeds: list[int]) -> list:
    from domcur_jax import checkpoint
    from domcur_jax.train import make_train
    from experiments.run_dir import train_config_from_record
    import envs

    states = []
    for seed in seeds:
        seed_dir = directory / f"seed{seed}"
        config = train_config_from_record(json.loads((seed_dir / "config.json").read_text())["train"])
        init_fn, _ = make_train(envs.make("spots"), config)
        states.append(checkpoint.restore(seed_dir / "checkpoints", init_fn(jax.random.PRNGKey(0))))
    return states


def test_cli_on_two_devices_with_seeds_resumes_on_one(tmp_path, monkeypatch, capsys):
    argv = ["-m", "experiments.run"] + TINY + ["--seeds", "0", "1", "--iterations", "2", "--checkpoint-every", "1",
                                               "--out", "two"]
    result = on_devices(2, argv, tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "devices=2 seeds 0 1" in result.stdout
    assert json.loads((tmp_path / "two" / "seed0" / "config.json").read_text())["devices"] == 2

    monkeypatch.chdir(tmp_path)
    assert run.main(["--resume", "two", "--iterations", "3"]) == 0  # this process: one device
    assert "devices=1 seeds 0 1" in capsys.readouterr().out
    for seed in (0, 1):
        lines = (tmp_path / "two" / f"seed{seed}" / "metrics.jsonl").read_text().splitlines()
        assert [json.loads(line)["iteration"] for line in lines] == [1, 2, 3]
    # ... and ends where three iterations on one device do, within the float tolerance.
    assert run.main(TINY + ["--seeds", "0", "1", "--iterations", "3", "--checkpoint-every", "1", "--out", "one"]) == 0
    for resumed, straight in zip(_states(tmp_path / "two", [0, 1]), _states(tmp_path / "one", [0, 1])):
        assert int(resumed.iteration) == int(straight.iteration) == 3
        for x, y in zip(jax.tree.leaves(resumed), jax.tree.leaves(straight)):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=RTOL, atol=ATOL)


def test_cli_on_two_processes_writes_each_file_once(tmp_path):
    """Two processes of one CPU device each, joined through JAX_COORDINATOR_ADDRESS /
    JAX_NUM_PROCESSES / JAX_PROCESS_ID, as two hosts would be."""
    import socket

    with socket.socket() as s:  # a free port for the coordinator
        s.bind(("localhost", 0))
        port = s.getsockname()[1]
    argv = [sys.executable, "-m", "experiments.run"] + TINY + ["--iterations", "1", "--checkpoint-every", "1",
                                                               "--out", "run"]
    processes = []
    for i in range(2):
        env = dict(os.environ, JAX_COORDINATOR_ADDRESS=f"localhost:{port}", JAX_NUM_PROCESSES="2",
                   JAX_PROCESS_ID=str(i), PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        env.pop("XLA_FLAGS", None)
        processes.append(subprocess.Popen(argv, cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                                          stderr=subprocess.PIPE, text=True))
    outputs = [p.communicate(timeout=900) for p in processes]
    for i, (p, (out, err)) in enumerate(zip(processes, outputs)):
        assert p.returncode == 0, err[-3000:]
        assert f"process {i} of 2 (explicit): 1 local of 2 devices" in out and "devices=2 seed 0" in out
    run_dir = tmp_path / "run"
    assert len((run_dir / "metrics.jsonl").read_text().splitlines()) == 1  # process 0 logs, once
    assert json.loads((run_dir / "config.json").read_text())["devices"] == 2
    from domcur_jax import checkpoint

    assert checkpoint.all_steps(run_dir / "checkpoints") == [1] and (run_dir / "summary.json").is_file()
