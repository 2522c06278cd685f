"""Whole ``train.run`` runs, tiny: artifacts, resume, kills, NaN, bad input, broken files,
``train.evaluate`` and the notebook on the run's outputs; and ``--ema-decay``, a moving average of
the parameters kept beside the learner for evaluation only, which must follow its definition, leave
the run it rides on unchanged bit for bit, be evaluated and saved beside the online parameters, and
survive a kill and a resume. The runs share this module's two fixtures, a run without and a run
with the average (and an unreached ``--polish`` phase, held to the same), because each tiny run is a
minute of the suite on a 2-core CPU."""

import json
import os
import signal
import subprocess
import sys
import time

import jax
import numpy as np
import pytest

from tiny_runs import ROOT, TINY, call_main, read_csv as _csv, subprocess_env as _env, train as _train

# The EMA run also carries a polish phase (``--polish``) at a score no tiny run reaches: both riders
# must leave the run as it is without them, bit for bit, and survive a kill and a resume.
UNREACHED_POLISH = ["--polish", "true", "--polish-score", "21"]
EMA = ["--ema-decay", "0.9", *UNREACHED_POLISH]


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "full"
    proc = _train(*TINY, "--total-steps", "768", "--out", str(out))
    return out, proc


@pytest.fixture(scope="module")
def ema_run(tmp_path_factory):
    """The same tiny run with the moving average."""
    out = tmp_path_factory.mktemp("runs") / "ema"
    proc = _train(*TINY, *EMA, "--total-steps", "768", "--out", str(out))
    return out, proc


def _scores(path):
    """An evaluation file's rows without their wall-clock minutes (which differ between runs)."""
    return [{k: v for k, v in r.items() if k != "minutes"} for r in _csv(path)]


def _leaves(path):
    with np.load(path) as saved:
        return {k: saved[k] for k in saved.files if k != "__meta__"}


def _assert_same_leaves(expected, actual):
    """Two checkpoint files hold the same leaves, bit for bit."""
    want, got = _leaves(expected), _leaves(actual)
    assert got.keys() == want.keys(), actual
    for name in want:
        np.testing.assert_array_equal(got[name], want[name], err_msg=f"{actual} {name}")


def test_a_tiny_run_leaves_every_artifact(full_run):
    out, proc = full_run
    config = json.loads((out / "config.json").read_text())
    assert config["num_envs"] == 2 and config["env"] == "PongDQN-v0"
    rows = _csv(out / "metrics.csv")
    assert list(rows[0]) == ["episode", "env_steps", "total_reward", "score", "length", "mean_q", "max_q", "epsilon", "loss"]
    assert len(rows) >= 4  # 500-frame episodes: about 120 agent steps each
    assert all(-21 <= float(r["score"]) <= 21 for r in rows)
    epsilons = [float(r["epsilon"]) for r in rows]
    assert epsilons == sorted(epsilons, reverse=True) and epsilons[-1] < 1.0  # per-episode decay
    from train.metrics import load_q_snapshots

    episodes, q = load_q_snapshots(out / "q_snapshots")
    assert list(episodes) == list(range(len(rows))) and q.shape[1:] == (4, 3)
    for name in ("latest.npz", "params.npz", "best.npz"):
        assert (out / "checkpoints" / name).stat().st_size > 0
    evals = _csv(out / "eval.csv")
    assert [int(r["agent_steps"]) for r in evals] == [256, 512, 768]
    minutes = [float(r["minutes"]) for r in evals]
    assert minutes == sorted(minutes) and minutes[0] > 0
    for r in evals:  # 500-frame games: both end by truncation, with a few points at most
        assert int(r["episodes"]) == 2
        assert -21 <= float(r["min_score"]) <= float(r["mean_score"]) <= float(r["max_score"]) <= 21
    from train import checkpoint

    with np.load(out / "checkpoints" / "latest.npz") as saved:  # the schedule counted every update
        from train.config import Config

        done = Config(num_envs=2, learning_starts=128, train_every=1).updates_by(768)
        assert int(saved[".updates"]) == int(saved[".opt_state[1][1].count"]) == done == 320  # 2 envs: vector steps 64..383
    best = checkpoint.load_meta(out / "checkpoints" / "best.npz")
    assert best["eval_mean_score"] == max(float(r["mean_score"]) for r in evals)
    for name in ("mean_q.png", "delta_mean_q.png", "max_q.png", "rewards.png", "eval_score.png", "greedy_play.gif"):
        assert (out / "plots" / name).stat().st_size > 1000
    assert "outputs:" in proc.stdout and str(out / "metrics.csv") in proc.stdout
    policy = next(line for line in proc.stdout.splitlines() if line.strip().startswith("policy:"))
    assert policy.split()[-1] == str(out / "checkpoints" / "best.npz")
    assert f"greedy {best['eval_mean_score']:+.1f} at {best['agent_steps']:,})" in policy
    assert proc.stdout.splitlines()[-1] == f"evaluate the policy: python -m train.evaluate {out} --backend ale --episodes 10"


