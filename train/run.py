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
import os
import sys
import time
from datetime import datetime
from pathlib import Path

import jax
import numpy as np

from train import checkpoint, distributed, metrics
from train.checkpoint import CheckpointError, atomic_write
from train.config import Config, add_arguments, from_args
from train.rundir import Paths, make_out_dir

# None of them changes the trajectory (--devices only the order of floating-point sums): a run can
# be resumed on another number of devices, as checkpoints hold whole (unsharded) arrays.
RESUMABLE_FLAGS = ("total_steps", "gif_frames", "checkpoint_every", "devices")
EVAL_SEED_OFFSET = 10_007  # evaluation games draw their no-op starts from seed + this, apart from training


class RunError(Exception):
    pass


def parse_args(argv=None):
    parser = argparse.ArgumentParser(prog="python -m train.run", description=__doc__.split("\n\n")[0])
    add_arguments(parser)
    parser.add_argument("--seeds", type=int, nargs="+", default=None, metavar="SEED",
                        help="a population: one agent per seed, all in one jitted program (vmapped), each "
                             "writing an ordinary run directory OUT/seed<k>; on one device")
    parser.add_argument("--out", type=Path, default=None, help="run directory, or a population's (default: runs/<timestamp>)")
    parser.add_argument("--resume", type=Path, default=None, metavar="RUN_DIR", help="continue the run in RUN_DIR from its last checkpoint")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (one line per chunk instead)")
    distributed.add_arguments(parser)
    return parser.parse_args(argv)


POPULATION_FILE = "population.json"  # in a population's directory: {"seeds": [...]}, one run directory per seed


def agent_dir(root: Path, seed: int) -> Path:
    return root / f"seed{seed}"


def _check_seeds(seeds) -> list[int]:
    seeds = list(seeds)
    if len(set(seeds)) != len(seeds):
        raise RunError(f"invalid --seeds {' '.join(map(str, seeds))}: seeds must differ")
    if jax.process_count() > 1:
        raise RunError("--seeds (a population in one program) runs in one process, on one device")
    return seeds


def _new_run(args) -> tuple[Path, list[Paths], list[Config], bool]:
    population = args.seeds is not None
    if population and args.seed is not None:
        raise RunError("give --seed (one run) or --seeds (a population), not both")
    config = from_args(args)
    if args.out is None and jax.process_count() > 1:
        raise RunError("a multi-process run needs --out (a directory every process can reach)")
    root = args.out or Path("runs") / datetime.now().strftime("%Y%m%d-%H%M%S")
    if population:
        seeds = _check_seeds(args.seeds)
        configs = [dataclasses.replace(config, seed=s) for s in seeds]
        runs = [Paths.of(agent_dir(root, s)) for s in seeds]
    else:
        configs, runs = [config], [Paths.of(root)]
    if distributed.is_writer():
        if root.is_dir() and any(root.iterdir()):
            raise RunError(f"--out {root} already exists and is not empty; pick another directory or --resume it")
        make_out_dir(root)
        if population:
            atomic_write(root / POPULATION_FILE, lambda f: f.write(json.dumps({"seeds": seeds}).encode()))
        for paths, cfg in zip(runs, configs):
            atomic_write(paths.config, lambda f, cfg=cfg: f.write(cfg.to_json().encode()))
    return root, runs, configs, population


def _resumed_config(args, paths: Paths) -> Config:
    if not paths.config.is_file():
        raise RunError(f"--resume {args.resume}: no config.json in {paths.root}; is it a run directory?")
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
    return config


def _resumed_run(args) -> tuple[Path, list[Paths], list[Config], bool]:
    root = args.resume
    if args.seeds is not None:
        raise RunError("--resume keeps the run's seeds; --seeds cannot be given with it")
    marker = root / POPULATION_FILE
    if not marker.is_file():
        return root, [Paths.of(root)], [_resumed_config(args, Paths.of(root))], False
    try:
        seeds = _check_seeds(json.loads(marker.read_text())["seeds"])
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise RunError(f"--resume {root}: {marker} is not a population file ({type(e).__name__}: {e})") from None
    runs = [Paths.of(agent_dir(root, s)) for s in seeds]
    configs = [_resumed_config(args, paths) for paths in runs]
    for paths, cfg, seed in zip(runs, configs, seeds):
        if cfg.seed != seed or dataclasses.replace(cfg, seed=configs[0].seed) != configs[0]:
            raise RunError(f"--resume {root}: {paths.config} is not seed {seed} of the population's one config")
    return root, runs, configs, True


