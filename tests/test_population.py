"""Populations: K agents vmapped in one jitted program (``make_train(config, agents=K)``,
``train.run --seeds``, ``train.sweep --vmap``). Agent k must be the one-agent run of its seed;
a population's run directories must be ordinary run directories; a kill mid-checkpoint must leave
every agent at one step."""

import dataclasses
import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tiny_runs import ROOT, TINY as RUN_TINY, call_main, read_csv as _csv, subprocess_env as _env, train as _train
from train import checkpoint
from train.config import Config

# Uniformly random actions (epsilon held at 1): the trajectory cannot depend on the Q-values, so an
# agent's games and replay buffer must equal the one-agent run's exactly, on any CPU. The learning
# itself is compared from one shared state: the batched products of a population round differently
# from one agent's, and over many updates a rounding difference can put a ReLU's pre-activation (or a
# Double-DQN argmax) on the other side of zero, after which Adam's normalised steps let the
# parameters differ by as much as the updates move them (seen: 1e-3 against 2e-3 after 64 updates)
# while the losses stay within 0.3%.
# The tiny run's flags (one --seeds instead of --seed), with no GIF; the in-process population below
# is the config ``train.run --seeds`` builds from them, so the runs of this file compile it once
# (the persistent cache) instead of twice.
TINY = [a for i, a in enumerate(RUN_TINY) if "--seed" not in RUN_TINY[max(i - 1, 0) : i + 1]]
TINY[TINY.index("--gif-frames") + 1] = "0"
TINY += ["--epsilon-start", "1", "--epsilon-min", "1"]


def _config_of(flags):
    from train.config import from_args
    from train.run import parse_args

    return from_args(parse_args(flags))


RANDOM_ACTING = _config_of(TINY)
assert RANDOM_ACTING.epsilon_min == 1.0 and RANDOM_ACTING.num_envs == 2 and RANDOM_ACTING.learning_starts == 128
CHUNKS = 3  # 192 vector steps: updates from vector step 64 on


def _host(tree):
    return jax.tree_util.tree_map(np.array, tree)  # copies: run_chunk donates its input


def _on_device(trainer, tree):
    """Host arrays put back as ``train.run --resume`` puts a checkpoint back, so these chunks run
    the programs that train.run compiles (and caches) for the runs below."""
    from train import distributed

    return distributed.to_devices(tree, trainer.state_shardings(tree))


def _chunks(trainer, state, count):
    outs = []
    for _ in range(count):
        state, out = trainer.run_chunk(state)
        outs.append(_host(out))
    return state, {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}


@pytest.fixture(scope="module")
def alone_and_together():
    from train.loop import make_train

    one = make_train(RANDOM_ACTING)
    population = make_train(RANDOM_ACTING, agents=2)
    alone = {}
    for seed in (3, 4):
        init = _host(one.init(jax.random.PRNGKey(seed)))
        before_last, out = _chunks(one, _on_device(one, init), CHUNKS - 1)
        before_last = _host(before_last)
        last, last_out = _chunks(one, _on_device(one, before_last), 1)
        alone[seed] = dict(init=init, before_last=before_last, state=_host(last), last_out=last_out,
                           out={k: np.concatenate([out[k], last_out[k]]) for k in out})
    keys = jnp.stack([jax.random.PRNGKey(3), jax.random.PRNGKey(4)])
    init = _host(population.init(keys))
    state, out = _chunks(population, _on_device(population, init), CHUNKS)
    # The last chunk again, from the one-agent runs' own states stacked into a population.
    stacked = jax.tree_util.tree_map(lambda a, b: np.stack([a, b]), alone[3]["before_last"], alone[4]["before_last"])
    _, last_out = _chunks(population, _on_device(population, stacked), 1)
    return alone, population, dict(init=init, state=_host(state), out=out, last_out=last_out)


@pytest.mark.parametrize("k, seed", [(0, 3), (1, 4)])
def test_each_agent_of_a_population_starts_and_plays_as_the_run_of_its_seed(alone_and_together, k, seed):
    alone, population, together = alone_and_together
    mine = alone[seed]
    for a, b in zip(jax.tree_util.tree_leaves(population.agent_state(together["init"], k)),
                    jax.tree_util.tree_leaves(mine["init"])):
        np.testing.assert_array_equal(a, b)  # parameters, envs, probe observations, RNG
    out = population.agent_outputs(together["out"], k)
    for key in ("done", "score", "total_reward", "length", "epsilon", "nan_loss"):
        np.testing.assert_array_equal(out[key], mine["out"][key], err_msg=key)
    assert out["done"].any() and np.isfinite(out["loss"]).any()  # episodes ended, updates ran
    np.testing.assert_array_equal(np.isfinite(out["loss"]), np.isfinite(mine["out"]["loss"]))
    state = population.agent_state(together["state"], k)
    assert int(state.updates) == int(mine["state"].updates) == 128
    np.testing.assert_array_equal(state.buffer.frames, mine["state"].buffer.frames)
    np.testing.assert_array_equal(state.buffer.actions, mine["state"].buffer.actions)