def test_the_summary_s_evaluate_command_plays_a_sticky_run_under_its_sticky_actions(tmp_path):
    from train.config import Config
    from train.rundir import Paths
    from train.run import evaluate_command

    paths = Paths.of(tmp_path / "run")
    assert evaluate_command(paths, Config(repeat_action_probability=0.25)) == (
        f"python -m train.evaluate {paths.root} --backend ale --repeat-action-probability 0.25 --episodes 10")
    assert evaluate_command(paths, Config()) == f"python -m train.evaluate {paths.root} --backend ale --episodes 10"


def test_a_sigkilled_run_resumes_to_the_uninterrupted_run(ema_run, tmp_path):
    """Killed at a random point after a checkpoint, resumed, the run must equal the uninterrupted
    one, its moving average included (also the determinism test: two runs of one seed are
    compared; that the average leaves the run as it is without one is tested below)."""
    out, _ = ema_run
    killed = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "train.run", "--no-progress", *TINY, *EMA, "--total-steps", "100000",
                             "--out", str(killed)], cwd=ROOT, env=_env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    latest = killed / "checkpoints" / "latest.npz"
    deadline = time.time() + 600
    while not latest.exists() and time.time() < deadline:
        time.sleep(0.2)
    time.sleep(1.5)  # mid-chunk: rows and Q snapshots past the checkpoint get written, then lost
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    from train import checkpoint

    meta = checkpoint.load_meta(latest)
    rows = _csv(killed / "metrics.csv")  # parses: no partial rows
    assert len(rows) >= meta["episodes"]
    assert meta["agent_steps"] < 768, f"killed too late to compare with the 768-step run: {meta}"
    resumed = _train("--resume", str(killed), "--total-steps", "768")
    assert f"resumed at step {meta['agent_steps']}" in resumed.stderr
    assert (killed / "metrics.csv").read_text() == (out / "metrics.csv").read_text()
    for name in ("eval.csv", "eval_ema.csv"):  # evaluations every 256 steps; none written twice
        assert _scores(killed / name) == _scores(out / name), name
    from train.metrics import load_q_snapshots

    np.testing.assert_array_equal(load_q_snapshots(killed / "q_snapshots")[1], load_q_snapshots(out / "q_snapshots")[1])
    for file in ("params.npz", "ema.npz"):
        _assert_same_leaves(out / "checkpoints" / file, killed / "checkpoints" / file)


