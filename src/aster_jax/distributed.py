"""Several processes or hosts: ``init`` joins one training run through ``jax.distributed``.

A module of its own because it must run before anything touches a device, and importing
``aster_jax.config`` already does (its default ``EnvConfig`` builds the nominal dynamics
parameters as arrays): call ``distributed.init`` first, then import the rest.
"""

from __future__ import annotations

import jax


def init(coordinator: str | None = None, num_processes: int | None = None,
         process_id: int | None = None) -> tuple[int, int]:
    """Join a multi-process run (``jax.distributed.initialize``, the engine JAX ships): every
    process calls this first, before anything touches a device. Unset arguments are found by
    JAX's cluster detection (SLURM, Open MPI, ...) or ``$JAX_COORDINATOR_ADDRESS``. After it,
    ``jax.devices()`` lists the devices of all processes; ``ppo.data_mesh`` splits the env
    batch over them, process 0 writes the run directory, all processes write their shards of
    a checkpoint and resume from it (the run directory must be on a shared file system).
    Returns ``(process index, process count)``."""
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes, process_id=process_id)
    return jax.process_index(), jax.process_count()
