"""Shared test set-up: a persistent XLA compilation cache (compiling dominates CPU test time) and
the ``--run-slow`` switch for the long parity sweeps."""

import jax
import pytest
from tiny_runs import CACHE

jax.config.update("jax_compilation_cache_dir", str(CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def pytest_addoption(parser):
    parser.addoption("--run-slow", action="store_true", help="also run the long parity sweeps")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--run-slow"):
        return
    skip = pytest.mark.skip(reason="long sweep: run with --run-slow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
