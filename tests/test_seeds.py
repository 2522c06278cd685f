"""``train.seeds``: the table and figure over published run directories, each seed read from its config."""

import subprocess
import sys

import pytest

from tiny_runs import ROOT, subprocess_env
from train import seeds
from train.config import Config

HEADER = "agent_steps,minutes,episodes,mean_score,std_score,min_score,max_score\n"


def _evals(scores_by_minute):
    return HEADER + "".join(f"{50_000 * (i + 1)},{minutes},10,{score},0.0,{score},{score}\n"
                            for i, (minutes, score) in enumerate(scores_by_minute))


def _run_dir(root, name, seed, scores_by_minute, total_steps=150_000, ema_by_minute=None):
    run = root / name
    run.mkdir()
    ema_decay = 0.0 if ema_by_minute is None else 0.9998
    (run / "config.json").write_text(Config(seed=seed, total_steps=total_steps, ema_decay=ema_decay).to_json())
    (run / "eval.csv").write_text(_evals(scores_by_minute))
    if ema_by_minute is not None:
        (run / "eval_ema.csv").write_text(_evals(ema_by_minute))
    return run


def test_seeds_tables_each_run_under_the_seed_its_config_names_and_draws_them(tmp_path, capsys):
    # Named out of seed order, and the names say nothing of the seed: the seed comes from config.json.
    a = _run_dir(tmp_path, "first", 2, [(5.0, -21.0), (11.5, 18.0), (17.0, 20.0)])
    b = _run_dir(tmp_path, "second", 0, [(6.0, -21.0), (12.0, 3.0), (18.5, 19.0)])
    # Seed 1 stopped short of its total steps: published without a resumable checkpoint, it is not done.
    c = _run_dir(tmp_path, "third", 1, [(5.5, -20.0), (11.0, 2.0), (16.5, -4.0)], total_steps=400_000)
    figure = tmp_path / "figs" / "seeds.png"
    assert seeds.main([str(a), str(b), str(c), "--figure", str(figure), "--label", "defaults"]) == 0
    out = capsys.readouterr().out
    # seed 2 reaches +18 at its second evaluation (100,000 steps, 11.5 min), seed 0 at its third
    # (150,000, 18.5 min), seed 1 never: the median of {11.5, 18.5, never} is 18.5. Seeds 0 and 2
    # evaluated at their last step, 150,000: done.
    assert "| defaults | 2 | 11.5 | 100,000 | 20.0 | 20.0 | 150,000 | 17.0 | done |" in out
    assert "| defaults | 0 | 18.5 | 150,000 | 19.0 | 19.0 | 150,000 | 18.5 | done |" in out
    assert "| defaults | 1 | - | - | -4.0 | 2.0 | 150,000 | 16.5 | new |" in out
    assert "| defaults | 3 | 2 of 3 | 18.5 |" in out
    assert figure.stat().st_size > 1000 and f"figure: {figure}" in out


def test_seeds_tables_the_moving_average_from_eval_ema_csv_when_asked(tmp_path, capsys):
    # The online parameters reach +18 at the second evaluation, the average only at the third, with other scores.
    a = _run_dir(tmp_path, "a", 0, [(5.0, -21.0), (11.0, 18.5), (17.0, 4.0)],
                 ema_by_minute=[(5.0, -21.0), (11.0, 2.0), (17.0, 21.0)])
    assert seeds.main([str(a)]) == 0
    assert "| runs | 0 | 11.0 | 100,000 | 4.0 | 18.5 | 150,000 | 17.0 | done |" in capsys.readouterr().out
    figure = tmp_path / "ema.png"
    assert seeds.main([str(a), "--parameters", "ema", "--figure", str(figure)]) == 0
    out = capsys.readouterr().out
    assert "| runs | 0 | 17.0 | 150,000 | 21.0 | 21.0 | 150,000 | 17.0 | done |" in out
    assert figure.stat().st_size > 1000
    # A run made without the average has nothing to read, and says why.
    b = _run_dir(tmp_path, "b", 1, [(5.0, -21.0)])
    assert seeds.main([str(a), str(b), "--parameters", "ema"]) == 2
    assert f"{b} has no eval_ema.csv: it was run without --ema-decay" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        seeds.main([str(a), "--parameters", "target"])
    assert "invalid choice: 'target'" in capsys.readouterr().err