def _commit_checkpoints(runs: list[Paths], states: list, metas: list[dict]):
    """Every agent's ``latest.npz`` moves to the new step, or (killed part-way) none does.

    Each agent's checkpoint is first written beside its ``latest.npz`` as ``latest.next.npz``; only
    when all are written are they renamed over ``latest.npz``. ``_settle_checkpoints`` finishes or
    discards an interrupted commit on resume.
    """
    for paths, state, meta in zip(runs, states, metas):
        checkpoint.save(_next(paths), state, meta)
    for paths in runs:
        os.replace(_next(paths), paths.latest)
    for paths, state, meta in zip(runs, states, metas):
        checkpoint.save(paths.params, {"params": state.params}, meta)
        if state.ema_params is not None:
            checkpoint.save(paths.ema, {"params": state.ema_params}, meta)


def _next(paths: Paths) -> Path:
    return paths.latest.with_name("latest.next.npz")


def _settle_checkpoints(runs: list[Paths]) -> None:
    """After a kill during ``_commit_checkpoints``: if every agent's new checkpoint was written
    (some may already be renamed), finish the renames; otherwise drop the partial new ones."""
    def step_of(path):
        try:
            return checkpoint.load_meta(path)["agent_steps"]
        except CheckpointError:
            return None

    pending = [p for p in runs if _next(p).exists()]
    if not pending:
        return
    newest = max(step_of(_next(p)) or -1 for p in pending)
    complete = all(step_of(_next(p)) == newest if _next(p).exists() else
                   (p.latest.exists() and step_of(p.latest) == newest) for p in runs)
    for paths in pending:
        if complete and step_of(_next(paths)) == newest:
            os.replace(_next(paths), paths.latest)
        else:
            _next(paths).unlink()


def _local_copy(replicated):
    """This process's first-device copy of replicated arrays (parameters), for its own jitted calls."""
    return jax.tree_util.tree_map(lambda x: x.addressable_data(0), replicated)


def _recent(rows, key, n=10):
    vals = [r[key] for r in rows[-n:]]
    return float(np.mean(vals)) if vals else float("nan")


def evaluation_due(done_steps: int, last_eval: int, eval_every: int, target: int) -> bool:
    """Whether the chunk that ends at ``done_steps`` is followed by a greedy evaluation: the first
    chunk end at least ``eval_every`` agent steps after the last evaluation, and the run's end."""
    return done_steps - last_eval >= eval_every or done_steps >= target


def _evaluation_row(done_steps: int, minutes: float, scores, finished) -> dict:
    """An ``eval.csv`` row: the finished games' scores (games still running have none)."""
    scores = scores[finished]
    return {"agent_steps": done_steps, "minutes": minutes, "episodes": int(finished.sum()),
            "mean_score": float(scores.mean()) if scores.size else math.nan,
            "std_score": float(scores.std()) if scores.size else math.nan,
            "min_score": float(scores.min()) if scores.size else math.nan,
            "max_score": float(scores.max()) if scores.size else math.nan}


