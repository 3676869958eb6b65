"""What every benchmark result records about where and from what it was measured."""
from __future__ import annotations

import datetime
import json
import os
import platform
import re
import subprocess
import sys
from pathlib import Path

import jax

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results"
CODE_ENV = "DOMCUR_JAX_CODE"  # the commit to record where the checkout has no git


def code_version() -> str:
    """Short commit of the checkout, "+dirty" with uncommitted changes to tracked files;
    ``$DOMCUR_JAX_CODE`` where there is no git; else "unknown"."""
    try:
        run = lambda *a: subprocess.run(["git", *a], cwd=REPO, capture_output=True, text=True,  # noqa: E731
                                        check=True).stdout.strip()
        sha = run("rev-parse", "--short", "HEAD")
        return sha + ("+dirty" if run("status", "--porcelain", "--untracked-files=no") else "")
    except (OSError, subprocess.CalledProcessError):
        return os.environ.get(CODE_ENV, "unknown")


def card() -> str:
    """The first device's kind, e.g. "NVIDIA H100 80GB HBM3", or "cpu"."""
    device = jax.devices()[0]
    return getattr(device, "device_kind", None) or device.platform


def card_slug() -> str:
    """``card()`` as a file-name part, e.g. "nvidia_h100_80gb_hbm3"."""
    return re.sub(r"[^a-z0-9]+", "_", card().lower()).strip("_")


def metadata() -> dict:
    """Date, code, card, backend, machine and versions, the same keys for every result."""
    return {
        "date": datetime.date.today().isoformat(), "code": code_version(), "card": card(),
        "backend": jax.default_backend(), "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "jax": jax.__version__, "python": platform.python_version(),
        "command": command_line(),
    }


def command_line() -> str:
    """How this process was started, as one would type it (``python -m NAME ...`` for a module)."""
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    program = f"python -m {spec.name}" if spec is not None else f"python {sys.argv[0]}"
    return " ".join([program, *sys.argv[1:]])


def write_json(path: str | os.PathLike, result: object) -> Path:
    """Write ``result`` as indented JSON through a temporary file, so a crash never leaves half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(result, indent=1) + "\n")
    tmp.replace(path)
    return path
