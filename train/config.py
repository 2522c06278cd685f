"""Every hyperparameter of a training run, with defaults; each field is a CLI flag of ``train.run``.

Fields that change array shapes (env count, buffer size, batch size, chunk length, network options)
are static for the jitted loop; a change of them needs a recompile, which ``make_train`` does.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from dataclasses import dataclass, field, fields
from pathlib import Path

from jaxpong.state import ALE_MAX_FRAMES_PER_EPISODE


def _f(default, help: str, **kw):
    return field(default=default, metadata={"help": help, **kw})


@dataclass(frozen=True)
class Config:
    # Run
    env: str = _f("PongDQN-v0", "jaxpong.make id to train on")
    max_num_frames_per_episode: int = _f(ALE_MAX_FRAMES_PER_EPISODE, "emulator frames per episode before truncation (ALE's cap)")
    repeat_action_probability: float = _f(0.0, "sticky actions: the chance that each emulated frame repeats the previous frame's action (ALE/Pong-v5: 0.25)")
    num_envs: int = _f(8, "parallel environments (vmapped)")
    total_steps: int = _f(1_200_000, "agent steps to train for, summed over all envs")
    seed: int = _f(0, "PRNG seed of the whole run")
    devices: int = _f(0, "devices to split envs, replay and batch across (0 = all; with jax.distributed, all processes' devices)")
    chunk_steps: int = _f(512, "vector-env steps per jitted lax.scan chunk (host is visited between chunks)")
    checkpoint_every: int = _f(100_000, "agent steps between checkpoints")
    # Replay
    buffer_size: int = _f(100_000, "replay capacity in transitions (each frame stored once)")
    learning_starts: int = _f(10_000, "agent steps of experience before the first update")
    batch_size: int = _f(64, "transitions per update")
    train_every: int = _f(2, "vector-env steps between updates (2 with 8 envs = one update per 16 transitions)")
    # Learning
    learning_rate: float = _f(2.5e-4, "Adam learning rate")
    learning_rate_final: float = _f(1e-5, "Adam learning rate from --lr-decay-end on (= --learning-rate: constant)")
    lr_decay_start: int = _f(600_000, "agent step at which the learning rate starts to fall linearly")
    lr_decay_end: int = _f(1_200_000, "agent step at which the learning rate reaches --learning-rate-final")
    adam_eps: float = _f(1.5e-4, "Adam epsilon")
    max_grad_norm: float = _f(10.0, "gradient clipping by global norm")
    gamma: float = _f(0.99, "discount")
    n_step: int = _f(3, "n-step returns (1 = plain DQN)")
    double_dqn: bool = _f(True, "Double DQN targets")
    dueling: bool = _f(True, "dueling head (Wang et al. 2016); false = the Nature DQN's single stream")
    target_update_every: int = _f(500, "updates between hard target-network copies")
    ema_decay: float = _f(0.0, "keeps an exponential moving average of the online parameters, ema <- decay*ema + (1-decay)*params after every update, for evaluation only (the learner never reads it); every greedy evaluation also plays it (eval_ema.csv) and checkpoints/ema.npz holds it; 0 = none")
    huber_delta: float = _f(1.0, "Huber loss threshold")
    advantage_learning: float = _f(0.0, "alpha of advantage learning (Bellemare et al. 2016): each target minus alpha * (max_b Q_target(s, b) - Q_target(s, a)), which widens the gaps between the greedy action's value and the others' by 1 / (1 - alpha); 0 = the Bellman targets")
    reward_scale: float = _f(0.01, "multiplies the (shaped) reward before learning (75 -> 0.75)")
    # Reward shaping (PongDQN-v0's RewardShaping), off by default: the learner sees points only
    # (+75 / -75, scaled to +-0.75). The paper's bonuses are flags (--reward-aligned 15 --reward-hit
    # 30). Its aligned bonus, +15 per step, outweighs a point about 6x over a ball's approach (~30
    # steps), so an endless rally pays more than winning it; the hit bonus, +30 a return, makes three
    # returns outweigh a lost point. With the dueling head, points only reached greedy +18 on seeds
    # 0, 1 and 2 (35.8, 39.5 and 54.0 minutes on a 2-vCPU Zen 5); with the bonuses (aligned 0.15, hit
    # 30) no seed had by 44-49 minutes there (benchmarks/README.md, "Solving Pong").
    reward_point: float = _f(75.0, "shaped reward per point the agent scores (paper: +75)")
    reward_concede: float = _f(-75.0, "shaped reward per point the opponent scores (paper: -75)")
    reward_aligned: float = _f(0.0, "shaped reward per step with the paddle aligned to the approaching ball (paper: +15)")
    reward_hit: float = _f(0.0, "shaped reward per paddle hit (paper: +30)")
    reward_step: float = _f(0.0, "reward added to every agent step the learner stores, before --reward-scale: a negative value is a time cost, which makes a rally that never ends worth less than a won point (0 = none)")
    bonus_fade_start: int = _f(0, "agent step at which the aligned and hit bonuses start to fall linearly to 0 (points and concessions keep their weight)")
    bonus_fade_end: int = _f(0, "agent step from which the aligned and hit bonuses are 0; 0 = the bonuses keep their weight all run")
    # Exploration
    epsilon_schedule: str = _f("linear", "'episode': eps <- max(eps*decay, eps_min) per finished episode; 'linear': linear in agent steps", choices=("episode", "linear"))
    epsilon_start: float = _f(1.0, "initial epsilon")
    epsilon_min: float = _f(0.01, "final epsilon")
    epsilon_decay: float = _f(0.98, "per-episode multiplicative decay ('episode' schedule)")
    epsilon_decay_steps: int = _f(100_000, "agent steps of the linear decay ('linear' schedule)")
    # Polish: once the agent plays well, it explores less and pays for time. The greedy policy of a
    # run that reached +18 loops on points whose action gap is ~0.01 (benchmarks/README.md, "Where
    # greedy games loop"); near-greedy play with a time cost from the start helped one seed and kept
    # another from learning at all. Started by the first greedy evaluation that reaches
    # --polish-score, the phase leaves the run before it, and so its time to that score, bit for bit.
    polish: bool = _f(False, "a polish phase: from the first greedy evaluation whose mean reaches --polish-score on, epsilon is --polish-epsilon and the learner's time cost is --polish-reward-step (in place of --epsilon-min and --reward-step)")
    polish_score: float = _f(18.0, "greedy evaluation mean score that starts the polish phase (--polish)")
    polish_epsilon: float = _f(0.001, "epsilon during the polish phase (--polish)")
    polish_reward_step: float = _f(-0.2, "reward added to every stored agent step during the polish phase, before --reward-scale, in place of --reward-step (--polish)")
    # Records
    eval_every: int = _f(50_000, "agent steps between greedy evaluations (eval.csv); 0 = none")
    eval_episodes: int = _f(10, "greedy episodes per evaluation, played in parallel on jaxpong")
    probe_states: int = _f(64, "fixed probe observations whose Q-values are saved for every episode")
    gif_frames: int = _f(4_000, "emulator frames at most in the greedy-play GIF at the end (0 = no GIF)")

    def validate(self) -> "Config":
        def bad(name, why):
            raise ValueError(f"invalid --{name.replace('_', '-')} {getattr(self, name)!r}: {why}")

        for name in ("num_envs", "total_steps", "chunk_steps", "buffer_size", "batch_size", "train_every",
                     "n_step", "target_update_every", "probe_states", "checkpoint_every", "eval_episodes"):
            if getattr(self, name) < 1:
                bad(name, "must be >= 1")
        for name in ("learning_starts", "epsilon_decay_steps", "gif_frames", "max_num_frames_per_episode", "eval_every"):
            if getattr(self, name) < 0:
                bad(name, "must be >= 0")
        if not 0 <= self.ema_decay < 1:
            bad("ema_decay", "must be in [0, 1) (0 = no moving average)")
        if not 0 <= self.advantage_learning < 1:
            bad("advantage_learning", "must be in [0, 1) (0 = the Bellman targets)")
        if not 0 < self.gamma <= 1:
            bad("gamma", "must be in (0, 1]")
        for name in ("epsilon_start", "epsilon_min", "epsilon_decay", "repeat_action_probability", "polish_epsilon"):
            if not 0 <= getattr(self, name) <= 1:
                bad(name, "must be in [0, 1]")
        if self.learning_rate <= 0:
            bad("learning_rate", "must be > 0")
        if self.learning_rate_final < 0:
            bad("learning_rate_final", "must be >= 0")
        if self.lr_decay_start < 0:
            bad("lr_decay_start", "must be >= 0")
        if self.lr_decay_end < self.lr_decay_start:
            bad("lr_decay_end", f"must be >= --lr-decay-start {self.lr_decay_start}")
        if self.bonus_fade_end < 0:
            bad("bonus_fade_end", "must be >= 0 (0 = no fade)")
        if self.bonus_fade_end:
            if self.bonus_fade_start < 0:
                bad("bonus_fade_start", "must be >= 0")
            if self.bonus_fade_end < self.bonus_fade_start:
                bad("bonus_fade_end", f"must be >= --bonus-fade-start {self.bonus_fade_start} (or 0: no fade)")
            if self.env != "PongDQN-v0":
                bad("bonus_fade_end", f"fades PongDQN-v0's shaping bonuses; --env {self.env} has none (use 0)")
            if self.reward_aligned == 0 and self.reward_hit == 0:
                bad("bonus_fade_end", "fades the aligned and hit bonuses, and --reward-aligned and --reward-hit are both 0 "
                    "(set one, e.g. the paper's --reward-aligned 15 --reward-hit 30, or use 0: no fade)")
        for name in ("reward_step", "polish_reward_step"):
            if not math.isfinite(getattr(self, name)):
                bad(name, "must be a finite number")
        if not -21 <= self.polish_score <= 21:
            bad("polish_score", "must be a Pong score in [-21, 21]")
        if self.polish and not self.eval_every:
            bad("polish", "is started by a greedy evaluation, and --eval-every is 0 (none); set --eval-every")
        if self.epsilon_schedule not in ("episode", "linear"):
            bad("epsilon_schedule", "must be 'episode' or 'linear'")
        if self.devices < 0:
            bad("devices", "must be >= 0 (0 = all devices)")
        if self.devices > 1:
            for name in ("num_envs", "batch_size"):
                if getattr(self, name) % self.devices:
                    bad(name, f"must split evenly across --devices {self.devices}")
        if self.buffer_size // self.num_envs < self.n_step + 8:
            bad("buffer_size", f"must hold at least {self.n_step + 8} steps per env ({self.num_envs} envs)")
        from jaxpong.registry import REGISTRY

        if self.env not in REGISTRY:
            bad("env", f"unknown env id; registered ids are {', '.join(REGISTRY)}")
        return self

    def updates_by(self, agent_steps: int) -> int:
        """Updates done once ``agent_steps`` steps have been taken: one every ``train_every``
        vector steps from the first vector step that has ``learning_starts`` steps behind it."""
        first = -(-self.learning_starts // self.num_envs)
        first = -(-first // self.train_every) * self.train_every
        return max(0, -(-(agent_steps // self.num_envs - first) // self.train_every))

    def make_env(self):
        """``jaxpong.make`` of this run's env, truncation and shaping weights: ``(env, params)``."""
        import jaxpong

        kwargs = {"max_num_frames_per_episode": self.max_num_frames_per_episode,
                  "repeat_action_probability": self.repeat_action_probability}
        if self.env == "PongDQN-v0":
            kwargs |= {"point_reward": self.reward_point, "concede_reward": self.reward_concede,
                       "aligned_reward": self.reward_aligned, "hit_reward": self.reward_hit}
        return jaxpong.make(self.env, **kwargs)

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=2)

    @classmethod
    def load(cls, path) -> "Config":
        """The config saved in a run directory's ``config.json``; ValueError naming the file if it is
        not valid JSON or not a config of this trainer."""
        try:
            return cls.from_dict(json.loads(Path(path).read_text()))
        except json.JSONDecodeError as e:
            raise ValueError(f"{path} is not valid JSON ({e.msg} at line {e.lineno} column {e.colno})") from None
        except (TypeError, ValueError, AttributeError) as e:
            raise ValueError(f"{path} is not a training config: {e}") from None

    @classmethod
    def from_dict(cls, d: dict) -> "Config":
        if not isinstance(d, dict):
            raise ValueError(f"expected a JSON object of fields, got {type(d).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown config field {unknown[0]!r}")
        return cls(**d)


def add_arguments(parser: argparse.ArgumentParser):
    """One flag per Config field (``--num-envs``), with its default and help."""
    for f in fields(Config):
        flag = "--" + f.name.replace("_", "-")
        help_text = f"{f.metadata['help']} (default: {f.default})"
        if f.type in (bool, "bool"):
            parser.add_argument(flag, type=_parse_bool, default=None, metavar="{true,false}", help=help_text)
        else:
            kind = {"int": int, "float": float, "str": str}[f.type if isinstance(f.type, str) else f.type.__name__]
            parser.add_argument(flag, type=kind, default=None, choices=f.metadata.get("choices"), help=help_text)


def _parse_bool(text: str) -> bool:
    low = text.lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def from_args(args: argparse.Namespace, base: Config | None = None) -> Config:
    """The config of ``base`` (defaults if None) with every flag that was given applied."""
    base = Config() if base is None else base
    given = {f.name: getattr(args, f.name) for f in fields(Config) if getattr(args, f.name, None) is not None}
    return dataclasses.replace(base, **given).validate()
