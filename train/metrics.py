"""Per-episode metrics and Q-value snapshots, turned from a chunk's per-step outputs into files.

``metrics.csv`` has one row per finished episode and is rewritten atomically after every chunk, so
it always parses (no partial rows) and a resumed run can cut it back to its checkpoint. Q snapshots
(the paper's Q-tables) are the Q-values of every action on a fixed probe set of observations, taken
when each episode ends, stored as float16 in one compressed ``.npz`` per chunk.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from train.checkpoint import atomic_write

COLUMNS = ("episode", "env_steps", "total_reward", "score", "length", "mean_q", "max_q", "epsilon", "loss")
INT_COLUMNS = ("episode", "env_steps", "length")
# eval.csv: one row per greedy evaluation during training; ``minutes`` is the run's wall clock
# since its first start (compiles included, resumes added up), the x-axis of score-versus-minutes.
EVAL_COLUMNS = ("agent_steps", "minutes", "episodes", "mean_score", "std_score", "min_score", "max_score")
EVAL_INT_COLUMNS = ("agent_steps", "episodes")


def episodes_from_outputs(outputs: dict, first_episode: int, agent_steps_before: int):
    """Rows (dicts) and probe Q-values (E, P, A) for every episode finished in a chunk, in the
    order they finished (step, then env index)."""
    done = np.asarray(outputs["done"])  # (T, N)
    num_envs = done.shape[1]
    steps, envs = np.nonzero(done)
    columns = {k: np.asarray(outputs[k]) for k in ("total_reward", "score", "length", "mean_q", "max_q", "epsilon", "loss")}
    probe = np.asarray(outputs["probe_q"])  # (T, P, A)
    rows = []
    for i, (t, e) in enumerate(zip(steps, envs)):
        row = {"episode": first_episode + i, "env_steps": agent_steps_before + (int(t) + 1) * num_envs}
        for k, v in columns.items():
            row[k] = int(v[t, e]) if k == "length" else float(v[t, e])
        rows.append(row)
    return rows, probe[steps].astype(np.float16)


def _format(value) -> str:
    if isinstance(value, float):
        return "nan" if math.isnan(value) else repr(round(value, 6))
    return str(value)


class MetricsFile:
    """A CSV log (``metrics.csv`` by default) held in memory and rewritten atomically on every ``append``."""

    def __init__(self, path: Path, columns=COLUMNS, int_columns=INT_COLUMNS, writable: bool = True):
        self.path = Path(path)
        self.writable = writable  # False: rows are kept in memory only (processes other than the writer)
        self.columns, self.int_columns = tuple(columns), tuple(int_columns)
        self.rows: list[dict] = []
        if self.path.exists():
            with open(self.path, newline="") as f:
                reader = csv.DictReader(f)
                if tuple(reader.fieldnames or ()) != self.columns:
                    raise ValueError(f"{self.path} is not a jaxpong log with columns {self.columns} (it has {reader.fieldnames})")
                for r in reader:
                    self.rows.append({k: (int(r[k]) if k in self.int_columns else float(r[k])) for k in self.columns})

    def truncate(self, episodes: int) -> None:
        """Keep the first ``episodes`` rows (those before a checkpoint being resumed)."""
        self.rows = self.rows[:episodes]
        self._write()

    def append(self, rows: list[dict]) -> None:
        self.rows.extend(rows)
        self._write()

    def _write(self) -> None:
        if not self.writable:
            return
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(self.columns)
        for r in self.rows:
            writer.writerow([_format(r[k]) for k in self.columns])
        atomic_write(self.path, lambda f: f.write(buf.getvalue().encode()))


def save_probe_obs(directory: Path, probe_obs) -> None:
    atomic_write(Path(directory) / "probe_obs.npz", lambda f: np.savez_compressed(f, obs=np.asarray(probe_obs)))


def save_q_snapshots(directory: Path, first_episode: int, q: np.ndarray) -> None:
    if len(q) == 0:
        return
    last = first_episode + len(q) - 1
    episodes = np.arange(first_episode, last + 1, dtype=np.int32)
    path = Path(directory) / f"q_{first_episode:07d}-{last:07d}.npz"
    atomic_write(path, lambda f: np.savez_compressed(f, episodes=episodes, q=q))


def drop_q_snapshots_from(directory: Path, episode: int) -> None:
    """Delete snapshot files of episodes >= ``episode`` (written after the checkpoint resumed)."""
    for path in Path(directory).glob("q_*.npz"):
        first = int(path.stem[2:].split("-")[0])
        if first >= episode:
            path.unlink()


def load_q_snapshots(directory: Path):
    """(episodes (E,), q (E, P, A) float16) of a run, in episode order."""
    files = sorted(Path(directory).glob("q_*.npz"))
    if not files:
        return np.zeros(0, np.int32), np.zeros((0, 0, 0), np.float16)
    eps, qs = [], []
    for path in files:
        with np.load(path) as data:
            eps.append(data["episodes"])
            qs.append(data["q"])
    return np.concatenate(eps), np.concatenate(qs)
