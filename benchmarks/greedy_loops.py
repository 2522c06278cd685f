"""Where a checkpoint's greedy games on jaxpong lock into a loop, and how close its Q-values are there.

Greedy play in deterministic Pong is a function of its no-op start: a game that reaches a state it
has been in before repeats from there until the game ends or the frame limit cuts it off. This plays
``--games`` greedy games (no-op starts drawn from ``--seed``), records the raw game state and the
Q-values of every agent step, and prints per game: the score, the agent steps played, the lengths
of its first points, and, where the last stretch of the game repeats, the cycle's period, where it
began, whether it holds a point (a lost or won point that repeats) or none (a rally that never
ends), and the median and smallest action gap (best Q minus second best) along it. A point is
worth 0.75 to the learner at the defaults' reward scale.

    python benchmarks/greedy_loops.py results/pong-dqn-seed2 --checkpoint params --games 40 --steps 8000
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from jaxpong.core import reset_from_table  # noqa: E402
from train.evaluate import CHECKPOINTS, load_agent  # noqa: E402

# The state fields recorded per step; a cycle is detected on the first six (ball and paddles), so a point
# that repeats is one cycle though the score grows.
FIELDS = ("ball_x", "ball_y", "ball_dx", "ball_dy", "player_y", "enemy_y", "score_player", "score_enemy",
          "serve_timer")


def trace(agent, games: int, steps: int, seed: int):
    """``(fields [games, steps, len(FIELDS)], q [games, steps, actions], live [games, steps])``:
    the state after each greedy agent step, the Q-values it was chosen from, and whether the game
    was still running before it."""
    env, env_params, net, params = agent.env, agent.env_params, agent.network, agent.params
    table = env.traced("reset_table")(env_params)

    @jax.jit
    def run(key, table):
        def one(key):
            k_reset, k_run = jax.random.split(key)
            obs, state = reset_from_table(env, k_reset, env_params, table)

            def body(carry, k):
                obs, state, done = carry
                q = net.apply(params, obs[None])[0]
                obs, state, _, terminated, truncated, _ = env.traced("transition")(k, state, jnp.argmax(q), env_params)
                game = env.game_state(state)
                row = jnp.stack([getattr(game, f) for f in FIELDS]).astype(jnp.int32)
                return (obs, state, done | terminated | truncated), (row, q, ~done)

            return jax.lax.scan(body, (obs, state, jnp.bool_(False)), jax.random.split(k_run, steps))[1]

        return jax.vmap(one)(jax.random.split(key, games))

    return tuple(np.asarray(x) for x in jax.block_until_ready(run(jax.random.PRNGKey(seed), table)))


def find_cycle(rows: np.ndarray):
    """``(period, start)`` of the repetition the rows end in (the scores left out, so a point that
    repeats is one cycle), or None where the last rows do not repeat."""
    key = rows[:, :6]  # ball and paddles
    n = len(key)
    for period in range(1, n // 2):
        if np.array_equal(key[n - period:], key[n - 2 * period:n - period]):
            start = n - period
            while start > 0 and np.array_equal(key[start - 1], key[start - 1 + period]):
                start -= 1
            return period, start
    return None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("target", type=Path, help="a run directory or a checkpoint .npz inside one")
    p.add_argument("--checkpoint", choices=CHECKPOINTS, default="policy")
    p.add_argument("--games", type=int, default=40)
    p.add_argument("--steps", type=int, default=8000, help="agent steps recorded per game")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    agent = load_agent(args.target, args.checkpoint)
    print(f"playing {agent.describe()}: {args.games} greedy games on jaxpong, {args.steps:,} agent steps each")
    rows, q, live = trace(agent, args.games, args.steps, args.seed)
    gaps = np.sort(q, axis=-1)
    gaps = gaps[..., -1] - gaps[..., -2]
    looped = 0
    for g in range(args.games):
        n = int(live[g].sum())
        points = np.nonzero(np.diff(rows[g, :n, 6] + rows[g, :n, 7]))[0]
        lengths = np.diff(np.r_[-1, points])[:5].tolist()
        line = f"game {g:2d}: {rows[g, n - 1, 6]:2d}-{rows[g, n - 1, 7]:<2d} in {n:5,} steps, first points {lengths}"
        if n == args.steps:  # still running: is it repeating?
            cycle = find_cycle(rows[g, :n])
            if cycle is not None:
                looped += 1
                period, start = cycle
                won = rows[g, n - 1, 6] - rows[g, start, 6]
                lost = rows[g, n - 1, 7] - rows[g, start, 7]
                kind = "a rally, no point" if not (won or lost) else ("a lost point" if lost else "a won point")
                ag = gaps[g, start:start + period]
                line += (f"; repeats every {period} steps from step {start:,} ({kind}), "
                         f"action gap median {np.median(ag):.4f}, min {ag.min():.5f}")
        print(line)
    ended = int((live.sum(axis=1) < args.steps).sum())
    print(f"{ended} of {args.games} games ended within {args.steps:,} steps; {looped} of the rest repeat a cycle")
    print(f"action gap over every step played: median {np.median(gaps[live]):.4f} (a point = 0.75 at reward scale 0.01)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
