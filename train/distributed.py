"""Multi-process runs with JAX's distributed runtime: start-up from flags or the environment, and
moving run state between devices (global arrays) and the one process that writes files.

Every process runs the same program on its local devices; the trainer's mesh spans all processes'
devices, so the jitted chunk is one SPMD program across hosts. Only process 0 writes the run
directory (config, metrics, Q snapshots, checkpoints, plots); whatever it writes from device state
is first gathered from all processes, which every process must join.
"""

from __future__ import annotations

import argparse
import os

import jax
import numpy as np


def add_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("multi-process (jax.distributed)")
    group.add_argument("--coordinator-address", default=None, metavar="HOST:PORT",
                       help="address of process 0's coordinator (default: $JAX_COORDINATOR_ADDRESS; under SLURM "
                            "with several tasks JAX finds it itself)")
    group.add_argument("--num-processes", type=int, default=None, help="processes in the run (default: $JAX_NUM_PROCESSES)")
    group.add_argument("--process-id", type=int, default=None, help="this process's index (default: $JAX_PROCESS_ID)")


def _env_int(name: str):
    text = os.environ.get(name)
    if text is None:
        return None
    try:
        return int(text)
    except ValueError:
        raise ValueError(f"invalid ${name} {text!r}: expected an integer") from None


def initialize(args) -> bool:
    """Start ``jax.distributed`` if a coordinator is named (flag or environment) or SLURM runs
    several tasks; before any other JAX call. Returns whether it started."""
    address = args.coordinator_address or os.environ.get("JAX_COORDINATOR_ADDRESS")
    num = args.num_processes if args.num_processes is not None else _env_int("JAX_NUM_PROCESSES")
    pid = args.process_id if args.process_id is not None else _env_int("JAX_PROCESS_ID")
    slurm = (_env_int("SLURM_NTASKS") or 1) > 1
    if address is None and num is None and pid is None and not slurm:
        return False
    if num is not None and num < 1:
        raise ValueError(f"invalid --num-processes {num}: must be >= 1")
    if pid is not None and num is not None and not 0 <= pid < num:
        raise ValueError(f"invalid --process-id {pid}: must be in 0..{num - 1} for --num-processes {num}")
    if address is None and not slurm:
        raise ValueError("--num-processes/--process-id need --coordinator-address (or $JAX_COORDINATOR_ADDRESS)")
    # CPU devices talk across processes through gloo; GPU and TPU backends ignore this setting.
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=address, num_processes=num, process_id=pid)
    return True


def is_writer() -> bool:
    return jax.process_index() == 0


def to_host(tree):
    """Numpy copies of a pytree of (possibly multi-process) arrays; collective across processes."""
    if jax.process_count() == 1:
        return jax.device_get(tree)
    from jax.experimental import multihost_utils

    return multihost_utils.process_allgather(tree, tiled=True)


def to_devices(tree, shardings):
    """Numpy arrays (the same on every process) placed as global arrays with ``shardings``."""
    return jax.tree_util.tree_map(
        lambda x, s: jax.make_array_from_callback(np.shape(x), s, lambda index: np.asarray(x)[index]), tree, shardings)
