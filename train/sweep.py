"""``python -m train.sweep``: several training configs x seeds, one table of time to a target score.

    python -m train.sweep --out sweeps/defaults --seeds 0 1 2
    python -m train.sweep --out sweeps/lr --seeds 0 1 --config "lr1e-4=" --config "lr2e-4=--learning-rate 2e-4"
    python -m train.sweep --out sweeps/lr --report-only        # the table of what has run so far
    python -m train.sweep --out sweeps/gpu --seeds 0 1 2 3 --vmap   # each config's seeds in one program

Every (config, seed) is an ordinary ``train.run`` directory, ``OUT/<label>/seed<k>``, so each can be
evaluated, plotted and resumed on its own; a run killed mid-way is resumed from its checkpoint the
next time the sweep is started, and a finished one is not run again. Flags after ``--`` go to every
run. By default the runs go one after another, and each run's minutes are its own. With ``--vmap``
each config's seeds run as one population (``train.run --seeds``: the agents vmapped in one jitted
program, ``OUT/<label>`` the population's directory): the way to run seeds on an accelerator, where
one agent leaves most of it idle. Its minutes are then the population's wall clock, shared by all
its seeds; on a 2-core CPU one agent already keeps both cores busy (see benchmarks/README.md,
"Populations").

The table (``OUT/sweep.csv``, and ``OUT/sweep.md`` as Markdown) has, per run, the minutes and agent
steps at the first greedy evaluation (``eval.csv``) whose mean reached ``--target``, the last and best
evaluation scores, and, per config, the median minutes to the target over its seeds. Per config,
``OUT/<label>/curves.png`` draws its seeds' greedy evaluations (mean and range over seeds, against
agent steps and against minutes).
"""

from __future__ import annotations

import argparse
import csv
import math
import shlex
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

from train.checkpoint import atomic_write
from train.rundir import make_out_dir

RESERVED = ("--out", "--resume", "--seed", "--seeds")
TABLE_COLUMNS = ("config", "seed", "minutes_to_target", "agent_steps_to_target", "final_score", "best_score",
                 "agent_steps", "minutes", "status")


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m train.sweep", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True, help="sweep directory (one run directory per config and seed)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--config", action="append", default=None, metavar="LABEL=FLAGS",
                   help="a config: a label, '=', and train.run flags (repeatable; default: one config 'default=')")
    p.add_argument("--target", type=float, default=18.0, help="greedy mean score that counts as solved (default 18)")
    p.add_argument("--report-only", action="store_true", help="write the table of the runs there are; run nothing")
    p.add_argument("--vmap", action="store_true",
                   help="run each config's seeds as one population in one jitted program (train.run --seeds)")
    p.add_argument("common", nargs=argparse.REMAINDER, help="after '--': flags for every run")
    args = p.parse_args(argv)
    args.common = args.common[1:] if args.common[:1] == ["--"] else args.common
    args.configs = [parse_config(text) for text in (args.config or ["default="])]
    for reserved in RESERVED:
        if reserved in args.common:
            p.error(f"{reserved} is set by the sweep; it cannot be one of the flags after '--'")
    labels = [label for label, _ in args.configs]
    if len(set(labels)) != len(labels):
        p.error(f"--config labels must differ, got {labels}")
    return args


def parse_config(text: str) -> tuple[str, list[str]]:
    label, sep, flags = text.partition("=")
    if not sep or not label or not label.replace("-", "").replace("_", "").replace(".", "").isalnum():
        raise SystemExit(f"error: invalid --config {text!r}: expected LABEL=FLAGS with a label of letters, digits, "
                         f"'-', '_' or '.' (e.g. 'lr2e-4=--learning-rate 2e-4')")
    flags = shlex.split(flags)
    for reserved in RESERVED:
        if reserved in flags:
            raise SystemExit(f"error: invalid --config {text!r}: {reserved} is set by the sweep")
    return label, flags


def run_status(run_dir: Path) -> str:
    """'new' (no checkpoint, or no directory), 'partial' (a checkpoint short of the run's total
    steps) or 'done'. A published run keeps no resumable checkpoint (``results/`` drops the replay
    buffer's ``latest.npz``); its final evaluation, made after the last step, says it is done."""
    from train import checkpoint
    from train.config import Config

    latest = run_dir / "checkpoints" / "latest.npz"
    if not latest.is_file():
        evals = read_evals(run_dir)
        if evals and evals[-1]["agent_steps"] >= Config.load(run_dir / "config.json").total_steps:
            return "done"
        return "new"
    total = Config.load(run_dir / "config.json").total_steps
    return "done" if checkpoint.load_meta(latest)["agent_steps"] >= total else "partial"


def read_evals(run_dir: Path, evals_file: str = "eval.csv") -> list[dict]:
    path = run_dir / evals_file
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def summarize(label: str, seed: int, run_dir: Path, target: float, evals_file: str = "eval.csv") -> dict:
    evals = read_evals(run_dir, evals_file)
    hit = next((e for e in evals if e["mean_score"] >= target), None)
    scores = [e["mean_score"] for e in evals if not math.isnan(e["mean_score"])]
    return {
        "config": label, "seed": seed,
        "minutes_to_target": hit["minutes"] if hit else math.nan,
        "agent_steps_to_target": int(hit["agent_steps"]) if hit else None,
        "final_score": scores[-1] if scores else math.nan,
        "best_score": max(scores) if scores else math.nan,
        "agent_steps": int(evals[-1]["agent_steps"]) if evals else 0,
        "minutes": evals[-1]["minutes"] if evals else math.nan,
        "status": run_status(run_dir),
    }


