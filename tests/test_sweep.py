"""``train.sweep``: configs x seeds as ordinary run directories, one table of time to the target."""

import csv
import json
import subprocess
import sys

from tiny_runs import ROOT, TINY, call_main, subprocess_env as _env


def test_sweep_runs_configs_by_seeds_and_tables_the_time_to_the_target(tmp_path, capsys):
    out = tmp_path / "sweep"
    tiny = [a for i, a in enumerate(TINY) if "--seed" not in TINY[max(i - 1, 0) : i + 1]]  # the sweep sets the seed
    # --eval-every past --total-steps: the one evaluation is the one every run makes at its end. The
    # config's flag is one the jitted programs do not read, so the runs share the tiny run's compiles.
    common = ["--", *tiny, "--total-steps", "128", "--eval-every", "256", "--gif-frames", "0", "--no-progress"]
    cmd = [sys.executable, "-m", "train.sweep", "--out", str(out), "--seeds", "0", "1", "--target", "-21",
           "--config", "a=--devices 1", *common]
    proc = subprocess.run(cmd, cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr
    with open(out / "sweep.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [(r["config"], r["seed"], r["status"]) for r in rows] == [("a", "0", "done"), ("a", "1", "done")]
    for r in rows:
        run = out / "a" / f"seed{r['seed']}"
        config = json.loads((run / "config.json").read_text())
        assert config["seed"] == int(r["seed"]) and config["devices"] == 1
        with open(run / "eval.csv", newline="") as f:
            first = next(csv.DictReader(f))
        # Every score is >= -21: the first evaluation reaches the target.
        assert int(r["agent_steps_to_target"]) == int(first["agent_steps"]) == 128
        assert float(r["minutes_to_target"]) == float(first["minutes"])
    assert "| a | 2 | 2 of 2 |" in (out / "sweep.md").read_text()
    assert (out / "a" / "curves.png").stat().st_size > 1000
    # Again, and refused input, in this process (nothing left to run: no Python start to pay for).
    from train import sweep

    code, _, err = call_main(sweep.main, cmd[3:], capsys)
    assert code == 0 and err.count("done, not run again") == 2
    code, _, err = call_main(sweep.main, ["--out", out, "--config", "b=--seed 3"], capsys)
    assert code != 0 and "--seed is set by the sweep" in err and "Traceback" not in err
    # ... and through the real entry point, python -m train.sweep
    bad = subprocess.run([sys.executable, "-m", "train.sweep", "--out", str(out), "--", "--seed", "3"],
                         cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "--seed is set by the sweep" in bad.stderr and "Traceback" not in bad.stderr


def test_a_sweep_out_that_is_a_file_or_under_one_is_refused_by_name(tmp_path, capsys):
    from train import sweep

    a_file = tmp_path / "a_file"
    a_file.write_text("mine")
    for out, message in [
        (a_file, f"error: --out {a_file} is a file, not a directory; pick another path"),
        (a_file / "sweep", f"error: --out {a_file / 'sweep'}: cannot create the directory (Not a directory)"),
    ]:
        code, _, err = call_main(sweep.main, ["--out", out, "--config", "a=--devices 1"], capsys)
        assert (code, err.strip()) == (1, message)
    assert a_file.read_text() == "mine"


def test_a_sweep_whose_run_fails_says_so_and_exits_non_zero(tmp_path, capfd):
    """A run that train.run refuses stops the sweep: the table of what ran is still written, and
    the exit status is not 0, so a script that chains sweeps sees it."""
    from train import sweep

    out = tmp_path / "sweep"
    code, stdout, err = call_main(sweep.main, ["--out", out, "--seeds", "0", "--config", "a=--num-envs 0"], capfd)
    assert code == 1
    assert "error: invalid --num-envs 0: must be >= 1" in err  # train.run's own line
    assert "[sweep] a/seed0 failed (exit 2); the table has what ran" in err
    assert "[sweep] stopped at the failed run above" in err
    assert (out / "sweep.md").is_file() and "| a | 0 | - |" in (out / "sweep.md").read_text()
    assert "curves:" not in stdout  # no run has an evaluation to draw
