"""``--ema-decay``: a moving average of the parameters kept beside the learner for evaluation only.
It must follow its definition, leave the training run it rides on unchanged bit for bit, be
evaluated and saved beside the online parameters, and resume as the uninterrupted run."""

import dataclasses

import jax
import numpy as np
import pytest

from tiny_runs import TINY, read_csv, train

EMA = ["--ema-decay", "0.9"]


def _scores(path):
    """An evaluation file's rows without their wall-clock minutes (which differ between runs)."""
    return [{k: v for k, v in r.items() if k != "minutes"} for r in read_csv(path)]


def _leaves(path):
    with np.load(path) as saved:
        return {k: saved[k] for k in saved.files if k != "__meta__"}


def test_the_average_after_one_update_is_decay_old_plus_rest_new():
    """A chunk of 64 vector steps over 2 envs whose only update is its last step (learning starts at
    agent step 126 = vector step 63): the average must be d * initial + (1 - d) * updated, leaf by leaf."""
    from train.config import Config
    from train.loop import make_train

    decay = 0.75
    config = Config(num_envs=2, chunk_steps=64, buffer_size=2000, learning_starts=126, batch_size=8, train_every=1,
                    probe_states=4, eval_every=0, gif_frames=0, ema_decay=decay, seed=5)
    trainer = make_train(config)
    state = trainer.init(jax.random.PRNGKey(config.seed))
    initial = jax.tree_util.tree_map(np.asarray, state.params)
    np.testing.assert_array_equal(jax.tree_util.tree_leaves(state.ema_params)[0], jax.tree_util.tree_leaves(initial)[0])
    state, _ = trainer.run_chunk(state)
    assert int(state.updates) == 1
    updated = jax.tree_util.tree_map(np.asarray, state.params)
    moved = 0
    for p0, p1, ema in zip(jax.tree_util.tree_leaves(initial), jax.tree_util.tree_leaves(updated),
                           jax.tree_util.tree_leaves(state.ema_params)):
        np.testing.assert_allclose(np.asarray(ema), decay * p0 + (1 - decay) * p1, rtol=1e-6, atol=1e-7)
        moved += int(np.any(p0 != p1))
    assert moved > 0, "the update changed no parameter: the test would not see a wrong average"
    without = make_train(dataclasses.replace(config, ema_decay=0.0))
    assert without.init(jax.random.PRNGKey(config.seed)).ema_params is None  # no average, no extra state


@pytest.mark.parametrize("decay", ["1", "-0.1", "1.5"])
def test_a_decay_outside_0_1_is_refused_by_name(decay, tmp_path):
    proc = train(*TINY, "--total-steps", "128", "--ema-decay", decay, "--out", str(tmp_path / "r"), check=False)
    assert proc.returncode == 2
    assert f"invalid --ema-decay {float(decay)!r}: must be in [0, 1)" in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The same tiny run without and with the average, and the average's run killed after its
    checkpoint at 512 steps (a run to 512) and resumed to 768."""
    root = tmp_path_factory.mktemp("ema")
    train(*TINY, "--total-steps", "768", "--out", str(root / "plain"))
    proc = train(*TINY, *EMA, "--total-steps", "768", "--out", str(root / "ema"))
    train(*TINY, *EMA, "--total-steps", "512", "--out", str(root / "resumed"))
    train("--resume", str(root / "resumed"), "--total-steps", "768")
    return root, proc


def test_the_average_leaves_the_training_run_unchanged(runs):
    root, _ = runs
    assert (root / "ema" / "metrics.csv").read_text() == (root / "plain" / "metrics.csv").read_text()

    assert _scores(root / "ema" / "eval.csv") == _scores(root / "plain" / "eval.csv")
    plain, ema = _leaves(root / "plain" / "checkpoints" / "params.npz"), _leaves(root / "ema" / "checkpoints" / "params.npz")
    assert plain.keys() == ema.keys()
    for name in plain:
        np.testing.assert_array_equal(ema[name], plain[name], err_msg=name)
    assert not (root / "plain" / "checkpoints" / "ema.npz").exists()
    assert not (root / "plain" / "eval_ema.csv").exists()


def test_the_average_is_evaluated_and_saved_beside_the_parameters(runs):
    root, proc = runs
    rows = read_csv(root / "ema" / "eval_ema.csv")
    assert [int(r["agent_steps"]) for r in rows] == [256, 512, 768]
    for r in rows:
        assert int(r["episodes"]) == 2 and -21 <= float(r["min_score"]) <= float(r["max_score"]) <= 21
    average, online = _leaves(root / "ema" / "checkpoints" / "ema.npz"), _leaves(root / "ema" / "checkpoints" / "params.npz")
    assert average.keys() == online.keys()
    assert any(not np.array_equal(average[k], online[k]) for k in average)  # 320 updates, decay 0.9: it lags
    for name in average:  # a convex combination of finite parameters
        assert np.isfinite(average[name]).all(), name
    assert str(root / "ema" / "checkpoints" / "ema.npz") in proc.stdout
    assert str(root / "ema" / "eval_ema.csv") in proc.stdout


def test_a_resumed_run_keeps_the_uninterrupted_average(runs):
    root, _ = runs
    whole, resumed = _leaves(root / "ema" / "checkpoints" / "ema.npz"), _leaves(root / "resumed" / "checkpoints" / "ema.npz")
    for name in whole:
        np.testing.assert_array_equal(resumed[name], whole[name], err_msg=name)

    assert _scores(root / "resumed" / "eval_ema.csv") == _scores(root / "ema" / "eval_ema.csv")


def test_evaluate_plays_the_average_and_names_a_run_without_one(runs):
    import subprocess
    import sys

    from tiny_runs import ROOT, subprocess_env

    root, _ = runs

    def evaluate(run):
        return subprocess.run([sys.executable, "-m", "train.evaluate", str(run), "--checkpoint", "ema", "--episodes", "2"],
                              cwd=ROOT, env=subprocess_env(), capture_output=True, text=True, timeout=600)

    played = evaluate(root / "ema")
    assert played.returncode == 0, played.stderr
    assert "over 2 episodes" in played.stdout
    missing = evaluate(root / "plain")
    assert missing.returncode == 2
    assert f"checkpoint {root / 'plain' / 'checkpoints' / 'ema.npz'} does not exist" in missing.stderr
    assert "--ema-decay" in missing.stderr and "Traceback" not in missing.stderr
