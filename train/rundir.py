"""The layout of a run directory: where each record lives, and which parameters are its policy.

Training (``train.run``) and playing (``train.evaluate``) both read it here, so that the file a
run hands over as its policy is chosen by one rule."""

from __future__ import annotations

import dataclasses
from pathlib import Path


@dataclasses.dataclass(frozen=True)
class Paths:
    """Where a run directory keeps each of its records, so that no two places spell a name."""

    root: Path
    config: Path
    metrics: Path
    evals: Path
    ema_evals: Path
    snapshots: Path
    plots: Path
    latest: Path
    best: Path
    params: Path
    ema: Path

    @classmethod
    def of(cls, root: Path) -> "Paths":
        root = Path(root)
        ckpt = root / "checkpoints"
        return cls(root=root, config=root / "config.json", metrics=root / "metrics.csv", evals=root / "eval.csv",
                   ema_evals=root / "eval_ema.csv", snapshots=root / "q_snapshots", plots=root / "plots",
                   latest=ckpt / "latest.npz", best=ckpt / "best.npz", params=ckpt / "params.npz", ema=ckpt / "ema.npz")

    @property
    def policy(self) -> Path:
        """The parameters the run hands over: its best greedy evaluation's (``best.npz``), or the last
        (``params.npz``) where it made no evaluation. In deterministic Pong the last parameters of
        seeds 0-2 scored +16.8, -8.4 and +3.7 greedy on real ALE, their best evaluations' +20.3 to
        +21.0 (README, "Results on a 2-core CPU")."""
        return self.best if self.best.is_file() else self.params


def make_out_dir(path: Path, flag: str = "--out") -> None:
    """Creates the output directory ``path`` and its parents, or raises a ValueError that names
    ``flag``, the path and what is in the way: a file, or a parent that cannot be made."""
    if path.exists() and not path.is_dir():
        raise ValueError(f"{flag} {path} is a file, not a directory; pick another path")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"{flag} {path}: cannot create the directory ({e.strerror})") from None
