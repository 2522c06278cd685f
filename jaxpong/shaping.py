"""The paper's reward shaping for DQN on Pong, as a wrapper that keeps the raw game reward in ``info``.

Per agent step: ``point`` for each point the agent scores, ``concede`` for each point the opponent
scores, ``aligned`` when at the end of the step the agent's paddle is aligned with the ball, and
``hit`` for each frame of the step in which the agent's paddle returned the ball.

Aligned, exactly: the ball is in play (a game is on, no serve countdown, ball drawn), it moves
toward the agent (its x grows, i.e. RAM dx < 0), and its vertical centre lies within the paddle's
16 rows. The ball covers rows ``y-14 .. y-11`` (centre ``y - 12.5``) and the paddle rows
``top .. top+15`` with ``top = (player_y - 13) & ~1``, so the test is ``top <= y - 13`` and
``y - 12 <= top + 15``.

Points are counted from the score bytes while a game is on, so the game timer's ending (which sets
the enemy's score to 1, and makes ALE's reward jump) never counts as a point.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxpong import render
from jaxpong.core import Environment, Wrapper
from jaxpong.state import EnvState


def paddle_aligned(game: EnvState):
    in_play = game.game_on & (game.serve_timer == 0) & (game.ball_y != 0)
    toward_agent = game.ball_dx < 0
    top = render.player_top_row(game.player_y)
    centred = (top <= game.ball_y - 13) & (game.ball_y - 12 <= top + render.PADDLE_HEIGHT - 1)
    return in_play & toward_agent & centred


def points(before: EnvState, after: EnvState):
    """(agent points, opponent points) scored between two states of one game."""
    live = after.game_on
    agent = jnp.where(live, jnp.maximum(after.score_player - before.score_player, 0), 0)
    opponent = jnp.where(live, jnp.maximum(after.score_enemy - before.score_enemy, 0), 0)
    return agent, opponent


class RewardShaping(Wrapper):
    def __init__(self, env: Environment, point: float = 75.0, concede: float = -75.0,
                 aligned: float = 15.0, hit: float = 30.0):
        super().__init__(env)
        self.weights = {"point": float(point), "concede": float(concede), "aligned": float(aligned), "hit": float(hit)}

    def _describe(self):
        return f"{self.env!r}, " + ", ".join(f"{k}={v}" for k, v in self.weights.items())

    def transition(self, key, state, action, params):
        before = self.env.game_state(state)
        obs, state, raw_reward, terminated, truncated, info = self.env.transition(key, state, action, params)
        after = self.env.game_state(state)
        agent, opponent = points(before, after)
        w = self.weights
        terms = {
            "point": w["point"] * agent,
            "concede": w["concede"] * opponent,
            "aligned": w["aligned"] * paddle_aligned(after),
            "hit": w["hit"] * info["player_hits"],
        }
        reward = sum(t.astype(jnp.float32) for t in terms.values())
        info = info | {"raw_reward": raw_reward} | {f"shaping_{k}": v.astype(jnp.float32) for k, v in terms.items()}
        return obs, state, reward, terminated, truncated, info
