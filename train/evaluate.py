"""``python -m train.evaluate RUN_DIR_OR_CHECKPOINT``: greedy play of a trained agent.

    python -m train.evaluate runs/<timestamp> --episodes 10
    python -m train.evaluate runs/<timestamp> --backend ale --repeat-action-probability 0.25

``--backend jaxpong`` plays the run's env in jaxpong; ``--backend ale`` plays real gymnasium
``ALE/Pong-v5`` through the same observation pipeline (``env.dqn_ale``). Each episode's raw game
score (agent - opponent) is printed, then ``mean score: X ± Y over N episodes`` (± is the standard
deviation).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from train.checkpoint import CheckpointError


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m train.evaluate", description=__doc__.split("\n\n")[0])
    p.add_argument("target", type=Path, help="a run directory or a checkpoint .npz inside one")
    p.add_argument("--backend", choices=("jaxpong", "ale"), default="jaxpong")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--epsilon", type=float, default=0.0, help="exploration during evaluation (default 0: greedy)")
    p.add_argument("--repeat-action-probability", type=float, default=0.0, help="ALE sticky actions (--backend ale)")
    p.add_argument("--checkpoint", choices=("params", "best"), default="params",
                   help="which parameters of a run directory: the last ('params') or the best greedy evaluation during training ('best')")
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error(f"--episodes must be >= 1, got {args.episodes}")
    if not 0.0 <= args.epsilon <= 1.0:
        p.error(f"--epsilon must be in [0, 1], got {args.epsilon}")
    if not 0.0 <= args.repeat_action_probability <= 1.0:
        p.error(f"--repeat-action-probability must be in [0, 1], got {args.repeat_action_probability}")
    return args


def _locate(target: Path, which: str) -> tuple[Path, Path]:
    """(checkpoint file, config.json) for a run directory or a checkpoint inside one."""
    if target.is_dir():
        ckpt = target / "checkpoints" / f"{which}.npz"
        config = target / "config.json"
    elif target.is_file():
        ckpt = target
        config = target.parent.parent / "config.json"
    else:
        raise CheckpointError(f"{target} is neither a run directory nor a checkpoint file")
    if not config.is_file():
        raise CheckpointError(f"no config.json for {target} (looked at {config})")
    if not ckpt.is_file():
        raise CheckpointError(f"checkpoint {ckpt} does not exist")
    return ckpt, config


def load_agent(target: Path, which: str = "params"):
    import jax

    from train import checkpoint
    from train.config import Config
    from train.network import NatureQNetwork

    ckpt, config_path = _locate(Path(target), which)
    config = Config.from_dict(json.loads(config_path.read_text()))
    env, env_params = config.make_env()
    network = NatureQNetwork(num_actions=env.num_actions, dueling=config.dueling)
    template = {"params": jax.eval_shape(network.init, jax.random.PRNGKey(0), np.zeros((1,) + env.observation_shape, np.uint8))}
    tree, _ = checkpoint.load(ckpt, template)
    return config, env, env_params, network, tree["params"]


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        _, env, env_params, network, params = load_agent(args.target, args.checkpoint)
        if args.backend == "jaxpong":
            from train.play import play_jaxpong

            scores, finished, truncated = play_jaxpong(env, env_params, network, params, args.episodes, args.seed, args.epsilon)
            if not finished.all():
                raise ValueError(f"{int((~finished).sum())} episodes did not finish within 27,000 agent steps")
        else:
            from env.dqn_ale import play_ale

            scores, truncated = play_ale(env, env_params, network, params, args.episodes, args.seed, args.epsilon,
                                         args.repeat_action_probability)
    except (CheckpointError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    limit = f"the {env_params.max_num_frames_per_episode:,}-frame limit"
    for i, (s, cut) in enumerate(zip(scores, truncated)):
        print(f"episode {i + 1}: score {s:+.0f}" + (f" (cut off by {limit}, game unfinished)" if cut else ""))
    if truncated.any():
        print(f"{int(truncated.sum())} of {len(scores)} games were cut off by {limit} before either side reached 21")
    label = f"{args.backend}" + (f", repeat_action_probability={args.repeat_action_probability}" if args.backend == "ale" else "")
    print(f"mean score: {np.mean(scores):.2f} ± {np.std(scores):.2f} over {len(scores)} episodes ({label})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