@pytest.mark.parametrize("k, seed", [(0, 3), (1, 4)])
def test_each_agent_of_a_population_learns_as_the_run_of_its_seed(alone_and_together, k, seed):
    alone, population, together = alone_and_together
    mine = population.agent_outputs(together["last_out"], k)["loss"]  # from the one-agent run's state
    theirs = alone[seed]["last_out"]["loss"]
    updated = np.isfinite(theirs)
    assert updated.all()  # every step of the last chunk updates
    # The first step's episode-mean loss: one update from equal states, rounding apart only.
    np.testing.assert_allclose(mine[0], theirs[0], rtol=1e-5)
    # Over the chunk's 64 updates, within 1% of the typical loss (seen: 0.3% after a ReLU flip);
    # another agent's batches, or another seed's, are tens of percent apart.
    scale = np.median(theirs)
    assert np.abs(mine - theirs).max() <= 0.01 * scale
    other = population.agent_outputs(together["last_out"], 1 - k)["loss"]
    assert np.abs(other - theirs).max() > 0.1 * scale


def test_the_agents_of_a_population_are_independent(alone_and_together):
    _, population, together = alone_and_together
    a, b = population.agent_outputs(together["out"], 0), population.agent_outputs(together["out"], 1)
    assert not np.array_equal(a["length"], b["length"]) or not np.array_equal(a["score"], b["score"])
    # Over every leaf: the first in tree order may be a bias that starts at 0 for both (the dueling
    # head's value bias, one number).
    pa = jax.tree_util.tree_leaves(population.agent_state(together["state"], 0).params)
    pb = jax.tree_util.tree_leaves(population.agent_state(together["state"], 1).params)
    assert max(float(np.abs(x - y).max()) for x, y in zip(pa, pb)) > 1e-3


def test_train_runs_init_and_every_chunk_in_one_call_as_they_run_one_by_one(alone_and_together):
    """``Trainer.train(rng)``, PureJaxRL's jittable ``train``: ``init`` and ``num_chunks()`` chunks
    in one ``lax.scan``, compiled as one program, must be the run that ``init`` and ``run_chunk``
    called one by one make (the fixture's one-agent run of seed 3, 3 chunks)."""
    from train.loop import make_train

    alone, _, _ = alone_and_together
    config = dataclasses.replace(RANDOM_ACTING, total_steps=CHUNKS * RANDOM_ACTING.chunk_steps * RANDOM_ACTING.num_envs)
    trainer = make_train(config)
    assert trainer.num_chunks() == CHUNKS
    state, out = _host(jax.jit(trainer.train)(jax.random.PRNGKey(3)))
    mine = alone[3]
    assert int(state.updates) == int(mine["state"].updates) == 128
    assert out.keys() == mine["out"].keys()
    for key, stacked in out.items():  # (chunks, steps, ...) against the chunks' outputs end to end
        np.testing.assert_array_equal(stacked.reshape(-1, *stacked.shape[2:]), mine["out"][key], err_msg=key)
    for (path, a), b in zip(jax.tree_util.tree_leaves_with_path(state), jax.tree_util.tree_leaves(mine["state"]), strict=True):
        np.testing.assert_array_equal(a, b, err_msg=jax.tree_util.keystr(path))  # envs, replay, parameters, optimizer


@pytest.mark.parametrize("agents", [0, 2])
def test_a_checkpoint_put_back_runs_the_chunk_program_a_fresh_state_runs(agents):
    """A fresh init, a chunk's output and a checkpoint put back by ``state_shardings`` (as ``train.run
    --resume`` does) are placed alike, so the chunk compiles one program for all three. (A resumed
    one-agent run compiled a second one, 25 s on an AMD EPYC, and a population one too.)"""
    from train.loop import make_train

    trainer = make_train(RANDOM_ACTING, agents=agents)
    key = jnp.stack([jax.random.PRNGKey(3), jax.random.PRNGKey(4)]) if agents else jax.random.PRNGKey(3)
    state, _ = trainer.run_chunk(trainer.init(key))
    state, _ = trainer.run_chunk(state)
    restored = _on_device(trainer, _host(state))
    trainer.run_chunk(restored)
    assert trainer.run_chunk._cache_size() == 1


def test_a_population_refuses_several_devices():
    from train.loop import make_train

    with pytest.raises(ValueError, match="invalid --devices 2 for a population of 2 agents"):
        make_train(Config(num_envs=2, devices=2), agents=2)


# --- train.run --seeds ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def population_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("pop") / "whole"
    proc = _train(*TINY, "--seeds", "3", "4", "--total-steps", "512", "--out", str(out))
    return out, proc


