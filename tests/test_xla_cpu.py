"""domcur_jax.xla_cpu: the MJX flags join XLA_FLAGS before JAX starts, and only then."""
import os
import subprocess
import sys

import pytest

from domcur_jax import xla_cpu


def _python(code: str, xla_flags: str) -> str:
    env = {**os.environ, "XLA_FLAGS": xla_flags}
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True,
                          timeout=120).stdout.strip()


def test_flags_are_added_before_jax_starts_and_kept_when_named():
    code = "import os; from domcur_jax import xla_cpu; print(xla_cpu.use_mjx_flags(), os.environ['XLA_FLAGS'])"
    assert _python(code, "--xla_cpu_enable_fast_math=false") == (
        "True --xla_cpu_enable_fast_math=false --xla_cpu_use_fusion_emitters=false")
    # A value the user chose for the same flag stays.
    assert _python(code, "--xla_cpu_use_fusion_emitters=true") == "True --xla_cpu_use_fusion_emitters=true"


def test_after_jax_started_the_flags_are_refused_with_a_warning():
    code = ("import os, warnings, jax; jax.numpy.zeros(1).block_until_ready(); from domcur_jax import xla_cpu\n"
            "with warnings.catch_warnings(record=True) as w:\n"
            "    warnings.simplefilter('always'); ok = xla_cpu.use_mjx_flags()\n"
            "print(ok, os.environ['XLA_FLAGS'] == '', 'cannot apply' in str(w[0].message))")
    assert _python(code, "") == "False True True"


def test_the_command_line_sets_them_for_mjx_envs_only(monkeypatch, tmp_path):
    import argparse
    import json

    from experiments import cli

    monkeypatch.setattr(xla_cpu.xla_bridge, "backends_are_initialized", lambda: False)
    for env_name, expected in (("spots", ""), ("nope", ""), ("findbox", " ".join(xla_cpu.MJX_FLAGS))):
        monkeypatch.setenv("XLA_FLAGS", "")
        cli.prepare_backend(env_name)
        assert os.environ["XLA_FLAGS"] == expected, env_name
    run = tmp_path / "run"
    (run / "seed1").mkdir(parents=True)
    (run / "seed1" / "config.json").write_text(json.dumps({"env": "fetchslide"}))
    assert cli.named_env(argparse.Namespace(env=None, resume=str(run))) == "fetchslide"
    assert cli.named_env(argparse.Namespace(env="spots", resume=str(run))) == "spots"
    assert cli.named_env(argparse.Namespace(run_dir=str(tmp_path / "missing"))) is None


@pytest.mark.parametrize("name", ["findbox", "fetchslide", "scene"])
def test_mjx_environments_say_so(name):
    import envs

    assert envs.env_class(name).uses_mjx and not envs.env_class("spots").uses_mjx


def test_with_an_accelerator_plugin_installed_the_cpu_flags_stay_out(monkeypatch):
    class Plugin:
        name = "xla_cuda12"

    monkeypatch.setattr(xla_cpu.importlib.metadata, "entry_points", lambda group: [Plugin()] if group == "jax_plugins" else [])
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_enable_fast_math=false")
    monkeypatch.delenv("JAX_PLATFORMS", raising=False)
    assert xla_cpu.accelerator_plugins() == ["xla_cuda12"]
    assert xla_cpu.use_mjx_flags() is True and os.environ["XLA_FLAGS"] == "--xla_cpu_enable_fast_math=false"
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")  # the CPU alone: the plugin does not count
    assert xla_cpu.accelerator_plugins() == []
