"""Data-parallel training: 2 devices compute what 1 device computes, and 2 processes under
jax.distributed write one consistent run directory.

CPU devices are forced with ``XLA_FLAGS=--xla_force_host_platform_device_count``, which must be
set before JAX starts, so every run here is a subprocess.
"""

from __future__ import annotations

import csv
import json
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from tiny_runs import ROOT, subprocess_env

from train.config import Config

# Fully random actions (epsilon 1 throughout): the acting does not depend on the parameters, so
# both runs see the same transitions, and only the updates' floating-point sums can differ.
RUN = [
    "--num-envs", "2", "--batch-size", "16", "--train-every", "1", "--chunk-steps", "64", "--buffer-size", "2000",
    "--learning-starts", "128", "--probe-states", "4", "--gif-frames", "0", "--checkpoint-every", "256",
    "--max-num-frames-per-episode", "240", "--target-update-every", "50", "--seed", "5",
    "--eval-every", "0", "--epsilon-start", "1", "--epsilon-min", "1", "--total-steps", "384",
]  # fmt: skip
TOTAL = 384
UPDATES = (TOTAL - 128) // 2  # one update per vector step once learning starts: 128


def _env(devices: int):
    """The tests' subprocess environment (shared compilation cache), with ``devices`` CPU devices."""
    env = subprocess_env()
    env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}"
    env["JAX_PLATFORMS"] = "cpu"
    return env


def _cmd(*args):
    return [sys.executable, "-m", "train.run", "--no-progress", *RUN, *args]


