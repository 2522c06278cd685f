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
import math
import sys
import time
from datetime import datetime
from pathlib import Path

import jax
import numpy as np

from train import checkpoint, distributed, metrics, plots
from train.checkpoint import CheckpointError, atomic_write
from train.config import Config, add_arguments, from_args

# None of them changes the trajectory (--devices only the order of floating-point sums): a run can
# be resumed on another number of devices, as checkpoints hold whole (unsharded) arrays.
RESUMABLE_FLAGS = ("total_steps", "gif_frames", "checkpoint_every", "devices")
EVAL_SEED_OFFSET = 10_007  # evaluation games draw their no-op starts from seed + this, apart from training


class RunError(Exception):
    pass


def parse_args(argv=None):
    parser = argparse.ArgumentParser(prog="python -m train.run", description=__doc__.split("\n\n")[0])
    add_arguments(parser)
    parser.add_argument("--out", type=Path, default=None, help="run directory (default: runs/<timestamp>)")
    parser.add_argument("--resume", type=Path, default=None, metavar="RUN_DIR", help="continue the run in RUN_DIR from its last checkpoint")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (one line per chunk instead)")
    distributed.add_arguments(parser)
    return parser.parse_args(argv)


@dataclasses.dataclass(frozen=True)
class Paths:
    """Where a run directory keeps each of its records, so that no two places spell a name."""

    root: Path
    config: Path
    metrics: Path
    evals: Path
    snapshots: Path
    plots: Path
    latest: Path
    best: Path
    params: Path

    @classmethod
    def of(cls, root: Path) -> "Paths":
        ckpt = root / "checkpoints"
        return cls(root=root, config=root / "config.json", metrics=root / "metrics.csv", evals=root / "eval.csv",
                   snapshots=root / "q_snapshots", plots=root / "plots", latest=ckpt / "latest.npz",
                   best=ckpt / "best.npz", params=ckpt / "params.npz")


def _new_run(args) -> tuple[Paths, Config]:
    config = from_args(args)
    if args.out is None and jax.process_count() > 1:
        raise RunError("a multi-process run needs --out (a directory every process can reach)")
    root = args.out or Path("runs") / datetime.now().strftime("%Y%m%d-%H%M%S")
    paths = Paths.of(root)
    if distributed.is_writer():
        if root.exists() and (not root.is_dir() or any(root.iterdir())):
            raise RunError(f"--out {root} already exists and is not empty; pick another directory or --resume it")
        root.mkdir(parents=True, exist_ok=True)
        atomic_write(paths.config, lambda f: f.write(config.to_json().encode()))
    return paths, config


def _resumed_run(args) -> tuple[Paths, Config]:
    paths = Paths.of(args.resume)
    if not paths.config.is_file():
        raise RunError(f"--resume {args.resume}: no config.json there; is it a run directory?")
    try:
        saved = Config.load(paths.config)
    except ValueError as e:
        raise RunError(f"--resume {args.resume}: {e}") from None
    changed = [f.name for f in dataclasses.fields(Config) if getattr(args, f.name, None) is not None
               and getattr(args, f.name) != getattr(saved, f.name) and f.name not in RESUMABLE_FLAGS]
    if changed:
        raise RunError(f"--resume keeps the run's config; cannot change --{changed[0].replace('_', '-')} "
                       f"(only {', '.join('--' + f.replace('_', '-') for f in RESUMABLE_FLAGS)})")
    config = from_args(args, base=saved)
    if config != saved and distributed.is_writer():
        atomic_write(paths.config, lambda f: f.write(config.to_json().encode()))
    return paths, config


def _save_checkpoint(paths: Paths, state, meta: dict):
    state = distributed.to_host(state)  # every process joins the gather; one writes
    if distributed.is_writer():
        checkpoint.save(paths.latest, state, meta)
        checkpoint.save(paths.params, {"params": state.params}, meta)