def test_a_resumed_run_evaluates_at_the_uninterrupted_run_s_steps(tmp_path):
    """Chunk ends off the ``--eval-every`` grid (128-step chunks, an evaluation every 300 steps): a
    run killed between two evaluations and resumed must evaluate where the uninterrupted run does.
    (Rounding the resumed step 512 down to 300 moved the next evaluation from 768 to 640; the tiny
    runs above evaluate every 2 chunks, where both rules agree.) The run loop's own pieces:
    ``RunRecord`` restored from a checkpoint's meta, and ``evaluation_due``."""
    from train.config import Config
    from train.rundir import Paths
    from train.run import RunRecord, evaluation_due

    config, chunk, target = Config(eval_every=300), 128, 1280

    def leg(root, meta, stop, checkpoint_at=None):
        (root / "checkpoints").mkdir(parents=True, exist_ok=True)
        record = RunRecord(Paths.of(root), config, True, meta)
        done, last, saved = (meta["agent_steps"] if meta else 0), record.last_evaluation(), None
        while done < stop:
            done += chunk
            if evaluation_due(done, last, config.eval_every, target):
                last = done
                record.add_evaluation(done, 0.0, {"w": np.zeros(1)}, np.array([-21.0]), np.array([True]),
                                      lambda m: None)
            if done == checkpoint_at:
                saved = record.meta(done, 0.0)
        return [int(r["agent_steps"]) for r in _csv(root / "eval.csv")], saved

    # 384 is the first chunk end >= 300, 768 >= 384 + 300, 1152 >= 768 + 300, 1280 the run's end.
    expected = [384, 768, 1152, 1280]
    assert leg(tmp_path / "whole", None, target)[0] == expected
    # Killed at 768, after the evaluation there; the last checkpoint was at 512.
    written, meta = leg(tmp_path / "part", None, 768, checkpoint_at=512)
    assert written == [384, 768] and meta["evaluations"] == 1
    assert leg(tmp_path / "part", meta, target)[0] == expected


def test_nan_loss_stops_with_a_clear_message_and_keeps_the_last_good_checkpoint(full_run, tmp_path):
    """The tiny run resumed past its end with one layer of its parameters made NaN in its last
    checkpoint: the next chunk's updates give a NaN loss, and the run must stop there with one line
    and leave that checkpoint as it was. (The run's own config, so its programs come from the
    persistent cache; a diverging learning rate would be a constant of a program of its own.)"""
    import shutil

    out, _ = full_run
    run = tmp_path / "nan"
    shutil.copytree(out, run)
    latest = run / "checkpoints" / "latest.npz"
    with np.load(latest) as saved:
        leaves = {k: saved[k] for k in saved.files}
    layer = next(k for k in leaves if k.startswith(".params") and k.endswith("['kernel']"))
    leaves[layer] = np.full_like(leaves[layer], np.nan)
    np.savez(latest, **leaves)
    before = latest.read_bytes()
    proc = _train("--resume", str(run), "--total-steps", "1024", check=False)
    assert proc.returncode == 2, proc.stderr
    assert "loss became NaN near agent step" in proc.stderr and "Traceback" not in proc.stderr
    assert f"the last good checkpoint is {latest} (step 768)" in proc.stderr
    assert latest.read_bytes() == before


@pytest.mark.parametrize(
    "args, message",
    [
        (["--num-envs", "0"], "invalid --num-envs 0"),
        (["--env", "Pong-v4"], "invalid --env 'Pong-v4'"),
        (["--gamma", "1.5"], "invalid --gamma 1.5"),
        (["--lr-decay-start", "500", "--lr-decay-end", "100"], "invalid --lr-decay-end 100: must be >= --lr-decay-start 500"),
        (["--resume", "/nonexistent/run"], "no config.json"),
        (["--ema-decay", "1"], "invalid --ema-decay 1.0: must be in [0, 1)"),
        (["--ema-decay", "-0.1"], "invalid --ema-decay -0.1: must be in [0, 1)"),
        (["--ema-decay", "1.5"], "invalid --ema-decay 1.5: must be in [0, 1)"),
    ],
)
def test_bad_input_gives_one_clear_line(args, message, tmp_path, capsys):
    from train.run import main

    code, _, err = call_main(main, [*args, "--out", tmp_path / "x"], capsys)
    assert code == 2 and message in err and "Traceback" not in err
    assert not (tmp_path / "x").exists()  # refused before anything was written


def test_an_out_that_cannot_hold_a_new_run_is_refused_by_name(tmp_path, capsys):
    """A directory with someone's files in it, a file, and a path under a file: one line each, and
    nothing of theirs touched."""
    from train.run import main

    used, a_file = tmp_path / "used", tmp_path / "a_file"
    used.mkdir()
    (used / "notes.txt").write_text("mine")
    a_file.write_text("mine")
    for out, message in [
        (used, f"error: --out {used} already exists and is not empty; pick another directory or --resume it"),
        (a_file, f"error: --out {a_file} is a file, not a directory; pick another path"),
        (a_file / "run", f"error: --out {a_file / 'run'}: cannot create the directory (Not a directory)"),
    ]:
        code, _, err = call_main(main, ["--out", out], capsys)
        assert (code, err.strip()) == (2, message)
    assert [p.name for p in used.iterdir()] == ["notes.txt"]
    assert (used / "notes.txt").read_text() == a_file.read_text() == "mine"