def _cell(value) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, float):
        return f"{value:.1f}"
    return f"{value:,}" if isinstance(value, int) and not isinstance(value, bool) else str(value)


def write_table(out: Path, rows: list[dict], target: float) -> str:
    """``sweep.csv`` and ``sweep.md``; returns the Markdown."""
    def write_csv(f):
        text = [",".join(TABLE_COLUMNS)]
        for r in rows:
            text.append(",".join("" if r[c] is None else str(r[c]) for c in TABLE_COLUMNS))
        f.write(("\n".join(text) + "\n").encode())

    atomic_write(out / "sweep.csv", write_csv)
    text = markdown_table(rows, target)
    atomic_write(out / "sweep.md", lambda f: f.write(text.encode()))
    return text


def markdown_table(rows: list[dict], target: float) -> str:
    """The per-run table, then per config the seeds that reached the target and their median minutes."""
    lines = [f"| config | seed | minutes to +{target:g} | agent steps to +{target:g} | final score | best score | "
             f"agent steps | minutes | status |", "|---|---|---|---|---|---|---|---|---|"]
    lines += ["| " + " | ".join(_cell(r[c]) for c in TABLE_COLUMNS) + " |" for r in rows]
    lines += ["", f"| config | seeds | reached +{target:g} | median minutes to +{target:g} |", "|---|---|---|---|"]
    for label in dict.fromkeys(r["config"] for r in rows):
        mine = [r for r in rows if r["config"] == label]
        hits = [r["minutes_to_target"] for r in mine if not math.isnan(r["minutes_to_target"])]
        # Unreached seeds count as slower than any reached one: the median is only given when it is a reached one.
        ordered = sorted(hits) + [math.inf] * (len(mine) - len(hits))
        median = statistics.median_low(ordered) if ordered else math.nan
        lines.append(f"| {label} | {len(mine)} | {len(hits)} of {len(mine)} | "
                     f"{_cell(median) if math.isfinite(median) else '- (not reached by half)'} |")
    return "\n".join(lines) + "\n"


def draw_curves(label: str, seeds, config_dir: Path, target: float):
    """``OUT/<label>/curves.png``: the config's greedy evaluations over its seeds (None if none has one)."""
    from train.plots import draw_seeds

    evals = {seed: read_evals(config_dir / f"seed{seed}") for seed in seeds}
    if not any(evals.values()):
        return None
    return draw_seeds(evals, config_dir / "curves.png", f"{label}: greedy evaluations over seeds", target)


def _run(cmd: list[str], name: str) -> bool:
    print(f"[sweep] {name}: python -m train.run {shlex.join(cmd)}", file=sys.stderr)
    proc = subprocess.run([sys.executable, "-m", "train.run", *cmd])
    if proc.returncode != 0:
        print(f"[sweep] {name} failed (exit {proc.returncode}); the table has what ran", file=sys.stderr)
    return proc.returncode == 0


def _fresh(run_dir: Path) -> None:
    """Started but killed before its first checkpoint: nothing to resume, start it again."""
    if run_dir.exists() and any(run_dir.iterdir()):
        shutil.rmtree(run_dir)


def run_sequentially(label, flags, seeds, config_dir: Path, common) -> bool:
    for seed in seeds:
        run_dir = config_dir / f"seed{seed}"
        status = run_status(run_dir)
        if status == "done":
            print(f"[sweep] {label}/{run_dir.name}: done, not run again", file=sys.stderr)
            continue
        if status == "partial":
            cmd = ["--resume", str(run_dir)]
        else:
            _fresh(run_dir)
            cmd = [*flags, *common, "--out", str(run_dir), "--seed", str(seed)]
        if not _run(cmd, f"{label}/{run_dir.name}"):
            return False
    return True


def run_population(label, flags, seeds, config_dir: Path, common) -> bool:
    from train.run import POPULATION_FILE

    statuses = {run_status(config_dir / f"seed{s}") for s in seeds}
    if statuses == {"done"}:
        print(f"[sweep] {label}: done, not run again", file=sys.stderr)
        return True
    if (config_dir / POPULATION_FILE).is_file() and "new" not in statuses:
        cmd = ["--resume", str(config_dir)]
    else:
        _fresh(config_dir)
        cmd = [*flags, *common, "--out", str(config_dir), "--seeds", *map(str, seeds)]
    return _run(cmd, label)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        make_out_dir(args.out)
    except ValueError as e:
        raise SystemExit(f"error: {e}") from None
    launch = run_population if args.vmap else run_sequentially
    failed = False
    try:
        for label, flags in args.configs:
            if args.report_only:
                break
            if not launch(label, flags, args.seeds, args.out / label, args.common):
                failed = True
                break
        rows = [summarize(label, seed, args.out / label / f"seed{seed}", args.target)
                for label, _ in args.configs for seed in args.seeds]
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(write_table(args.out, rows, args.target))
    print(f"table: {args.out / 'sweep.md'} and {args.out / 'sweep.csv'}")
    for label, _ in args.configs:
        curves = draw_curves(label, args.seeds, args.out / label, args.target)
        if curves is not None:
            print(f"curves: {curves}")
    if failed:
        print("[sweep] stopped at the failed run above; the same command goes on from there once it is fixed",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