def _local_copy(replicated):
    """This process's first-device copy of replicated arrays (parameters), for its own jitted calls."""
    return jax.tree_util.tree_map(lambda x: x.addressable_data(0), replicated)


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
    distributed.initialize(args)  # before anything touches a JAX backend
    from train.loop import make_train  # imports jax-heavy modules after argument errors are out

    writer = distributed.is_writer()
    paths, config = _resumed_run(args) if args.resume else _new_run(args)
    trainer = make_train(config)
    key = jax.random.PRNGKey(config.seed)
    started = time.perf_counter()
    if args.resume:
        if not paths.latest.exists():
            raise RunError(f"--resume {paths.root}: no checkpoint yet ({paths.latest} missing); start the run again")
        template = jax.eval_shape(trainer.init, key)
        state, meta = checkpoint.load(paths.latest, template)
        state = distributed.to_devices(state, trainer.state_shardings(template))
        log = metrics.MetricsFile(paths.metrics, writable=writer)
        log.truncate(meta["episodes"])
        evals = metrics.MetricsFile(paths.evals, metrics.EVAL_COLUMNS, metrics.EVAL_INT_COLUMNS, writable=writer)
        evals.truncate(meta.get("evaluations", 0))
        if writer:
            metrics.drop_q_snapshots_from(paths.snapshots, meta["episodes"])
        best_score = meta["best_score"]
        earlier_seconds = meta.get("seconds", 0.0)
    else:
        state = trainer.init(key)
        log = metrics.MetricsFile(paths.metrics, writable=writer)
        log.truncate(0)
        evals = metrics.MetricsFile(paths.evals, metrics.EVAL_COLUMNS, metrics.EVAL_INT_COLUMNS, writable=writer)
        evals.truncate(0)
        probe_obs = distributed.to_host(state.probe_obs)
        if writer:
            metrics.save_probe_obs(paths.snapshots, probe_obs)
        best_score = -math.inf
        earlier_seconds = 0.0
    compile_note = f"initialised in {time.perf_counter() - started:.1f} s"
    started -= earlier_seconds  # minutes in eval.csv count the whole run, across resumes
    player = None
    if config.eval_every:
        from train.play import make_player

        player = make_player(trainer.env, trainer.env_params, trainer.network, config.eval_episodes)

    per_chunk = trainer.agent_steps_per_chunk
    done_steps = int(distributed.to_host(state.vector_steps)) * config.num_envs
    episodes = len(log.rows)
    target = trainer.num_chunks() * per_chunk
    last_checkpoint = done_steps
    last_eval = done_steps - done_steps % config.eval_every if config.eval_every else 0
    bar = None
    if not args.no_progress and writer:
        from tqdm import tqdm

        bar = tqdm(total=target, initial=done_steps, unit="step", unit_scale=True, dynamic_ncols=True, file=sys.stderr)
    devices = trainer.mesh.size
    where = f"{devices} {trainer.mesh.devices.flat[0].platform} device{'s' if devices > 1 else ''}" + (
        f" in {jax.process_count()} processes" if jax.process_count() > 1 else "")
    if writer:
        print(f"run directory: {paths.root}  ({'resumed at step ' + str(done_steps) if args.resume else 'new run'}; "
              f"{target:,} agent steps in chunks of {per_chunk:,} on {where}; {compile_note})", file=sys.stderr)

    first_chunk = True
    while done_steps < target:
        t0 = time.perf_counter()
        state, out = trainer.run_chunk(state)
        out = distributed.to_host(out)
        seconds = time.perf_counter() - t0
        if np.asarray(out["nan_loss"]).any():
            step = done_steps + (int(np.argmax(np.asarray(out["nan_loss"]))) + 1) * config.num_envs
            kept = f"the last good checkpoint is {paths.latest} (step {last_checkpoint})" if paths.latest.exists() else "no checkpoint was written yet"
            raise RunError(f"the loss became NaN near agent step {step}; stopped; {kept}")
        rows, q = metrics.episodes_from_outputs(out, episodes, done_steps)
        log.append(rows)
        if writer:
            metrics.save_q_snapshots(paths.snapshots, episodes, q)
        episodes += len(rows)
        done_steps += per_chunk
        rate = per_chunk / seconds
        postfix = {
            "steps/s": f"{rate:,.0f}" + (" (compiling)" if first_chunk else ""),
            "eps": f"{float(distributed.to_host(state.epsilon)):.3f}",
            "score10": f"{_recent(log.rows, 'score'):+.1f}",
            "return10": f"{_recent(log.rows, 'total_reward'):+.0f}",
            "episodes": episodes,
        }
        if bar is not None:
            bar.set_postfix(postfix, refresh=False)
            bar.update(per_chunk)
        elif writer:
            print(f"step {done_steps:,}/{target:,} " + " ".join(f"{k} {v}" for k, v in postfix.items()), file=sys.stderr)
        first_chunk = False
        if player is not None and (done_steps - last_eval >= config.eval_every or done_steps >= target):
            # Every process plays the same evaluation games on its own copy of the parameters
            # (no collective, so none waits on another), and only the writer records them.
            last_eval = done_steps
            params = _local_copy(state.params)
            scores, finished, _ = player(params, config.seed + EVAL_SEED_OFFSET)
            scores = scores[finished]
            row = {"agent_steps": done_steps, "minutes": (time.perf_counter() - started) / 60, "episodes": int(finished.sum()),
                   "mean_score": float(scores.mean()) if scores.size else math.nan,
                   "std_score": float(scores.std()) if scores.size else math.nan,
                   "min_score": float(scores.min()) if scores.size else math.nan,
                   "max_score": float(scores.max()) if scores.size else math.nan}
            evals.append([row])
            message = (f"eval at step {done_steps:,} ({row['minutes']:.1f} min): greedy mean score "
                       f"{row['mean_score']:+.2f} ± {row['std_score']:.2f} over {row['episodes']} episodes")
            if writer:
                (bar.write if bar is not None else lambda m: print(m, file=sys.stderr))(message)
            if scores.size and row["mean_score"] > best_score:
                best_score = row["mean_score"]
                if writer:
                    checkpoint.save(paths.best, {"params": params},
                                    {"agent_steps": done_steps, "episodes": episodes, "eval_mean_score": best_score})
        if done_steps - last_checkpoint >= config.checkpoint_every or done_steps >= target:
            meta = {"agent_steps": done_steps, "episodes": episodes, "best_score": best_score,
                    "evaluations": len(evals.rows), "seconds": time.perf_counter() - started}
            _save_checkpoint(paths, state, meta)
            last_checkpoint = done_steps
    if bar is not None:
        bar.close()
    if not writer:
        return 0

    figures = plots.draw_figures(log.rows, paths.plots)
    outputs = [("config", paths.config), ("metrics (one row per episode)", paths.metrics)]
    if evals.rows:
        figures.append(plots.draw_eval(evals.rows, paths.plots))
        outputs.append(("greedy evaluations", paths.evals))
    outputs += [("Q snapshots (every episode)", paths.snapshots), ("checkpoint (resume)", paths.latest),
                ("parameters", paths.params)]
    if paths.best.exists():
        outputs.append(("best parameters (greedy evaluation)", paths.best))
    outputs += [("figure", p) for p in figures]
    if config.gif_frames > 0:
        from train.play import record_game

        frames = record_game(trainer.env, trainer.env_params, trainer.network, _local_copy(state.params), config.seed, max(config.gif_frames // 4, 1))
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