def test_seeds_refuses_two_runs_of_one_seed_and_directories_that_are_not_runs(tmp_path, capsys):
    a = _run_dir(tmp_path, "a", 0, [(5.0, -21.0)])
    b = _run_dir(tmp_path, "b", 0, [(5.0, -20.0)])
    assert seeds.main([str(a), str(b)]) == 2
    assert f"{a} and {b} are both seed 0" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert seeds.main([str(a), str(empty)]) == 2
    assert f"{empty} is not a run directory: it has no config.json" in capsys.readouterr().err
    (b / "eval.csv").unlink()
    assert seeds.main([str(b)]) == 2
    assert f"{b} has no eval.csv" in capsys.readouterr().err
    (a / "config.json").write_text('{"seed": 0\n"num_envs": 8}')
    assert seeds.main([str(a)]) == 2
    assert f"{a / 'config.json'} is not valid JSON" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        seeds.main([str(a), "--figure", str(tmp_path / "seeds.pdf")])
    assert "must name a .png file" in capsys.readouterr().err
    # Runs of two configs are not seeds of one: refused, naming what differs; what the learner never
    # reads (how long a run went, how often it evaluated) may differ.
    base, other = _run_dir(tmp_path, "base", 4, [(5.0, -21.0)]), _run_dir(tmp_path, "other", 5, [(5.0, -21.0)])
    (other / "config.json").write_text(Config(seed=5, total_steps=150_000, learning_rate=1e-4, dueling=False).to_json())
    assert seeds.main([str(base), str(other)]) == 2
    assert capsys.readouterr().err == (f"error: {base} and {other} differ in more than the seed (learning_rate 0.00025 "
                                       f"against 0.0001, dueling True against False): give runs of one config "
                                       f"(train.sweep tables several configs)\n")
    longer = _run_dir(tmp_path, "longer", 6, [(5.0, -21.0)], total_steps=400_000)
    (longer / "config.json").write_text(Config(seed=6, total_steps=400_000, eval_every=100_000, ema_decay=0.9).to_json())
    assert seeds.main([str(base), str(longer)]) == 0
    capsys.readouterr()
    # A figure that cannot be written is refused before the table is printed.
    c, a_file = _run_dir(tmp_path, "c", 1, [(5.0, -21.0)]), tmp_path / "a_file"
    a_file.write_text("mine")
    assert seeds.main([str(c), "--figure", str(a_file / "seeds.png")]) == 2
    printed = capsys.readouterr()
    assert printed.out == ""
    assert printed.err == f"error: --figure {a_file / 'seeds.png'}: {a_file} is a file, not a directory\n"
    assert seeds.main([str(c), "--figure", str(a_file / "x" / "seeds.png")]) == 2
    assert capsys.readouterr().err == (f"error: --figure {a_file / 'x' / 'seeds.png'}: cannot create its directory "
                                       f"{a_file / 'x'} (Not a directory)\n")
    (tmp_path / "folder.png").mkdir()
    assert seeds.main([str(c), "--figure", str(tmp_path / "folder.png")]) == 2
    assert capsys.readouterr().err == f"error: --figure {tmp_path / 'folder.png'} is a directory; name a .png file\n"
    assert a_file.read_text() == "mine"


def test_seeds_cli_error_is_one_line_without_a_traceback(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "train.seeds", str(tmp_path / "missing")], cwd=ROOT,
                          env=subprocess_env(), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    assert "missing is not a run directory" in proc.stderr and "Traceback" not in proc.stderr


def test_the_figure_draws_each_seed_to_its_last_evaluation_and_the_mean_over_the_shared_steps(tmp_path, monkeypatch):
    """Runs stopped at their first +18 end at different steps: each seed's curve keeps its later
    evaluations, and only the mean and range stop at the last step every seed has."""
    from matplotlib.axes import Axes

    from train import plots

    drawn = []
    plot = Axes.plot

    def record(self, *args, **kwargs):
        drawn.append((kwargs.get("label"), list(args[0]), list(args[1])))
        return plot(self, *args, **kwargs)

    monkeypatch.setattr(Axes, "plot", record)
    short = [{"agent_steps": 50_000 * (i + 1), "minutes": 3.0 * (i + 1), "mean_score": s} for i, s in enumerate([-21.0, 19.0])]
    long = [{"agent_steps": 50_000 * (i + 1), "minutes": 3.5 * (i + 1), "mean_score": s} for i, s in enumerate([-21.0, 5.0, 18.5])]
    plots.draw_seeds({0: short, 2: long}, tmp_path / "seeds.png", "two seeds")
    by_label = {}
    for label, xs, ys in drawn:
        by_label.setdefault(label, []).append((xs, ys))
    assert by_label["seed 2"][0] == ([0.05, 0.1, 0.15], [-21.0, 5.0, 18.5])  # to its own last evaluation
    assert by_label["seed 2"][1] == ([3.5, 7.0, 10.5], [-21.0, 5.0, 18.5])  # and in minutes
    assert by_label["seed 0"][0] == ([0.05, 0.1], [-21.0, 19.0])
    mean_steps, mean_scores = by_label["mean of 2 seeds"][0]
    assert list(mean_steps) == [0.05, 0.1] and list(mean_scores) == [-21.0, 12.0]  # over the shared steps
    assert (tmp_path / "seeds.png").stat().st_size > 1000
