"""Tiny ``train.run`` runs for the tests: flags that shrink a run to seconds of compute, and the
subprocess call with the shared compilation cache."""

import csv
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# The suite's persistent compilation cache, shared by the pytest workers and every subprocess.
CACHE = Path(os.environ.get("JAXPONG_TEST_CACHE", ROOT / ".jax_cache"))

TINY = [
    "--num-envs", "2", "--chunk-steps", "64", "--buffer-size", "2000", "--learning-starts", "128",
    "--probe-states", "4", "--batch-size", "8", "--train-every", "1", "--gif-frames", "120", "--checkpoint-every", "128",
    "--max-num-frames-per-episode", "500", "--target-update-every", "20", "--seed", "3",
    "--eval-every", "256", "--eval-episodes", "2", "--lr-decay-start", "256", "--lr-decay-end", "640",
]  # fmt: skip


def subprocess_env():
    env = dict(os.environ)
    env["JAX_COMPILATION_CACHE_DIR"] = str(CACHE)
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0.5"
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def train(*args, check=True):
    proc = subprocess.run([sys.executable, "-m", "train.run", "--no-progress", *args], cwd=ROOT, env=subprocess_env(),
                          capture_output=True, text=True, timeout=900)
    if check and proc.returncode != 0:
        raise AssertionError(f"train.run failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return proc


def call_main(main, args, capsys):
    """A command's ``main(argv)`` in this process: ``(exit status, stdout, stderr)``, argparse's
    ``SystemExit`` included. Input errors are found before any program is traced, so a subprocess
    would spend its 5 s (a Python start and the JAX import, on a 2-core CPU) on nothing else; each
    command keeps one case through its real entry point, ``python -m``, in a subprocess."""
    capsys.readouterr()
    try:
        code = main([str(a) for a in args])
    except SystemExit as e:  # as the interpreter exits on it: a message goes to stderr with status 1
        code = e.code
        if isinstance(code, str):
            print(code, file=sys.stderr)
            code = 1
        code = 0 if code is None else code
    out, err = capsys.readouterr()
    return code, out, err


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))
