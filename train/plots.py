"""The paper's figures from a run's ``metrics.csv``, and a GIF of the greedy agent playing.

Figures: ``mean_q.png`` (mean over each episode of max_a Q), ``delta_mean_q.png`` (its change
between consecutive episodes), ``max_q.png`` (episode max of max_a Q) and ``rewards.png`` (shaped
return and raw game score per episode), each with a moving average over 10 episodes; and, from
``eval.csv``, ``eval_score.png``: the greedy evaluations' mean score (min..max band) against agent
steps and against wall-clock minutes, with the +18 line. Over seeds (``train.sweep``),
``draw_seeds``: every seed's greedy evaluations, their mean and min..max range across seeds.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

WINDOW = 10


def _moving_average(y: np.ndarray, window: int = WINDOW) -> np.ndarray:
    if len(y) == 0:
        return y
    c = np.cumsum(np.insert(np.nan_to_num(y), 0, 0.0))
    n = np.minimum(np.arange(1, len(y) + 1), window)
    return (c[1:] - c[np.maximum(np.arange(1, len(y) + 1) - window, 0)]) / n


def _figure(x, series, title, ylabel, path):
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=110)
    for label, y, colour in series:
        ax.plot(x, y, color=colour, alpha=0.35, linewidth=1, label=label)
        ax.plot(x, _moving_average(y), color=colour, linewidth=2, label=f"{label} ({WINDOW}-episode mean)")
    ax.set_title(title)
    ax.set_xlabel("episode")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def draw_figures(rows: list[dict], directory: Path) -> list[Path]:
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    ep = np.array([r["episode"] for r in rows])
    col = {k: np.array([r[k] for r in rows], dtype=float) for k in ("mean_q", "max_q", "total_reward", "score")}
    paths = [directory / n for n in ("mean_q.png", "delta_mean_q.png", "max_q.png", "rewards.png")]
    _figure(ep, [("mean Q", col["mean_q"], "tab:blue")], "Mean Q per episode (mean over steps of max_a Q)", "mean Q", paths[0])
    delta = np.diff(col["mean_q"], prepend=np.nan) if len(ep) else col["mean_q"]
    _figure(ep, [("change in mean Q", delta, "tab:purple")], "Change in mean Q between consecutive episodes", "Δ mean Q", paths[1])
    _figure(ep, [("max Q", col["max_q"], "tab:red")], "Max Q per episode", "max Q", paths[2])
    fig, ax1 = plt.subplots(figsize=(8, 4.5), dpi=110)
    ax1.plot(ep, col["total_reward"], color="tab:green", alpha=0.35, linewidth=1)
    ax1.plot(ep, _moving_average(col["total_reward"]), color="tab:green", linewidth=2, label="shaped return")
    ax1.set_xlabel("episode")
    ax1.set_ylabel("shaped return", color="tab:green")
    ax2 = ax1.twinx()
    ax2.plot(ep, col["score"], color="tab:orange", alpha=0.35, linewidth=1)
    ax2.plot(ep, _moving_average(col["score"]), color="tab:orange", linewidth=2, label="raw score")
    ax2.set_ylabel("raw game score (agent - opponent)", color="tab:orange")
    ax2.set_ylim(-22, 22)
    ax1.set_title(f"Reward per episode ({WINDOW}-episode means in bold)")
    ax1.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(paths[3])
    plt.close(fig)
    return paths


def draw_eval(rows: list[dict], directory: Path) -> Path:
    """``eval_score.png`` from ``eval.csv`` rows (at least one)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    col = {k: np.array([r[k] for r in rows], dtype=float) for k in ("agent_steps", "minutes", "mean_score", "min_score", "max_score")}
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), dpi=110, sharey=True)
    for ax, (key, label) in zip(axes, (("agent_steps", "agent steps (millions)"), ("minutes", "wall-clock minutes (compiles included)"))):
        x = col[key] / (1e6 if key == "agent_steps" else 1.0)
        ax.fill_between(x, col["min_score"], col["max_score"], color="tab:orange", alpha=0.2, label="min..max")
        ax.plot(x, col["mean_score"], "o-", color="tab:orange", linewidth=2, label=f"mean of {int(rows[0]['episodes'])} greedy games")
        ax.axhline(18, color="grey", linestyle="--", linewidth=1, label="+18")
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("raw game score (agent - opponent)")
    axes[0].set_ylim(-22, 22)
    axes[0].legend(loc="lower right", fontsize=8)
    fig.suptitle("Greedy evaluation during training (jaxpong)")
    fig.tight_layout()
    path = directory / "eval_score.png"
    fig.savefig(path)
    plt.close(fig)
    return path


def draw_seeds(evals: dict[int, list[dict]], path: Path, title: str, target: float = 18.0) -> Path:
    """One config's seeds: each seed's greedy mean score to its last evaluation (thin), and the mean
    over seeds (bold) and their min..max range up to the last evaluation all seeds have, against
    agent steps and against minutes (a seed's evaluations fall at the same agent steps; its minutes
    are its own, so the minutes panel puts the mean and range at the seeds' mean minutes). Seeds
    stopped at different steps (at their first +18, say) keep their whole curves."""
    evals = {seed: rows for seed, rows in evals.items() if rows}
    if not evals:
        raise ValueError("no seed has an evaluation to draw")
    n = min(len(rows) for rows in evals.values())
    col = {k: np.array([[r[k] for r in rows[:n]] for rows in evals.values()], dtype=float)
           for k in ("agent_steps", "minutes", "mean_score")}
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), dpi=110, sharey=True)
    for ax, (key, label) in zip(axes, (("agent_steps", "agent steps (millions)"), ("minutes", "wall-clock minutes (compiles included)"))):
        scale = 1e6 if key == "agent_steps" else 1.0
        for seed, rows in evals.items():
            ax.plot([r[key] / scale for r in rows], [r["mean_score"] for r in rows], linewidth=1, alpha=0.6, label=f"seed {seed}")
        centre = (col[key] / scale).mean(axis=0)  # over the steps all seeds have
        ax.fill_between(centre, col["mean_score"].min(axis=0), col["mean_score"].max(axis=0), color="black", alpha=0.12,
                        label="range over seeds")
        ax.plot(centre, col["mean_score"].mean(axis=0), "o-", color="black", linewidth=2, label=f"mean of {len(evals)} seeds")
        ax.axhline(target, color="grey", linestyle="--", linewidth=1, label=f"{target:+g}")
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("greedy mean score (10 games, jaxpong)")
    axes[0].set_ylim(-22, 22)
    axes[0].legend(loc="lower right", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def write_gif(frames: np.ndarray, path: Path, fps: int = 15) -> Path:
    """``frames`` uint8 (T, 210, 160, 3) to an animated GIF (one frame per agent step)."""
    from PIL import Image

    images = [Image.fromarray(f) for f in frames]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0, optimize=True)
    return path