def test_a_population_writes_one_ordinary_run_directory_per_seed(population_run):
    out, proc = population_run
    assert json.loads((out / "population.json").read_text()) == {"seeds": [3, 4]}
    for seed in (3, 4):
        run = out / f"seed{seed}"
        config = Config.load(run / "config.json")
        assert config.seed == seed and config.num_envs == 2
        rows = _csv(run / "metrics.csv")
        assert len(rows) >= 3 and [int(r["episode"]) for r in rows] == list(range(len(rows)))
        assert [int(r["agent_steps"]) for r in _csv(run / "eval.csv")] == [256, 512]
        meta = checkpoint.load_meta(run / "checkpoints" / "latest.npz")
        assert meta["agent_steps"] == 512 and meta["episodes"] == len(rows)
        assert not (run / "checkpoints" / "latest.next.npz").exists()
        for name in ("params.npz", "best.npz"):
            assert (run / "checkpoints" / name).stat().st_size > 0
        assert (run / "plots" / "eval_score.png").stat().st_size > 1000
        assert f"python -m train.evaluate {run}" in proc.stdout
    assert _csv(out / "seed3" / "metrics.csv") != _csv(out / "seed4" / "metrics.csv")
    # A seed's directory is a run of its own: train.evaluate reads it.
    ev = subprocess.run([sys.executable, "-m", "train.evaluate", str(out / "seed4"), "--episodes", "1"],
                        cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=600)
    assert ev.returncode == 0, ev.stderr


@pytest.mark.parametrize("args, message", [
    (["--seeds", "1", "1"], "invalid --seeds 1 1: seeds must differ"),
    (["--seeds", "1", "2", "--seed", "3"], "give --seed (one run) or --seeds (a population), not both"),
])
def test_bad_population_flags_give_one_clear_line(args, message, tmp_path, capsys):
    from train.run import main

    code, _, err = call_main(main, [*args, "--out", tmp_path / "x"], capsys)
    assert code == 2 and message in err and "Traceback" not in err


# --- a kill in the middle of a population's checkpoint ---------------------------------------------


def _agents(tmp_path, steps_latest, steps_next):
    """Two agents' checkpoint files: ``latest.npz`` at ``steps_latest[k]`` and, where not None,
    ``latest.next.npz`` at ``steps_next[k]``."""
    from train.run import _next
    from train.rundir import Paths

    runs = [Paths.of(tmp_path / f"seed{k}") for k in range(2)]
    for paths, old, new in zip(runs, steps_latest, steps_next):
        if old is not None:
            checkpoint.save(paths.latest, {"x": np.zeros(2)}, {"agent_steps": old})
        if new is not None:
            checkpoint.save(_next(paths), {"x": np.ones(2)}, {"agent_steps": new})
    return runs


def _steps(runs):
    from train.run import _next

    return [checkpoint.load_meta(p.latest)["agent_steps"] for p in runs], [_next(p).exists() for p in runs]


def test_a_commit_killed_while_writing_is_dropped(tmp_path):
    from train.run import _settle_checkpoints

    runs = _agents(tmp_path, [100, 100], [200, None])  # agent 1's new checkpoint never got written
    _settle_checkpoints(runs)
    assert _steps(runs) == ([100, 100], [False, False])


def test_a_commit_killed_while_renaming_is_finished(tmp_path):
    from train.run import _settle_checkpoints

    runs = _agents(tmp_path, [200, 100], [None, 200])  # agent 0 already renamed, agent 1 not yet
    _settle_checkpoints(runs)
    assert _steps(runs) == ([200, 200], [False, False])


def test_sweep_vmap_runs_a_config_s_seeds_as_one_population_that_resumes_as_uninterrupted(population_run, tmp_path, capsys):
    """``train.sweep --vmap`` launches one ``train.run --seeds``; its half-length population, resumed
    by ``train.run --resume``, must equal the fixture's uninterrupted one agent by agent."""
    whole, _ = population_run
    out = tmp_path / "sweep"
    common = ["--", *TINY, "--total-steps", "256", "--no-progress"]
    cmd = [sys.executable, "-m", "train.sweep", "--out", str(out), "--seeds", "3", "4", "--target", "-21", "--vmap",
           "--config", "b=", *common]
    proc = subprocess.run(cmd, cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr
    assert "--seeds 3 4" in proc.stderr and proc.stderr.count("python -m train.run") == 1
    rows = _csv(out / "sweep.csv")
    assert [(r["config"], r["seed"], r["status"]) for r in rows] == [("b", "3", "done"), ("b", "4", "done")]
    for r in rows:
        first = _csv(out / "b" / f"seed{r['seed']}" / "eval.csv")[0]
        assert int(r["agent_steps_to_target"]) == int(first["agent_steps"]) == 256
    from train import sweep

    code, _, err = call_main(sweep.main, cmd[3:], capsys)  # again, in this process: nothing left to run
    assert code == 0 and err.count("done, not run again") == 1

    part = out / "b"
    resumed = _train("--resume", str(part), "--total-steps", "512")
    assert "resumed at step 256" in resumed.stderr
    for seed in (3, 4):
        assert (part / f"seed{seed}" / "metrics.csv").read_text() == (whole / f"seed{seed}" / "metrics.csv").read_text()
        with np.load(part / f"seed{seed}" / "checkpoints" / "params.npz") as a, \
                np.load(whole / f"seed{seed}" / "checkpoints" / "params.npz") as b:
            for name in a.files:
                if name != "__meta__":
                    np.testing.assert_array_equal(a[name], b[name])