def test_resuming_a_run_without_its_resume_checkpoint_says_what_it_holds(full_run, tmp_path, capsys):
    """A run killed before its first checkpoint, and a published one (``results/``: parameters
    kept, ``latest.npz`` left out), are refused by name, saying why the second cannot go on."""
    from train.run import main

    out, _ = full_run
    for name, kept in (("early", []), ("published", ["params.npz", "best.npz"])):
        run = tmp_path / name
        (run / "checkpoints").mkdir(parents=True)
        (run / "config.json").write_text((out / "config.json").read_text())
        for file in kept:
            (run / "checkpoints" / file).write_bytes((out / "checkpoints" / file).read_bytes())
        code, _, err = call_main(main, ["--resume", run, "--no-progress"], capsys)
        held = (f"; {run} holds params.npz and best.npz: parameters only, without the replay buffer and "
                f"optimizer state a resume continues from") if kept else ""
        assert (code, err.strip()) == (2, f"error: --resume {run}: no checkpoint to resume from "
                                          f"({run / 'checkpoints' / 'latest.npz'} missing{held}); start the run again")


def test_the_command_reports_bad_input_in_one_line(tmp_path):
    """The real entry point, ``python -m train.run``: the cases above, in a process of its own."""
    proc = _train("--num-envs", "0", "--out", str(tmp_path / "x"), check=False)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip() == "error: invalid --num-envs 0: must be >= 1", proc.stderr


def test_corrupt_checkpoint_gives_one_clear_line(full_run, tmp_path, capsys):
    out, _ = full_run
    broken = tmp_path / "broken"
    (broken / "checkpoints").mkdir(parents=True)
    (broken / "config.json").write_text((out / "config.json").read_text())
    (broken / "metrics.csv").write_text((out / "metrics.csv").read_text())
    (broken / "checkpoints" / "latest.npz").write_bytes(b"not a checkpoint")
    from train import evaluate, run

    code, _, err = call_main(run.main, ["--resume", broken], capsys)
    assert code == 2 and "corrupt" in err and "Traceback" not in err
    code, _, err = call_main(evaluate.main, [broken / "checkpoints" / "latest.npz"], capsys)
    assert code == 2 and "corrupt" in err and "Traceback" not in err


@pytest.mark.parametrize("text, message", [
    ('{"seed": 1\n"num_envs": 2}', "is not valid JSON (Expecting ',' delimiter at line 2 column 1)"),
    ('[1, 2]', "is not a training config: expected a JSON object of fields, got list"),
    ('{"sede": 1}', "is not a training config: unknown config field 'sede'"),
])
def test_a_broken_config_json_is_named_by_evaluate_and_resume(text, message, tmp_path, capsys):
    from train import evaluate

    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "config.json").write_text(text)
    (run / "checkpoints" / "params.npz").write_bytes(b"")
    code, _, err = call_main(evaluate.main, [run], capsys)
    assert code == 2 and "Traceback" not in err
    assert err.strip() == f"error: {run / 'config.json'} {message}"
    from train.run import main

    code, _, err = call_main(main, ["--resume", run], capsys)
    assert code == 2 and "Traceback" not in err
    assert f"--resume {run}: {run / 'config.json'} {message}" in err


