"""``python -m train.run``: train DQN on jaxpong, with the paper's records and figures.

    python -m train.run --num-envs 8                 # a run in runs/<timestamp>
    python -m train.run --resume runs/<timestamp>    # continue a killed run from its last checkpoint

The loop runs on the device in jitted chunks; between chunks the host writes ``metrics.csv`` and the
Q snapshots, updates the progress bar and, every ``--checkpoint-every`` agent steps, the checkpoint.
Steps are counted in whole chunks (``--chunk-steps`` x ``--num-envs`` agent steps), so a run ends on
the first chunk boundary at or past ``--total-steps``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from datetime import datetime
from pathlib import Path

import jax
import numpy as np

from train import checkpoint, metrics, plots
from train.checkpoint import CheckpointError, atomic_write
from train.config import Config, add_arguments, from_args

RESUMABLE_FLAGS = ("total_steps", "gif_frames", "checkpoint_every")  # none of them changes the trajectory


class RunError(Exception):
    pass


def parse_args(argv=None):
    parser = argparse.ArgumentParser(prog="python -m train.run", description=__doc__.split("\n\n")[0])
    add_arguments(parser)
    parser.add_argument("--out", type=Path, default=None, help="run directory (default: runs/<timestamp>)")
    parser.add_argument("--resume", type=Path, default=None, metavar="RUN_DIR", help="continue the run in RUN_DIR from its last checkpoint")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (one line per chunk instead)")
    return parser.parse_args(argv)


@dataclasses.dataclass
class Paths:
    root: Path

    @property
    def config(self):
        return self.root / "config.json"

    @property
    def metrics(self):
        return self.root / "metrics.csv"

    @property
    def snapshots(self):
        return self.root / "q_snapshots"

    @property
    def checkpoints(self):
        return self.root / "checkpoints"

    @property
    def latest(self):
        return self.checkpoints / "latest.npz"

    @property
    def best(self):
        return self.checkpoints / "best.npz"

    @property
    def params(self):
        return self.checkpoints / "params.npz"

    @property
    def plots(self):
        return self.root / "plots"


def _new_run(args) -> tuple[Paths, Config]:
    config = from_args(args)
    root = args.out or Path("runs") / datetime.now().strftime("%Y%m%d-%H%M%S")
    if root.exists() and (not root.is_dir() or any(root.iterdir())):
        raise RunError(f"--out {root} already exists and is not empty; pick another directory or --resume it")
    paths = Paths(root)
    root.mkdir(parents=True, exist_ok=True)
    atomic_write(paths.config, lambda f: f.write(config.to_json().encode()))
    return paths, config


def _resumed_run(args) -> tuple[Paths, Config]:
    paths = Paths(args.resume)
    if not paths.config.is_file():
        raise RunError(f"--resume {args.resume}: no config.json there; is it a run directory?")
    try:
        saved = Config.from_dict(json.loads(paths.config.read_text()))
    except (ValueError, TypeError) as e:
        raise RunError(f"--resume {args.resume}: config.json is unreadable ({e})") from None
    changed = [f.name for f in dataclasses.fields(Config) if getattr(args, f.name, None) is not None
               and getattr(args, f.name) != getattr(saved, f.name) and f.name not in RESUMABLE_FLAGS]
    if changed:
        raise RunError(f"--resume keeps the run's config; cannot change --{changed[0].replace('_', '-')} "
                       f"(only {', '.join('--' + f.replace('_', '-') for f in RESUMABLE_FLAGS)})")
    config = from_args(args, base=saved)
    if config != saved:
        atomic_write(paths.config, lambda f: f.write(config.to_json().encode()))
    return paths, config


def _save_checkpoint(paths: Paths, state, meta: dict):
    checkpoint.save(paths.latest, state, meta)
    checkpoint.save(paths.params, {"params": state.params}, meta)


def _recent(rows, key, n=10):
    vals = [r[key] for r in rows[-n:]]
    return float(np.mean(vals)) if vals else float("nan")


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        return run(args)
    except (RunError, CheckpointError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\ninterrupted: resume with --resume from the last checkpoint", file=sys.stderr)
        return 130


def run(args) -> int:
    from train.loop import make_train  # imports jax-heavy modules after argument errors are out

    paths, config = _resumed_run(args) if args.resume else _new_run(args)
    trainer = make_train(config)
    key = jax.random.PRNGKey(config.seed)
    started = time.perf_counter()
    if args.resume:
        if not paths.latest.exists():
            raise RunError(f"--resume {paths.root}: no checkpoint yet ({paths.latest} missing); start the run again")
        template = jax.eval_shape(trainer.init, key)
        state, meta = checkpoint.load(paths.latest, template)
        state = jax.device_put(state)
        log = metrics.MetricsFile(paths.metrics)
        log.truncate(meta["episodes"])
        metrics.drop_q_snapshots_from(paths.snapshots, meta["episodes"])
        best_score = meta["best_score"]
    else:
        state = trainer.init(key)
        log = metrics.MetricsFile(paths.metrics)
        log.truncate(0)
        metrics.save_probe_obs(paths.snapshots, state.probe_obs)
        best_score = -math.inf
    compile_note = f"initialised in {time.perf_counter() - started:.1f} s"

    per_chunk = trainer.agent_steps_per_chunk
    done_steps = int(state.vector_steps) * config.num_envs
    episodes = len(log.rows)
    target = trainer.num_chunks() * per_chunk
    last_checkpoint = done_steps
    bar = None
    if not args.no_progress:
        from tqdm import tqdm

        bar = tqdm(total=target, initial=done_steps, unit="step", unit_scale=True, dynamic_ncols=True, file=sys.stderr)
    print(f"run directory: {paths.root}  ({'resumed at step ' + str(done_steps) if args.resume else 'new run'}; "
          f"{target:,} agent steps in chunks of {per_chunk:,}; {compile_note})", file=sys.stderr)

    first_chunk = True
    while done_steps < target:
        t0 = time.perf_counter()
        state, out = trainer.run_chunk(state)
        out = jax.device_get(out)
        seconds = time.perf_counter() - t0
        if np.asarray(out["nan_loss"]).any():
            step = done_steps + (int(np.argmax(np.asarray(out["nan_loss"]))) + 1) * config.num_envs
            kept = f"the last good checkpoint is {paths.latest} (step {last_checkpoint})" if paths.latest.exists() else "no checkpoint was written yet"
            raise RunError(f"the loss became NaN near agent step {step}; stopped; {kept}")
        rows, q = metrics.episodes_from_outputs(out, episodes, done_steps)
        log.append(rows)
        metrics.save_q_snapshots(paths.snapshots, episodes, q)
        episodes += len(rows)
        done_steps += per_chunk
        rate = per_chunk / seconds
        postfix = {
            "steps/s": f"{rate:,.0f}" + (" (compiling)" if first_chunk else ""),
            "eps": f"{float(state.epsilon):.3f}",
            "score10": f"{_recent(log.rows, 'score'):+.1f}",
            "return10": f"{_recent(log.rows, 'total_reward'):+.0f}",
            "episodes": episodes,
        }
        if bar is not None:
            bar.set_postfix(postfix, refresh=False)
            bar.update(per_chunk)
        else:
            print(f"step {done_steps:,}/{target:,} " + " ".join(f"{k} {v}" for k, v in postfix.items()), file=sys.stderr)
        first_chunk = False
        recent = _recent(log.rows, "score")
        if len(log.rows) and recent > best_score:
            best_score = recent
            checkpoint.save(paths.best, {"params": state.params}, {"agent_steps": done_steps, "episodes": episodes, "score10": recent})
        if done_steps - last_checkpoint >= config.checkpoint_every or done_steps >= target:
            meta = {"agent_steps": done_steps, "episodes": episodes, "best_score": best_score}
            _save_checkpoint(paths, state, meta)
            last_checkpoint = done_steps
    if bar is not None:
        bar.close()

    figures = plots.draw_figures(log.rows, paths.plots)
    outputs = [("config", paths.config), ("metrics (one row per episode)", paths.metrics),
               ("Q snapshots (every episode)", paths.snapshots), ("checkpoint (resume)", paths.latest),
               ("parameters", paths.params)]
    if paths.best.exists():
        outputs.append(("best parameters (10-episode mean score)", paths.best))
    outputs += [("figure", p) for p in figures]
    if config.gif_frames > 0:
        from train.play import record_game

        frames = record_game(trainer.env, trainer.env_params, trainer.network, state.params, config.seed, max(config.gif_frames // 4, 1))
        outputs.append(("greedy play GIF", plots.write_gif(frames, paths.plots / "greedy_play.gif")))
    total = time.perf_counter() - started
    print(f"\ndone: {done_steps:,} agent steps, {episodes} episodes in {total / 60:.1f} min; "
          f"last 10 episodes: raw score {_recent(log.rows, 'score'):+.1f}, shaped return {_recent(log.rows, 'total_reward'):+.0f}")
    print("outputs:")
    for label, path in outputs:
        print(f"  {label:<42} {path}")
    print(f"evaluate: python -m train.evaluate {paths.root} --backend ale --episodes 10")
    return 0


if __name__ == "__main__":
    sys.exit(main())
