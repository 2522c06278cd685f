"""``python -m train.seeds``: the table and learning-curve figure of finished runs that differ only by seed.

    python -m train.seeds results/pong-dqn-seed0 results/pong-dqn-seed1 results/pong-dqn-seed2 \\
        --figure results/pong-dqn-seeds.png --title "The defaults: greedy evaluations over seeds"

``train.sweep`` reports the runs it launched itself (``OUT/<label>/seed<k>``); published results live
elsewhere under names of their own, so this reads any run directories, takes each one's seed from its
``config.json``, prints the sweep's Markdown table over them (minutes and agent steps to the first
greedy evaluation at ``--target``, last and best scores, the median over the seeds) and draws
``train.plots.draw_seeds``: each seed, their mean and range, against agent steps and against minutes.
``--parameters ema`` reads the same games played by the moving average of the parameters
(``eval_ema.csv``, runs made with ``--ema-decay``) instead of the online parameters' ``eval.csv``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from train.config import Config
from train.plots import draw_seeds
from train.sweep import markdown_table, read_evals, summarize

EVALS_FILE = {"online": "eval.csv", "ema": "eval_ema.csv"}
# What runs of one config may differ in besides the seed: how long they ran and what they recorded
# (checkpoints, GIF, evaluations, probe states, the parameters' moving average), none of which the
# learner reads.
NOT_LEARNING = ("seed", "total_steps", "gif_frames", "checkpoint_every", "devices", "eval_every", "eval_episodes",
                "probe_states", "ema_decay")


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m train.seeds", description=__doc__.split("\n\n")[0])
    p.add_argument("runs", type=Path, nargs="+", help="run directories (each with config.json and eval.csv)")
    p.add_argument("--figure", type=Path, help="where to draw the curves over the seeds (a .png); none if left out")
    p.add_argument("--title", default=None, help="the figure's title (default: greedy evaluations over seeds ...)")
    p.add_argument("--label", default="runs", help="the runs' name in the table's config column (default 'runs')")
    p.add_argument("--target", type=float, default=18.0, help="greedy mean score that counts as solved (default 18)")
    p.add_argument("--parameters", choices=sorted(EVALS_FILE), default="online",
                   help="whose greedy evaluations: the online parameters' (eval.csv, default) or their moving "
                        "average's (eval_ema.csv, runs made with --ema-decay)")
    args = p.parse_args(argv)
    if args.figure is not None and args.figure.suffix.lower() != ".png":
        p.error(f"--figure {args.figure} must name a .png file")
    return args


def seeds_of(runs: list[Path], evals_file: str = "eval.csv") -> dict[int, Path]:
    """Each run directory by the seed its config names; ValueError for a directory that is not a
    run, one without the evaluations asked for, or two runs of one seed (their curves would be drawn
    as one)."""
    by_seed: dict[int, Path] = {}
    first = None
    for run in runs:
        config = run / "config.json"
        if not config.is_file():
            raise ValueError(f"{run} is not a run directory: it has no config.json")
        cfg = Config.load(config)
        first = first or (run, cfg)
        differ = [f"{f.name} {getattr(first[1], f.name)!r} against {getattr(cfg, f.name)!r}"
                  for f in dataclasses.fields(Config) if f.name not in NOT_LEARNING
                  and getattr(first[1], f.name) != getattr(cfg, f.name)]
        if differ:
            raise ValueError(f"{first[0]} and {run} differ in more than the seed ({', '.join(differ)}): "
                             f"give runs of one config (train.sweep tables several configs)")
        if not (run / evals_file).is_file():
            if evals_file == EVALS_FILE["ema"] and not cfg.ema_decay:
                raise ValueError(f"{run} has no {evals_file}: it was run without --ema-decay")
            raise ValueError(f"{run} has no {evals_file}: the run has made no greedy evaluation yet")
        seed = cfg.seed
        if seed in by_seed:
            raise ValueError(f"{by_seed[seed]} and {run} are both seed {seed}: give one run per seed")
        by_seed[seed] = run
    return by_seed


def _check_figure_path(path: Path) -> None:
    """Refuses a ``--figure`` that cannot be written before the table is printed, not after."""
    if path.is_dir():
        raise ValueError(f"--figure {path} is a directory; name a .png file")
    if path.parent.exists() and not path.parent.is_dir():
        raise ValueError(f"--figure {path}: {path.parent} is a file, not a directory")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"--figure {path}: cannot create its directory {path.parent} ({e.strerror})") from None


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        evals_file = EVALS_FILE[args.parameters]
        by_seed = seeds_of(args.runs, evals_file)
        rows = [summarize(args.label, seed, run, args.target, evals_file) for seed, run in by_seed.items()]
        if args.figure is not None:
            _check_figure_path(args.figure)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(markdown_table(rows, args.target))
    if args.figure is not None:
        whose = " of the moving average" if args.parameters == "ema" else ""
        title = args.title or f"greedy evaluations{whose} over seeds {', '.join(map(str, by_seed))}"
        path = draw_seeds({seed: read_evals(run, evals_file) for seed, run in by_seed.items()}, args.figure, title,
                          args.target)
        print(f"figure: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