def test_evaluate_names_a_target_that_is_no_run_and_a_checkpoint_without_its_config(tmp_path, capsys):
    from train import evaluate

    code, _, err = call_main(evaluate.main, [tmp_path / "nowhere"], capsys)
    assert code == 2
    assert err.strip() == f"error: {tmp_path / 'nowhere'} is neither a run directory nor a checkpoint file"
    loose = tmp_path / "loose" / "checkpoints" / "params.npz"
    loose.parent.mkdir(parents=True)
    loose.write_bytes(b"")
    code, _, err = call_main(evaluate.main, [loose], capsys)
    assert code == 2
    assert err.strip() == f"error: no config.json for {loose} (looked at {tmp_path / 'loose' / 'config.json'})"
    bare = tmp_path / "bare"
    bare.mkdir()
    code, _, err = call_main(evaluate.main, [bare], capsys)
    assert code == 2
    assert err.strip() == f"error: no config.json for {bare} (looked at {bare / 'config.json'})"


def test_evaluate_prints_scores_and_the_mean_line(full_run, capsys):
    from train import evaluate

    out, _ = full_run
    code, stdout, err = call_main(evaluate.main, [out, "--episodes", "2"], capsys)
    assert code == 0, err
    lines = stdout.strip().splitlines()
    assert lines[0].startswith("episode 1: score ") and lines[-1].startswith("mean score: ")
    assert lines[-1].endswith("over 2 episodes (jaxpong)")
    # 500-frame games (TINY) end long before anyone reaches 21: every one is reported as cut off.
    assert all(line.endswith("(cut off by the 500-frame limit, game unfinished)") for line in lines[:2])
    assert lines[2] == "2 of 2 games were cut off by the 500-frame limit before either side reached 21"


def _evaluated_file(run, which="policy"):
    """What ``train.evaluate RUN --checkpoint WHICH`` plays, as its ``playing ...`` line names it:
    its ``main`` plays the parameters of ``load_agent(RUN, WHICH)`` and prints its ``describe()``.
    (The command's own line is checked word for word by
    ``test_evaluate_plays_the_average_and_names_a_run_without_one``; choosing without playing here
    spares the compile of a one-game player.)"""
    from train.evaluate import load_agent

    return load_agent(run, which).describe()


def test_evaluate_plays_the_run_s_policy_its_best_evaluation_unless_told(full_run, tmp_path):
    """A run directory is played by its best greedy evaluation's parameters (``best.npz``, with the
    step and score it was chosen at); ``--checkpoint params`` plays the last parameters; and a run
    that made no evaluation, so kept no ``best.npz``, is played by its last parameters."""
    out, _ = full_run
    from train import checkpoint

    best = checkpoint.load_meta(out / "checkpoints" / "best.npz")
    assert _evaluated_file(out) == (f"{out / 'checkpoints' / 'best.npz'} (agent step {best['agent_steps']:,}: "
                                    f"greedy {best['eval_mean_score']:+.2f} in the run's evaluation there)")
    last = checkpoint.load_meta(out / "checkpoints" / "params.npz")["agent_steps"]
    assert _evaluated_file(out, "params") == f"{out / 'checkpoints' / 'params.npz'} (agent step {last:,})"
    unevaluated = tmp_path / "unevaluated"
    (unevaluated / "checkpoints").mkdir(parents=True)
    (unevaluated / "config.json").write_text((out / "config.json").read_text())
    (unevaluated / "checkpoints" / "params.npz").write_bytes((out / "checkpoints" / "params.npz").read_bytes())
    assert _evaluated_file(unevaluated).startswith(f"{unevaluated / 'checkpoints' / 'params.npz'} (")