class RunRecord:
    """One run directory's records as the run goes: episode metrics, Q snapshots, greedy
    evaluations and the best parameters. A population keeps one per agent."""

    def __init__(self, paths: Paths, config: Config, writer: bool, meta: dict | None):
        self.paths, self.config, self.writer = paths, config, writer
        self.log = metrics.MetricsFile(paths.metrics, writable=writer)
        self.evals = metrics.MetricsFile(paths.evals, metrics.EVAL_COLUMNS, metrics.EVAL_INT_COLUMNS, writable=writer)
        self.log.truncate(meta["episodes"] if meta else 0)
        self.evals.truncate(meta.get("evaluations", 0) if meta else 0)
        self.ema_evals = None
        if config.ema_decay:
            self.ema_evals = metrics.MetricsFile(paths.ema_evals, metrics.EVAL_COLUMNS, metrics.EVAL_INT_COLUMNS,
                                                 writable=writer)
            self.ema_evals.truncate(meta.get("evaluations", 0) if meta else 0)
        if meta and writer:
            metrics.drop_q_snapshots_from(paths.snapshots, meta["episodes"])
        self.best_score = meta["best_score"] if meta else -math.inf
        self.polish_from = meta.get("polish_from") if meta else None  # the agent step of the evaluation that began it
        self.episodes = len(self.log.rows)

    def add_chunk(self, out, done_steps: int):
        rows, q = metrics.episodes_from_outputs(out, self.episodes, done_steps)
        self.log.append(rows)
        if self.writer:
            metrics.save_q_snapshots(self.paths.snapshots, self.episodes, q)
        self.episodes += len(rows)

    def last_evaluation(self) -> int:
        """The agent step of the last greedy evaluation kept (0 before the first). A resumed run
        counts its next evaluation from there, as the uninterrupted run does: chunk ends rarely fall
        on multiples of ``--eval-every``, so rounding the resumed step down would move every later
        evaluation."""
        return int(self.evals.rows[-1]["agent_steps"]) if self.evals.rows else 0

    def add_evaluation(self, done_steps: int, minutes: float, params, scores, finished, say) -> dict:
        """Records a greedy evaluation (and the best parameters, if it is the best); its eval.csv row."""
        row = _evaluation_row(done_steps, minutes, scores, finished)
        self.evals.append([row])
        say(f"greedy mean score {row['mean_score']:+.2f} ± {row['std_score']:.2f} over {row['episodes']} episodes")
        if row["episodes"] and row["mean_score"] > self.best_score:
            self.best_score = row["mean_score"]
            if self.writer:
                checkpoint.save(self.paths.best, {"params": params},
                                {"agent_steps": done_steps, "episodes": self.episodes, "eval_mean_score": self.best_score})
        return row

    def polish_due(self, row: dict) -> bool:
        """Whether this evaluation begins the polish phase: the first whose mean reaches ``--polish-score``."""
        return (self.config.polish and self.polish_from is None and row["episodes"] > 0
                and row["mean_score"] >= self.config.polish_score)

    def add_ema_evaluation(self, done_steps: int, minutes: float, scores, finished, say):
        """The same games played by the moving average of the parameters (``eval_ema.csv``)."""
        row = _evaluation_row(done_steps, minutes, scores, finished)
        self.ema_evals.append([row])
        say(f"EMA greedy mean score {row['mean_score']:+.2f} ± {row['std_score']:.2f} over {row['episodes']} episodes")

    def meta(self, done_steps: int, seconds: float) -> dict:
        return {"agent_steps": done_steps, "episodes": self.episodes, "best_score": self.best_score,
                "evaluations": len(self.evals.rows), "seconds": seconds, "polish_from": self.polish_from}

    def finish(self, trainer, params) -> list[tuple[str, Path]]:
        """Figures and the greedy-play GIF of the run's policy (``Paths.policy``, the file
        ``train.evaluate`` plays too); the run's outputs as (label, path)."""
        from train import plots  # matplotlib: 1.3 s of a start on a 2-core CPU, needed only here at the end

        paths, config = self.paths, self.config
        figures = plots.draw_figures(self.log.rows, paths.plots)
        outputs = [("config", paths.config), ("metrics (one row per episode)", paths.metrics)]
        if self.evals.rows:
            figures.append(plots.draw_eval(self.evals.rows, paths.plots))
            outputs.append(("greedy evaluations", paths.evals))
        if self.ema_evals is not None and self.ema_evals.rows:
            outputs.append(("greedy evaluations of the EMA parameters", paths.ema_evals))
        outputs += [("Q snapshots (every episode)", paths.snapshots), ("checkpoint (resume)", paths.latest),
                    ("last parameters", paths.params)]
        policy = paths.policy
        if policy != paths.params:
            tree, best = checkpoint.load(policy, {"params": params})
            outputs.append((f"policy: best evaluation (greedy {best['eval_mean_score']:+.1f} at {best['agent_steps']:,})",
                            policy))
            params = tree["params"]
        if paths.ema.exists():
            outputs.append(("EMA of the parameters (--ema-decay)", paths.ema))
        outputs += [("figure", p) for p in figures]
        if config.gif_frames > 0:
            from train.play import record_game

            frames = record_game(trainer.env, trainer.env_params, trainer.network, params, config.seed,
                                 max(config.gif_frames // 4, 1))
            outputs.append(("greedy play GIF (the policy)", plots.write_gif(frames, paths.plots / "greedy_play.gif")))
        return outputs


def evaluate_command(paths: Paths, config: Config) -> str:
    """The command that plays a finished run's policy on real ALE, in the sticky actions it trained
    with (0.25 is ``ALE/Pong-v5``'s own): a sticky-trained agent is judged under them."""
    sticky = config.repeat_action_probability
    return (f"python -m train.evaluate {paths.root} --backend ale"
            + (f" --repeat-action-probability {sticky:g}" if sticky > 0 else "") + " --episodes 10")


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
    root, runs, configs, population = _resumed_run(args) if args.resume else _new_run(args)
    config = configs[0]
    trainer = make_train(config, agents=len(configs) if population else 0)
    keys = [jax.random.PRNGKey(c.seed) for c in configs]
    key = jax.numpy.stack(keys) if population else keys[0]
    started = time.perf_counter()
    if args.resume:
        _settle_checkpoints(runs)
        for paths in runs:
            if not paths.latest.exists():
                kept = [p.name for p in (paths.params, paths.best, paths.ema) if p.exists()]
                held = (f"; {paths.root} holds {' and '.join(kept)}: parameters only, without the replay buffer "
                        f"and optimizer state a resume continues from" if kept else "")
                raise RunError(f"--resume {root}: no checkpoint to resume from ({paths.latest} missing{held}); "
                               f"start the run again")
        template = jax.eval_shape(trainer.init, key)
        if population:
            one = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), template)
            loaded = [checkpoint.load(paths.latest, one) for paths in runs]
            steps = {m["agent_steps"] for _, m in loaded}
            if len(steps) > 1:
                raise RunError(f"--resume {root}: the agents' checkpoints are at different steps {sorted(steps)}")
            state = jax.tree_util.tree_map(lambda *xs: np.stack(xs), *[s for s, _ in loaded])
            metas = [m for _, m in loaded]
            del loaded  # the stacked copy is the one kept (a replay buffer each)
        else:
            state, meta = checkpoint.load(runs[0].latest, template)
            metas = [meta]
        state = distributed.to_devices(state, trainer.state_shardings(template))
        earlier_seconds = metas[0].get("seconds", 0.0)
    else:
        metas = [None] * len(runs)
        state = trainer.init(key)
        probe_obs = distributed.to_host(state.probe_obs)
        if writer:
            for k, paths in enumerate(runs):
                metrics.save_probe_obs(paths.snapshots, probe_obs[k] if population else probe_obs)
        earlier_seconds = 0.0
    records = [RunRecord(paths, cfg, writer, meta) for paths, cfg, meta in zip(runs, configs, metas)]
    compile_note = f"initialised in {time.perf_counter() - started:.1f} s"
    started -= earlier_seconds  # minutes in eval.csv count the whole run, across resumes
    player = None
    if config.eval_every:
        from train.play import make_player

        player = make_player(trainer.env, trainer.env_params, trainer.network, config.eval_episodes)

    def agent(tree, k):
        return trainer.agent_state(tree, k) if population else tree

    def agent_outputs(out, k):
        return trainer.agent_outputs(out, k) if population else out

    per_chunk = trainer.agent_steps_per_chunk
    done_steps = int(np.asarray(distributed.to_host(state.vector_steps)).reshape(-1)[0]) * config.num_envs
    target = trainer.num_chunks() * per_chunk
    last_checkpoint = done_steps
    bar = None
    if not args.no_progress and writer:
        from tqdm import tqdm

        bar = tqdm(total=target, initial=done_steps, unit="step", unit_scale=True, dynamic_ncols=True, file=sys.stderr)
    say = (bar.write if bar is not None else lambda m: print(m, file=sys.stderr)) if writer else (lambda m: None)
    devices = trainer.mesh.size
    where = f"{devices} {trainer.mesh.devices.flat[0].platform} device{'s' if devices > 1 else ''}" + (
        f" in {jax.process_count()} processes" if jax.process_count() > 1 else "")
    if population:
        where += f", {len(runs)} agents (seeds {', '.join(str(c.seed) for c in configs)}) in one program"
    say(f"{'population' if population else 'run'} directory: {root}  "
        f"({'resumed at step ' + str(done_steps) if args.resume else 'new run'}; "
        f"{target:,} agent steps{' per agent' if population else ''} in chunks of {per_chunk:,} on {where}; {compile_note})")

    first_chunk = True
    while done_steps < target:
        t0 = time.perf_counter()
        state, out = trainer.run_chunk(state)
        out = distributed.to_host(out)
        seconds = time.perf_counter() - t0
        outs = [agent_outputs(out, k) for k in range(len(records))]
        for record, mine in zip(records, outs):
            nan_loss = np.asarray(mine["nan_loss"])
            if nan_loss.any():
                step = done_steps + (int(np.argmax(nan_loss)) + 1) * config.num_envs
                kept = (f"the last good checkpoint is {record.paths.latest} (step {last_checkpoint})"
                        if record.paths.latest.exists() else "no checkpoint was written yet")
                raise RunError(f"the loss became NaN near agent step {step} (seed {record.config.seed}); stopped; {kept}")
        for record, mine in zip(records, outs):
            record.add_chunk(mine, done_steps)
        done_steps += per_chunk
        rate = per_chunk * len(records) / seconds
        epsilon = np.asarray(distributed.to_host(state.epsilon)).reshape(-1)
        postfix = {
            "steps/s": f"{rate:,.0f}" + (" (compiling)" if first_chunk else ""),
            "eps": "/".join(f"{e:.3f}" for e in epsilon),
            "score10": "/".join(f"{_recent(r.log.rows, 'score'):+.1f}" for r in records),
            "return10": "/".join(f"{_recent(r.log.rows, 'total_reward'):+.0f}" for r in records),
            "episodes": "/".join(str(r.episodes) for r in records),
        }
        if bar is not None:
            bar.set_postfix(postfix, refresh=False)
            bar.update(per_chunk)
        elif writer:
            print(f"step {done_steps:,}/{target:,} " + " ".join(f"{k} {v}" for k, v in postfix.items()), file=sys.stderr)
        first_chunk = False
        if player is not None and evaluation_due(done_steps, records[0].last_evaluation(), config.eval_every, target):
            # Every process plays the same evaluation games on its own copy of the parameters
            # (no collective, so none waits on another), and only the writer records them.
            for k, record in enumerate(records):
                params = _local_copy(agent(state.params, k))
                scores, finished, _ = player(params, record.config.seed + EVAL_SEED_OFFSET)
                minutes = (time.perf_counter() - started) / 60
                prefix = f"eval at step {done_steps:,} ({minutes:.1f} min)" + (f", seed {record.config.seed}" if population else "")
                row = record.add_evaluation(done_steps, minutes, params, scores, finished, lambda m: say(f"{prefix}: {m}"))
                if record.polish_due(row):
                    state = trainer.start_polish(state, k)
                    record.polish_from = done_steps
                    say(f"{prefix}: polish phase from here on: epsilon {config.polish_epsilon:g}, "
                        f"time cost {config.polish_reward_step:g} per step")
                if record.ema_evals is not None:  # the same games (same seed), played by the average
                    scores, finished, _ = player(_local_copy(agent(state.ema_params, k)), record.config.seed + EVAL_SEED_OFFSET)
                    record.add_ema_evaluation(done_steps, minutes, scores, finished, lambda m: say(f"{prefix}: {m}"))
        if done_steps - last_checkpoint >= config.checkpoint_every or done_steps >= target:
            seconds_so_far = time.perf_counter() - started
            host = distributed.to_host(state)  # every process joins the gather; one writes
            if writer:
                _commit_checkpoints(runs, [agent(host, k) for k in range(len(runs))],
                                    [r.meta(done_steps, seconds_so_far) for r in records])
            del host
            last_checkpoint = done_steps
    if bar is not None:
        bar.close()
    if not writer:
        return 0

    total = time.perf_counter() - started
    print(f"\ndone: {done_steps:,} agent steps{' per agent' if population else ''} in {total / 60:.1f} min")
    for k, record in enumerate(records):
        outputs = record.finish(trainer, _local_copy(agent(state.params, k)))
        print(f"{'seed ' + str(record.config.seed) + ': ' if population else ''}{record.episodes} episodes; "
              f"last 10 episodes: raw score {_recent(record.log.rows, 'score'):+.1f}, "
              f"shaped return {_recent(record.log.rows, 'total_reward'):+.0f}"
              + (f"; polish phase from step {record.polish_from:,}" if record.polish_from is not None
                 else "; the polish phase never began" if config.polish else ""))
        print("outputs:")
        for label, path in outputs:
            print(f"  {label:<52} {path}")
        print(f"evaluate the policy: {evaluate_command(record.paths, record.config)}")
    return 0

if __name__ == "__main__":
    sys.exit(main())
