"""``python -m train.evaluate RUN_DIR_OR_CHECKPOINT``: greedy play of a trained agent.

    python -m train.evaluate runs/<timestamp> --episodes 10
    python -m train.evaluate runs/<timestamp> --backend ale --repeat-action-probability 0.25
    python -m train.evaluate runs/<timestamp> --epsilon 0 0.01    # greedy, then Machado et al.'s 0.01

``--backend jaxpong`` plays the run's env in jaxpong; ``--backend ale`` plays real gymnasium
``ALE/Pong-v5`` through the same observation pipeline (``env.dqn_ale``). Per ``--epsilon`` (0 =
greedy), each episode's raw game score (agent - opponent) is printed, then ``mean score: X ± Y over
N episodes`` (± is the standard deviation). A greedy agent in a deterministic game can fall into a
rally that repeats without end: such games are reported as cut off by the frame limit (or, with
no limit, as still running), never averaged in silently as results of a finished game.

A run directory is played by its policy unless ``--checkpoint`` says otherwise: the parameters of
its best greedy evaluation during training (``best.npz``). The last parameters of a DQN run are
whatever the last updates left, and in deterministic Pong a greedy policy that scores +21 in one
evaluation can lock into rallies that never end in the next; the evaluations are the run's own
held-out games (jaxpong, seed + 10,007), never the games this command plays, so choosing by them
is model selection on a validation set, not on the test. The file played is named on stderr.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from train.checkpoint import CheckpointError
from train.rundir import Paths

if TYPE_CHECKING:
    from jaxpong.core import Environment
    from train.config import Config
    from train.network import NatureQNetwork


CHECKPOINTS = ("policy", "params", "best", "ema")


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m train.evaluate", description=__doc__.split("\n\n")[0])
    p.add_argument("target", type=Path, help="a run directory or a checkpoint .npz inside one")
    p.add_argument("--backend", choices=("jaxpong", "ale"), default="jaxpong")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--epsilon", type=float, nargs="+", default=[0.0],
                   help="exploration rate(s) during evaluation, each reported on its own (default 0: greedy)")
    p.add_argument("--repeat-action-probability", type=float, default=0.0, help="ALE sticky actions (--backend ale)")
    p.add_argument("--checkpoint", choices=CHECKPOINTS, default="policy",
                   help="which parameters of a run directory: the run's policy ('policy': its best greedy evaluation's "
                        "parameters, or the last ones where it made no evaluation), the last ('params'), the best "
                        "greedy evaluation during training ('best'), or the last moving average of the parameters "
                        "('ema', a run with --ema-decay)")
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error(f"--episodes must be >= 1, got {args.episodes}")
    if args.seed < 0:
        p.error(f"--seed must be >= 0 (ALE's and numpy's seeds are non-negative), got {args.seed}")
    for eps in args.epsilon:
        if not 0.0 <= eps <= 1.0:
            p.error(f"--epsilon must be in [0, 1], got {eps}")
    if not 0.0 <= args.repeat_action_probability <= 1.0:
        p.error(f"--repeat-action-probability must be in [0, 1], got {args.repeat_action_probability}")
    return args


def _locate(target: Path, which: str) -> tuple[Path, Path]:
    """(checkpoint file, config.json) for a run directory or a checkpoint inside one."""
    if target.is_file():
        config = target.parent.parent / "config.json"
        if not config.is_file():
            raise CheckpointError(f"no config.json for {target} (looked at {config})")
        return target, config
    if not target.is_dir():
        raise CheckpointError(f"{target} is neither a run directory nor a checkpoint file")
    paths = Paths.of(target)
    if not paths.config.is_file():
        raise CheckpointError(f"no config.json for {target} (looked at {paths.config})")
    ckpt = getattr(paths, which)
    if not ckpt.is_file():
        raise CheckpointError(f"checkpoint {ckpt} does not exist{_missing_hint(paths, which)}")
    return ckpt, paths.config


def _missing_hint(paths: Paths, which: str) -> str:
    """Why a run directory lacks ``which`` and what it does hold, e.g. a results directory kept
    with only its average (``ema.npz``)."""
    notes = []
    if which == "ema":
        notes.append("only a run trained with --ema-decay writes one, at each checkpoint")
    if which == "policy":
        notes.append(f"nor does {paths.best.name}, the policy of a run that made an evaluation")
    held = [name for name in CHECKPOINTS[1:] if getattr(paths, name).is_file()]
    if held:
        notes.append("the run directory holds " + ", ".join(f"{name}.npz (--checkpoint {name})" for name in held))
    else:
        notes.append("the run directory holds no checkpoint")
    return f" ({'; '.join(notes)})"


@dataclasses.dataclass(frozen=True)
class Agent:
    """A trained agent as a checkpoint holds it, with the env and network its run was trained on."""

    checkpoint: Path
    meta: dict  # the checkpoint's own record: agent_steps, and eval_mean_score for best.npz
    config: Config
    env: Environment
    env_params: Any  # the env's own params pytree (a wrapper's, e.g. AtariParams)
    network: NatureQNetwork
    params: Any  # the network's parameter pytree, as flax's init returns it

    def describe(self) -> str:
        """What is played, for the reader of a log: the file, and for a best evaluation its score."""
        notes = [f"agent step {self.meta['agent_steps']:,}"] if "agent_steps" in self.meta else []
        if "eval_mean_score" in self.meta:
            notes.append(f"greedy {self.meta['eval_mean_score']:+.2f} in the run's evaluation there")
        return f"{self.checkpoint}" + (f" ({': '.join(notes)})" if notes else "")


def load_agent(target: Path, which: str = "policy") -> Agent:
    """A run directory's ``which`` parameters (one of ``CHECKPOINTS``), or one checkpoint file's."""
    import jax

    from train import checkpoint
    from train.config import Config
    from train.network import NatureQNetwork

    ckpt, config_path = _locate(Path(target), which)
    try:
        config = Config.load(config_path)
    except ValueError as e:
        raise CheckpointError(str(e)) from None
    env, env_params = config.make_env()
    network = NatureQNetwork(num_actions=env.num_actions, dueling=config.dueling)
    template = {"params": jax.eval_shape(network.init, jax.random.PRNGKey(0), np.zeros((1,) + env.observation_shape, np.uint8))}
    tree, meta = checkpoint.load(ckpt, template)
    return Agent(ckpt, meta, config, env, env_params, network, tree["params"])


def _play(args, env, env_params, network, params, epsilon, player):
    """``(scores, cut, running)``: the raw scores, games the frame limit ended before either side won,
    and (jaxpong, no frame limit) games still going after the player's step limit. ``player`` is a
    ``make_player`` of these episodes, shared by the epsilons (one compile); None for ALE."""
    if args.backend == "jaxpong":
        scores, finished, cut = player(params, args.seed, epsilon)
        return scores, cut & finished, ~finished
    from env.dqn_ale import play_ale

    scores, cut = play_ale(env, env_params, network, params, args.episodes, args.seed, epsilon,
                           args.repeat_action_probability)
    return scores, cut, np.zeros_like(cut)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        agent = load_agent(args.target, args.checkpoint)
        print(f"playing {agent.describe()}", file=sys.stderr)
        env, env_params, network, params = agent.env, agent.env_params, agent.network, agent.params
        player = None
        if args.backend == "jaxpong":
            from train.play import make_player

            player = make_player(env, env_params, network, args.episodes)
        results = [(eps, *_play(args, env, env_params, network, params, eps, player)) for eps in args.epsilon]
    except (CheckpointError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    limit = f"the {env_params.max_num_frames_per_episode:,}-frame limit"
    backend = args.backend + (f", repeat_action_probability={args.repeat_action_probability}" if args.backend == "ale" else "")
    for eps, scores, cut, running in results:
        policy = "" if args.epsilon == [0.0] else (", greedy" if eps == 0 else f", epsilon {eps:g}")
        if len(results) > 1:
            print(f"# epsilon {eps:g}" + (" (greedy)" if eps == 0 else ""))
        for i, (s, c, r) in enumerate(zip(scores, cut, running)):
            note = (f" (cut off by {limit}, game unfinished)" if c else
                    " (still running after 27,000 agent steps: a rally that does not end)" if r else "")
            print(f"episode {i + 1}: score {s:+.0f}" + note)
        if cut.any():
            print(f"{int(cut.sum())} of {len(scores)} games were cut off by {limit} before either side reached 21")
        if running.any():
            print(f"{int(running.sum())} of {len(scores)} games had not ended after 27,000 agent steps (their scores so far are counted)")
        print(f"mean score: {np.mean(scores):.2f} ± {np.std(scores):.2f} over {len(scores)} episodes ({backend}{policy})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
