"""Joining a multi-host run: ``jax.distributed.initialize`` when the environment describes one.

Each host runs the same command; afterwards ``jax.devices()`` lists the devices of every
host, so ``domcur_jax.sharding.make_mesh`` spans them all. Two ways to describe the run:

- explicit: ``JAX_COORDINATOR_ADDRESS`` (host:port of process 0), ``JAX_NUM_PROCESSES`` and
  ``JAX_PROCESS_ID`` on every host;
- a cluster JAX detects by itself (``jax.distributed``'s cluster environments): a SLURM job
  step with more than one task, or Open MPI's ``mpirun``.

Only the primary process (``jax.process_index() == 0``) writes a run's logs and summaries;
checkpoints are written by all of them together (orbax).
"""
from __future__ import annotations

import os
from typing import Mapping

EXPLICIT = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")
SLURM = ("SLURM_JOB_ID", "SLURM_STEP_NODELIST", "SLURM_NTASKS", "SLURM_PROCID", "SLURM_LOCALID")
OPEN_MPI = "OMPI_MCA_orte_hnp_uri"
_joined: str | None = None  # this process's line once it joined (jax.distributed initialises once)


def describes_multihost(environ: Mapping[str, str]) -> str | None:
    """Which multi-host set-up ``environ`` describes ("explicit", "slurm", "openmpi"), or None.

    Raises ValueError for a half-given explicit set-up, which would otherwise train alone."""
    given = [name for name in EXPLICIT if environ.get(name)]
    if given:
        if len(given) < len(EXPLICIT):
            missing = ", ".join(name for name in EXPLICIT if name not in given)
            raise ValueError(f"multi-host run: {', '.join(given)} set but not {missing}")
        return "explicit"
    if all(name in environ for name in SLURM) and int(environ["SLURM_NTASKS"]) > 1:
        return "slurm"
    if OPEN_MPI in environ:
        return "openmpi"
    return None


def initialize(environ: Mapping[str, str] | None = None) -> str | None:
    """Join the multi-host run the environment describes (before anything touches a device);
    returns a line saying which process this is, or None when there is no such run."""
    global _joined
    environ = os.environ if environ is None else environ
    kind = describes_multihost(environ)
    if kind is None or _joined is not None:
        return _joined if kind else None
    import jax

    # CPU devices of different processes talk through gloo (no effect on GPU devices).
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    if kind == "explicit":
        try:
            num_processes, process_id = int(environ["JAX_NUM_PROCESSES"]), int(environ["JAX_PROCESS_ID"])
        except ValueError:
            raise ValueError("JAX_NUM_PROCESSES and JAX_PROCESS_ID must be integers, got "
                             f"{environ['JAX_NUM_PROCESSES']!r} and {environ['JAX_PROCESS_ID']!r}") from None
        jax.distributed.initialize(environ["JAX_COORDINATOR_ADDRESS"], num_processes, process_id)
    else:
        jax.distributed.initialize()  # the cluster's own variables say the rest
    _joined = (f"process {jax.process_index()} of {jax.process_count()} ({kind}): {jax.local_device_count()} "
               f"local of {jax.device_count()} devices")
    return _joined


def is_primary() -> bool:
    """Whether this process writes the run's files (always, on one host)."""
    import jax

    return jax.process_index() == 0
