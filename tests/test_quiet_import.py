"""Importing the library and building an MJX env prints nothing (mujoco.mjx's warp notices
included), so a user's script and its logs stay clean."""
import subprocess
import sys

import pytest


def test_library_import_and_env_build_print_nothing():
    pytest.importorskip("mujoco")
    done = subprocess.run([sys.executable, "-c", "import envs, domcur_jax.train; envs.make('findbox')"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout == "" and done.stderr == ""