def test_the_end_of_run_gif_plays_the_policy(full_run, tmp_path, monkeypatch):
    """``RunRecord.finish`` records its greedy game with ``best.npz``'s parameters, not the last
    ones it is handed, and with the last ones where there is no ``best.npz``. The copy's ``best.npz``
    is rewritten as the last parameters plus one, so the two differ whichever evaluation of the
    tiny run came out best."""
    import shutil
    from types import SimpleNamespace

    from train import checkpoint, play
    from train.config import Config
    from train.evaluate import load_agent
    from train.rundir import Paths
    from train.run import RunRecord

    out, _ = full_run
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    paths = Paths.of(copy)
    last = load_agent(paths.params).params
    meta = checkpoint.load_meta(paths.best)
    checkpoint.save(paths.best, {"params": jax.tree_util.tree_map(lambda x: x + 1, last)}, meta)
    played = []
    monkeypatch.setattr(play, "record_game", lambda env, env_params, network, params, seed, steps:
                        played.append(params) or np.zeros((2, 210, 160, 3), np.uint8))
    record = RunRecord(paths, Config.load(paths.config), writer=True, meta=checkpoint.load_meta(paths.latest))
    outputs = dict(record.finish(SimpleNamespace(env=None, env_params=None, network=None), last))
    assert len(played) == 1
    got = jax.tree_util.tree_leaves(played[0])
    for g, want in zip(got, jax.tree_util.tree_leaves(last), strict=True):
        np.testing.assert_array_equal(g, np.asarray(want) + 1)
    assert outputs[f"policy: best evaluation (greedy {meta['eval_mean_score']:+.1f} at {meta['agent_steps']:,})"] == paths.best

    paths.best.unlink()  # a run that made no evaluation hands over, and records, its last parameters
    outputs = dict(record.finish(SimpleNamespace(env=None, env_params=None, network=None), last))
    assert len(played) == 2 and not any(label.startswith("policy") for label in outputs)
    for g, want in zip(jax.tree_util.tree_leaves(played[1]), jax.tree_util.tree_leaves(last), strict=True):
        np.testing.assert_array_equal(g, np.asarray(want))


def test_evaluate_reports_each_epsilon_beside_greedy(full_run):
    out, _ = full_run
    ev = subprocess.run([sys.executable, "-m", "train.evaluate", str(out), "--episodes", "2", "--epsilon", "0", "0.5"],
                        cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=600)
    assert ev.returncode == 0, ev.stderr
    lines = ev.stdout.strip().splitlines()
    assert lines[0] == "# epsilon 0 (greedy)" and lines.count("# epsilon 0.5") == 1
    means = [line for line in lines if line.startswith("mean score: ")]
    assert [m.split("(")[-1] for m in means] == ["jaxpong, greedy)", "jaxpong, epsilon 0.5)"]
    # bad input through the real entry point, python -m train.evaluate: one line, no traceback
    bad = subprocess.run([sys.executable, "-m", "train.evaluate", str(out), "--epsilon", "0", "1.5"],
                         cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=600)
    assert bad.returncode == 2 and "--epsilon must be in [0, 1], got 1.5" in bad.stderr and "Traceback" not in bad.stderr


@pytest.mark.parametrize("args, message", [
    (["--episodes", "0"], "--episodes must be >= 1, got 0"),
    (["--epsilon", "-0.1"], "--epsilon must be in [0, 1], got -0.1"),
    (["--repeat-action-probability", "2"], "--repeat-action-probability must be in [0, 1], got 2.0"),
    (["--seed", "-1"], "--seed must be >= 0 (ALE's and numpy's seeds are non-negative), got -1"),
])
def test_evaluate_refuses_bad_flags_by_name(args, message, tmp_path, capsys):
    from train import evaluate

    code, out, err = call_main(evaluate.main, [tmp_path, *args], capsys)
    assert code == 2 and out == "" and err.strip().splitlines()[-1] == f"python -m train.evaluate: error: {message}"


def test_evaluate_on_ale_plays_by_the_run_s_frame_limit(full_run, capsys):
    """Real ALE gets the run's ``--max-num-frames-per-episode``, so both backends play the same
    game length and a game ALE cuts off is reported as unfinished, not as a result."""
    from train import evaluate

    out, _ = full_run
    code, stdout, err = call_main(evaluate.main, [out, "--episodes", "1", "--backend", "ale"], capsys)
    assert code == 0, err
    lines = [line for line in stdout.strip().splitlines() if not line.startswith(("A.L.E", "[Powered"))]
    assert lines[0].startswith("episode 1: score ") and lines[0].endswith("(cut off by the 500-frame limit, game unfinished)")
    assert lines[-1].endswith("over 1 episodes (ale, repeat_action_probability=0.0)")


