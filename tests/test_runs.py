"""Whole ``train.run`` runs, tiny: artifacts, resume, kills, NaN, bad input, broken files,
``train.evaluate`` and the notebook on the run's outputs."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from tiny_runs import ROOT, TINY, read_csv as _csv, subprocess_env as _env, train as _train


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "full"
    proc = _train(*TINY, "--total-steps", "768", "--out", str(out))
    return out, proc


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


def test_a_sigkilled_run_resumes_to_the_uninterrupted_run(full_run, tmp_path):
    """Killed at a random point after a checkpoint, resumed, the run must equal the fixture's
    uninterrupted one (also the determinism test: two runs of one seed are compared)."""
    out, _ = full_run
    killed = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "train.run", "--no-progress", *TINY, "--total-steps", "100000",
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

    def scores(path):  # every column but the wall clock
        return [{k: v for k, v in r.items() if k != "minutes"} for r in _csv(path / "eval.csv")]

    assert scores(killed) == scores(out)  # evaluations every 256 steps; none written twice
    from train.metrics import load_q_snapshots

    np.testing.assert_array_equal(load_q_snapshots(killed / "q_snapshots")[1], load_q_snapshots(out / "q_snapshots")[1])
    with np.load(killed / "checkpoints" / "params.npz") as a, np.load(out / "checkpoints" / "params.npz") as b:
        for name in a.files:
            if name != "__meta__":
                np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def test_a_resumed_run_evaluates_at_the_uninterrupted_run_s_steps(tmp_path):
    """Chunk ends off the ``--eval-every`` grid (128-step chunks, an evaluation every 300 steps): a
    run killed between two evaluations and resumed must evaluate where the uninterrupted run does.
    (Rounding the resumed step 512 down to 300 moved the next evaluation from 768 to 640; the tiny
    runs above evaluate every 2 chunks, where both rules agree.) The run loop's own pieces:
    ``RunRecord`` restored from a checkpoint's meta, and ``evaluation_due``."""
    from train.config import Config
    from train.run import Paths, RunRecord, evaluation_due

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


def test_nan_loss_stops_with_a_clear_message_and_keeps_the_last_good_checkpoint(tmp_path):
    out = tmp_path / "nan"
    proc = _train(*TINY, "--total-steps", "2048", "--learning-rate", "1e30", "--out", str(out), check=False)
    assert proc.returncode == 2
    assert "loss became NaN" in proc.stderr and "Traceback" not in proc.stderr
    from train import checkpoint

    meta = checkpoint.load_meta(out / "checkpoints" / "latest.npz")
    assert meta["agent_steps"] <= 256  # written before the updates (learning starts at 128)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--num-envs", "0"], "invalid --num-envs 0"),
        (["--env", "Pong-v4"], "invalid --env 'Pong-v4'"),
        (["--gamma", "1.5"], "invalid --gamma 1.5"),
        (["--lr-decay-start", "500", "--lr-decay-end", "100"], "invalid --lr-decay-end 100: must be >= --lr-decay-start 500"),
        (["--resume", "/nonexistent/run"], "no config.json"),
    ],
)
def test_bad_input_gives_one_clear_line(args, message, tmp_path):
    proc = _train(*args, "--out", str(tmp_path / "x"), check=False)
    assert proc.returncode == 2 and message in proc.stderr and "Traceback" not in proc.stderr


def test_corrupt_checkpoint_gives_one_clear_line(full_run, tmp_path):
    out, _ = full_run
    broken = tmp_path / "broken"
    (broken / "checkpoints").mkdir(parents=True)
    (broken / "config.json").write_text((out / "config.json").read_text())
    (broken / "metrics.csv").write_text((out / "metrics.csv").read_text())
    (broken / "checkpoints" / "latest.npz").write_bytes(b"not a checkpoint")
    proc = _train("--resume", str(broken), check=False)
    assert proc.returncode == 2 and "corrupt" in proc.stderr and "Traceback" not in proc.stderr
    ev = subprocess.run([sys.executable, "-m", "train.evaluate", str(broken / "checkpoints" / "latest.npz")],
                        cwd=ROOT, env=_env(), capture_output=True, text=True)
    assert ev.returncode == 2 and "corrupt" in ev.stderr and "Traceback" not in ev.stderr


@pytest.mark.parametrize("text, message", [
    ('{"seed": 1\n"num_envs": 2}', "is not valid JSON (Expecting ',' delimiter at line 2 column 1)"),
    ('[1, 2]', "is not a training config: expected a JSON object of fields, got list"),
    ('{"sede": 1}', "is not a training config: unknown config field 'sede'"),
])
def test_a_broken_config_json_is_named_by_evaluate_and_resume(text, message, tmp_path):
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "config.json").write_text(text)
    (run / "checkpoints" / "params.npz").write_bytes(b"")
    ev = subprocess.run([sys.executable, "-m", "train.evaluate", str(run)], cwd=ROOT, env=_env(),
                        capture_output=True, text=True, timeout=300)
    assert ev.returncode == 2 and "Traceback" not in ev.stderr
    assert ev.stderr.strip() == f"error: {run / 'config.json'} {message}"
    proc = _train("--resume", str(run), check=False)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert f"--resume {run}: {run / 'config.json'} {message}" in proc.stderr


def test_evaluate_prints_scores_and_the_mean_line(full_run):
    out, _ = full_run
    ev = subprocess.run([sys.executable, "-m", "train.evaluate", str(out), "--episodes", "2"],
                        cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=600)
    assert ev.returncode == 0, ev.stderr
    lines = ev.stdout.strip().splitlines()
    assert lines[0].startswith("episode 1: score ") and lines[-1].startswith("mean score: ")
    assert lines[-1].endswith("over 2 episodes (jaxpong)")
    # 500-frame games (TINY) end long before anyone reaches 21: every one is reported as cut off.
    assert all(line.endswith("(cut off by the 500-frame limit, game unfinished)") for line in lines[:2])
    assert lines[2] == "2 of 2 games were cut off by the 500-frame limit before either side reached 21"


def test_evaluate_reports_each_epsilon_beside_greedy(full_run):
    out, _ = full_run
    ev = subprocess.run([sys.executable, "-m", "train.evaluate", str(out), "--episodes", "2", "--epsilon", "0", "0.5"],
                        cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=600)
    assert ev.returncode == 0, ev.stderr
    lines = ev.stdout.strip().splitlines()
    assert lines[0] == "# epsilon 0 (greedy)" and lines.count("# epsilon 0.5") == 1
    means = [line for line in lines if line.startswith("mean score: ")]
    assert [m.split("(")[-1] for m in means] == ["jaxpong, greedy)", "jaxpong, epsilon 0.5)"]
    bad = subprocess.run([sys.executable, "-m", "train.evaluate", str(out), "--epsilon", "0", "1.5"],
                         cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=600)
    assert bad.returncode == 2 and "--epsilon must be in [0, 1], got 1.5" in bad.stderr


def test_evaluate_on_ale_plays_by_the_run_s_frame_limit(full_run):
    """Real ALE gets the run's ``--max-num-frames-per-episode``, so both backends play the same
    game length and a game ALE cuts off is reported as unfinished, not as a result."""
    out, _ = full_run
    ev = subprocess.run([sys.executable, "-m", "train.evaluate", str(out), "--episodes", "1", "--backend", "ale"],
                        cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=600)
    assert ev.returncode == 0, ev.stderr
    lines = [line for line in ev.stdout.strip().splitlines() if not line.startswith(("A.L.E", "[Powered"))]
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