def _train(devices_visible: int, *args):
    proc = subprocess.run(_cmd(*args), cwd=ROOT, env=_env(devices_visible), capture_output=True, text=True, timeout=900)
    if proc.returncode != 0:
        raise AssertionError(f"train.run failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return proc


def _rows(run_dir: Path):
    with open(run_dir / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def _checkpoints(a: Path, b: Path):
    """Both runs' ``latest.npz``: their metas and ``{leaf: (a's, b's)}``, the same leaves in both
    (``__meta__`` aside, which holds the wall-clock seconds)."""
    from train import checkpoint

    meta_a, meta_b = (checkpoint.load_meta(d / "checkpoints" / "latest.npz") for d in (a, b))
    with np.load(a / "checkpoints" / "latest.npz") as za, np.load(b / "checkpoints" / "latest.npz") as zb:
        assert sorted(za.files) == sorted(zb.files)
        leaves = {k: (za[k], zb[k]) for k in za.files if k != "__meta__"}
    return meta_a, meta_b, leaves


def _assert_same_training(a: Path, b: Path, rtol: float):
    """The same transitions and counts exactly, the losses within ``rtol``. Q-values and parameters
    are left out: over a whole run their rounding differences grow (see the first test below)."""
    rows_a, rows_b = _rows(a), _rows(b)
    assert len(rows_a) >= 4 and len(rows_a) == len(rows_b)
    for ra, rb in zip(rows_a, rows_b):
        for k in ("episode", "env_steps", "total_reward", "score", "length", "epsilon"):
            assert ra[k] == rb[k], (k, ra, rb)
        # atol 1e-4: late losses fall to ~4e-5, where the drift measured 1e-5; the first losses
        # are ~7e-3, where a wrong average or a lost optimizer state is off by O(1).
        np.testing.assert_allclose(float(ra["loss"]), float(rb["loss"]), rtol=rtol, atol=1e-4, err_msg=str((ra, rb)))
    meta_a, meta_b, leaves = _checkpoints(a, b)
    assert meta_a["agent_steps"] == meta_b["agent_steps"] == TOTAL and meta_a["episodes"] == meta_b["episodes"]
    (updates,) = [k for k in leaves if k.endswith(".updates")]
    assert int(leaves[updates][0]) == int(leaves[updates][1]) == UPDATES
    for k, (xa, xb) in leaves.items():
        if "buffer" in k or "env_state" in k or k.endswith(("obs", ".first", ".rng")) or xa.dtype.kind != "f":
            # env, replay and every count (Adam's step counts, updates, episodes): identical
            np.testing.assert_array_equal(xa, xb, err_msg=k)


def _assert_identical_training(a: Path, b: Path):
    """The same metrics, Q snapshots and checkpoint leaves, exactly (the wall-clock seconds aside)."""
    from train.metrics import load_q_snapshots

    assert _rows(a) == _rows(b) and len(_rows(a)) >= 4
    np.testing.assert_array_equal(load_q_snapshots(a / "q_snapshots")[1], load_q_snapshots(b / "q_snapshots")[1])
    meta_a, meta_b, leaves = _checkpoints(a, b)
    assert {**meta_a, "seconds": 0} == {**meta_b, "seconds": 0} and meta_a["agent_steps"] == TOTAL
    for k, (xa, xb) in leaves.items():
        np.testing.assert_array_equal(xa, xb, err_msg=k)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("dist")
    # The one-device run sees one device, as the one-device resume below does: the two share their
    # compiled programs (XLA_FLAGS are part of the compilation cache's key).
    one = _train(1, "--devices", "1", "--out", str(root / "one"))
    two = _train(2, "--devices", "2", "--out", str(root / "two"))
    return root, one, two


def test_two_devices_compute_what_one_device_computes(runs):
    root, one, two = runs
    assert "on 1 cpu device;" in one.stderr and "on 2 cpu devices;" in two.stderr
    assert json.loads((root / "two" / "config.json").read_text())["devices"] == 2
    # Whole runs drift apart: rounding differences grow over the updates (the next test compares
    # one update at a time): over 320 updates the probe Q-values differed by up to ~15% (0.008 on
    # values of 0.05). The transitions stay identical and the losses within 5%.
    _assert_same_training(root / "one", root / "two", rtol=0.05)


def test_an_update_on_two_devices_computes_what_one_device_computes():
    """The trainer's update from the same state on the same batch, split across 2 devices: the same
    loss, gradient and parameters up to the order of floating-point sums.

    Whole runs are compared above only loosely because rounding differences grow over many updates
    (a pre-activation or a Double-DQN argmax that lands the other side of a tie changes a later
    gradient outright: measured over chunks of 64 updates, from 4e-8 to 4.3e-4 on a parameter,
    depending on the CPU); one update at a time is where the sharded arithmetic itself shows.
    """
    proc = subprocess.run([sys.executable, str(ROOT / "tests" / "two_device_update.py"), "4"], cwd=ROOT, env=_env(2),
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert len(report) == 4
    for r in report:
        assert abs(r["loss_one"] - r["loss_two"]) <= 1e-5 * abs(r["loss_one"]), r
        assert r["grad_rel"] < 1e-5, r  # the slicing and the mean across devices that make_update uses
        # The update itself: without the average (each device stepping on its own half batch) the
        # parameters would differ by a fair part of Adam's step, which is about the learning rate.
        assert r["param_step"] > 0.5 * Config().learning_rate, r
        assert r["param_diff"] < 1e-6, r


def test_a_two_device_checkpoint_resumes_on_one_device(runs, tmp_path):
    root, _, _ = runs
    part = tmp_path / "part"
    _train(2, "--devices", "2", "--out", str(part), "--total-steps", "256")
    proc = subprocess.run([sys.executable, "-m", "train.run", "--no-progress", "--resume", str(part)],
                          cwd=ROOT, env=_env(1), capture_output=True, text=True, timeout=900)
    assert proc.returncode == 2 and "--devices 2" in proc.stderr and "Traceback" not in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "train.run", "--no-progress", "--resume", str(part),
                           "--total-steps", str(TOTAL), "--devices", "1"],
                          cwd=ROOT, env=_env(1), capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr
    assert "resumed at step 256" in proc.stderr and "on 1 cpu device;" in proc.stderr
    _assert_same_training(root / "one", part, rtol=0.05)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_write_one_consistent_run_directory(runs, tmp_path):
    root, _, _ = runs
    out = tmp_path / "multi"
    address = f"127.0.0.1:{_free_port()}"
    # Without the shared compilation cache: JAX keys its entries by process and only process 0
    # writes them, so on a rerun process 0 would load its programs while process 1 compiled its
    # own, and a process that waits more than gloo's 30 s for its peer's first collective fails.
    env = {**_env(1), "JAX_ENABLE_COMPILATION_CACHE": "false"}
    procs = [subprocess.Popen(_cmd("--out", str(out), "--coordinator-address", address, "--num-processes", "2",
                                   "--process-id", str(i)),
                              cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    results = [p.communicate(timeout=900) for p in procs]
    for p, (stdout, stderr) in zip(procs, results):
        assert p.returncode == 0, f"process failed ({p.returncode}):\n{stdout}\n{stderr}"
    assert "on 2 cpu devices in 2 processes" in results[0][1]
    assert "outputs:" in results[0][0] and "outputs:" not in results[1][0]  # one writer
    assert not list(out.rglob(".*.tmp-*"))
    # The same SPMD program as one process with two devices, whose all-reduce of two halves is the
    # same sum either way: the same run directory's contents, bit for bit.
    _assert_identical_training(root / "two", out)