def test_analysis_notebook_runs_on_a_tiny_run(full_run, monkeypatch):
    import nbformat
    from nbclient import NotebookClient

    out, _ = full_run
    monkeypatch.setenv("JAXPONG_RUN_DIR", str(out))
    monkeypatch.setenv("PYTHONPATH", str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    nb = nbformat.read(ROOT / "notebooks" / "analysis.ipynb", as_version=4)
    NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(ROOT / "notebooks")}}).execute()
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    assert "episodes" in text and "Q snapshots:" in text
    assert any(o.get("output_type") == "display_data" for c in nb.cells for o in c.get("outputs", []))


def test_the_average_leaves_the_training_run_unchanged(full_run, ema_run):
    """So does a polish phase that has not begun: the EMA run carries one, at a score it never reaches."""
    (plain, _), (ema, _) = full_run, ema_run
    assert "the polish phase never began" in ema_run[1].stdout
    assert (ema / "metrics.csv").read_text() == (plain / "metrics.csv").read_text()
    assert _scores(ema / "eval.csv") == _scores(plain / "eval.csv")
    _assert_same_leaves(plain / "checkpoints" / "params.npz", ema / "checkpoints" / "params.npz")
    assert not (plain / "checkpoints" / "ema.npz").exists() and not (plain / "eval_ema.csv").exists()
    with np.load(plain / "checkpoints" / "latest.npz") as a, np.load(ema / "checkpoints" / "latest.npz") as b:
        # no average, no extra state; with one, one more leaf per parameter, which a resume restores;
        # with --polish, one flag, not yet set
        averaged = [k for k in b.files if k.startswith(".ema_params")]
        assert not [k for k in a.files if k.startswith(".ema_params")] and ".polishing" not in a.files
        assert sorted(set(b.files) - set(averaged) - {".polishing"}) == sorted(a.files)
        assert len(averaged) == len([k for k in a.files if k.startswith(".params")])
        assert not bool(b[".polishing"])


def test_the_average_is_evaluated_and_saved_beside_the_parameters(ema_run):
    out, proc = ema_run
    rows = _csv(out / "eval_ema.csv")
    assert [int(r["agent_steps"]) for r in rows] == [256, 512, 768]
    for r in rows:
        assert int(r["episodes"]) == 2 and -21 <= float(r["min_score"]) <= float(r["max_score"]) <= 21
    average, online = _leaves(out / "checkpoints" / "ema.npz"), _leaves(out / "checkpoints" / "params.npz")
    assert average.keys() == online.keys()
    assert any(not np.array_equal(average[k], online[k]) for k in average)  # 320 updates, decay 0.9: it lags
    for name in average:  # a convex combination of finite parameters
        assert np.isfinite(average[name]).all(), name
    assert str(out / "checkpoints" / "ema.npz") in proc.stdout
    assert str(out / "eval_ema.csv") in proc.stdout


def test_the_evaluation_plays_the_parameters_then_their_average(ema_run, tmp_path, monkeypatch, capsys):
    """``eval.csv``'s games are played by the parameters and ``eval_ema.csv``'s by the average: a
    copy of the tiny run, resumed for one more chunk in this process, hands its end-of-run
    evaluation ``params.npz``'s leaves and then ``ema.npz``'s, as the checkpoint after it holds them."""
    import shutil

    from train import play
    from train.run import main

    out, _ = ema_run
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    handed = []
    real = play.make_player

    def recording_player(*args, **kwargs):
        player = real(*args, **kwargs)
        return lambda params, seed, *rest: handed.append(jax.device_get(params)) or player(params, seed, *rest)

    monkeypatch.setattr(play, "make_player", recording_player)
    code, _, err = call_main(main, ["--resume", copy, "--total-steps", "896", "--no-progress"], capsys)
    assert code == 0, err
    assert len(handed) == 2 and len(_csv(copy / "eval.csv")) == len(_csv(copy / "eval_ema.csv")) == 4
    for played, saved in zip(handed, ("params.npz", "ema.npz"), strict=True):
        leaves = _leaves(copy / "checkpoints" / saved)
        got = {jax.tree_util.keystr(path): leaf for path, leaf in jax.tree_util.tree_flatten_with_path({"params": played})[0]}
        assert got.keys() == leaves.keys()
        for name, leaf in got.items():
            np.testing.assert_array_equal(leaf, leaves[name], err_msg=f"{saved} {name}")
    assert any(not np.array_equal(a, b) for a, b in zip(jax.tree_util.tree_leaves(handed[0]),
                                                          jax.tree_util.tree_leaves(handed[1])))


