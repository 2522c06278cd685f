"""Every program a whole ``train.run`` compiles, cold, for one or more checkouts side by side.

``benchmarks/trainer_compile.py`` times the trainer's ``init`` and chunk inside one process; a run
also compiles its evaluation player and its GIF, and the persistent cache cannot help a user's first
run. Here each round starts ``python -m train.run`` once per checkout, in turn (so a drift of the
machine's speed falls on all of them alike), each with an empty compilation cache of its own, and
reads XLA's compile seconds per program from ``JAX_LOG_COMPILES``. Printed: per program the median
compile seconds of each checkout, the total, the process's wall and CPU seconds, and each
checkout's ratio to the first.

    PYTHONPATH=. python benchmarks/run_compile.py --trees /path/to/old . --rounds 2            # the tests' tiny run
    PYTHONPATH=. python benchmarks/run_compile.py --trees /path/to/old . -- --num-envs 8 --total-steps 2048
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from tiny_runs import TINY  # noqa: E402  (the tests' tiny run: the default flags here)

COMPILE = re.compile(r"Finished XLA compilation of jit\((.*?)\) in ([\d.e-]+) sec")


def one_run(tree: Path, flags: list[str]) -> dict:
    """One cold ``train.run`` of ``tree``'s code: compile seconds per program (a name compiled twice
    is summed), wall and CPU seconds."""
    with tempfile.TemporaryDirectory(prefix="jaxpong-run-compile-") as tmp:
        env = dict(os.environ, PYTHONPATH=str(tree), JAX_COMPILATION_CACHE_DIR=str(Path(tmp) / "cache"),
                   JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0.5", JAX_LOG_COMPILES="1")
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "train.run", "--no-progress", *flags, "--out", str(Path(tmp) / "run")],
                              cwd=tree, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"train.run failed in {tree} ({proc.returncode}):\n{proc.stderr[-3000:]}")
    programs: dict[str, float] = {}
    for name, seconds in COMPILE.findall(proc.stderr):
        programs[name] = programs.get(name, 0.0) + float(seconds)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"programs": programs, "wall": wall, "cpu": cpu}


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--trees", type=Path, nargs="+", required=True, help="checkouts to compare (the first is the baseline)")
    p.add_argument("--rounds", type=int, default=2, help="runs per checkout, alternating (default: 2)")
    p.add_argument("flags", nargs="*", help="train.run flags after -- (default: the tests' tiny run to 768 steps)")
    args = p.parse_args()
    trees = [t.resolve() for t in args.trees]
    flags = args.flags or [*TINY, "--total-steps", "768"]
    runs = {t: [] for t in trees}
    for r in range(args.rounds):
        for t in trees:
            runs[t].append(one_run(t, flags))
            last = runs[t][-1]
            print(f"round {r + 1}, {t}: {sum(last['programs'].values()):.1f} s compiling, {last['wall']:.1f} s wall",
                  file=sys.stderr, flush=True)

    def median(t, pick):
        return statistics.median(pick(run) for run in runs[t])

    names = sorted({n for t in trees for run in runs[t] for n, s in run["programs"].items() if s >= 0.5},
                   key=lambda n: -median(trees[0], lambda run: run["programs"].get(n, 0.0)))
    head = [str(i) for i in range(len(trees))]
    print("checkouts: " + "; ".join(f"{i} = {t}" for i, t in zip(head, trees)))
    print(f"median of {args.rounds} cold runs each, seconds")
    print("| program | " + " | ".join(head) + " | " + " | ".join(f"{i} / 0" for i in head[1:]) + " |")
    print("|---|" + "---|" * (2 * len(trees) - 1))

    def row(label, pick):
        values = [median(t, pick) for t in trees]
        ratios = [f"{v / values[0]:.2f}" if values[0] else "-" for v in values[1:]]
        print(f"| {label} | " + " | ".join(f"{v:.1f}" for v in values) + " | " + " | ".join(ratios) + " |")

    for n in names:
        row(n, lambda run, n=n: run["programs"].get(n, 0.0))
    row("**XLA compile, all programs**", lambda run: sum(run["programs"].values()))
    row("**process wall**", lambda run: run["wall"])
    row("**process CPU**", lambda run: run["cpu"])


if __name__ == "__main__":
    main()