def test_the_average_after_one_update_is_decay_old_plus_rest_new(ema_run):
    """One chunk from the EMA run's initial state moved one vector step on: its 64 vector steps end
    at vector step 64, the first with 128 agent steps (learning starts) behind it, so the chunk
    makes exactly one update, and the average must then be d * initial + (1 - d) * updated, leaf
    by leaf. The config is the run's own, so this process loads the programs that run compiled (the
    persistent cache) instead of compiling them again."""
    from train import distributed
    from train.config import from_args
    from train.loop import make_train
    from train.run import parse_args

    config = from_args(parse_args([*TINY, *EMA, "--total-steps", "768"]))
    decay = config.ema_decay
    trainer = make_train(config)
    state = jax.tree_util.tree_map(np.array, trainer.init(jax.random.PRNGKey(config.seed)))
    state = state.replace(vector_steps=np.array(1, state.vector_steps.dtype))
    initial = jax.tree_util.tree_leaves(state.params)
    for p0, ema in zip(initial, jax.tree_util.tree_leaves(state.ema_params), strict=True):
        np.testing.assert_array_equal(ema, p0)  # the average starts at the initial parameters
    state, _ = trainer.run_chunk(distributed.to_devices(state, trainer.state_shardings(state)))
    assert int(state.updates) == 1
    moved = 0
    for p0, p1, ema in zip(initial, jax.tree_util.tree_leaves(state.params), jax.tree_util.tree_leaves(state.ema_params),
                           strict=True):
        p1 = np.asarray(p1)
        np.testing.assert_allclose(np.asarray(ema), decay * p0 + (1 - decay) * p1, rtol=1e-6, atol=1e-7)
        moved += int(np.any(p0 != p1))
    assert moved > 0, "the update changed no parameter: the test would not see a wrong average"


def test_evaluate_plays_the_average_and_names_a_run_without_one(full_run, ema_run, capsys):
    from train import evaluate

    (plain, _), (ema, _) = full_run, ema_run
    code, stdout, err = call_main(evaluate.main, [ema, "--checkpoint", "ema", "--episodes", "2"], capsys)
    assert code == 0, err
    assert "over 2 episodes" in stdout
    assert [line for line in err.splitlines() if line.startswith("playing ")] == [
        f"playing {ema / 'checkpoints' / 'ema.npz'} (agent step 768)"]
    code, _, err = call_main(evaluate.main, [plain, "--checkpoint", "ema", "--episodes", "2"], capsys)
    assert code == 2
    assert f"checkpoint {plain / 'checkpoints' / 'ema.npz'} does not exist" in err
    assert "--ema-decay" in err and "Traceback" not in err


def test_evaluate_names_what_a_run_directory_holds_when_its_policy_is_missing(ema_run, tmp_path, capsys):
    """A directory kept with only its average (as ``results/pong-dqn-seed0-ema``) has no policy to
    play by default: the error names the missing file and the ``--checkpoint`` that plays what is there."""
    from train import evaluate

    out, _ = ema_run
    kept = tmp_path / "kept"
    (kept / "checkpoints").mkdir(parents=True)
    (kept / "config.json").write_text((out / "config.json").read_text())
    (kept / "checkpoints" / "ema.npz").write_bytes((out / "checkpoints" / "ema.npz").read_bytes())
    code, _, err = call_main(evaluate.main, [kept], capsys)
    assert code == 2
    assert err.strip() == (f"error: checkpoint {kept / 'checkpoints' / 'params.npz'} does not exist (nor does best.npz, "
                           "the policy of a run that made an evaluation; the run directory holds ema.npz (--checkpoint ema))")
    (kept / "checkpoints" / "ema.npz").unlink()
    code, _, err = call_main(evaluate.main, [kept, "--checkpoint", "best"], capsys)
    assert code == 2 and err.strip().endswith("best.npz does not exist (the run directory holds no checkpoint)")
