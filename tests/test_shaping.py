"""The paper's reward shaping on hand-built states: each term, its rule and its timing.

Expected values are worked out by hand from the documented rule and the game's geometry (ball rows
y-14..y-11, paddle rows top..top+15 with top = (player_y - 13) & ~1, pixel column = x - 49).
"""

import jax
import jax.numpy as jnp
import pytest

import jaxpong
from jaxpong import shaping
from jaxpong.shaping import RewardShaping
from jaxpong.state import initial_state
from jaxpong.wrappers import AtariEnv, AtariParams, AtariState


def _in_play(**fields):
    """A state of a game in progress: no serve countdown, normal colours, paddle resting at 110."""
    base = dict(
        serve_timer=0, attract_timer=0, colour_offset=0, stale_ball=False, ball_dy=0,
        player_y=110, pot_smoothed=110, pot_reading=110, enemy_y=200, enemy_target=200,
        frame_counter=100, score_player=3, score_enemy=4, shown_score_player=3, shown_score_enemy=4,
    )  # fmt: skip
    base.update(fields)
    return initial_state().replace(**{k: jnp.asarray(v) for k, v in base.items()})


@pytest.mark.parametrize(
    "ball_y, dx, expected",
    [(108, -1, False), (109, -1, True), (115, -1, True), (123, -1, True), (124, -1, False), (115, 1, False)],
)
def test_alignment_rule(ball_y, dx, expected):
    # player_y 110 -> paddle rows 96..111; ball centre y - 12.5 must lie in them.
    state = _in_play(ball_x=120, ball_y=ball_y, ball_dx=dx)
    assert bool(shaping.paddle_aligned(state)) is expected


def test_no_alignment_while_the_ball_is_not_in_play():
    assert not bool(shaping.paddle_aligned(_in_play(ball_x=120, ball_y=115, ball_dx=-1, serve_timer=5)))
    assert not bool(shaping.paddle_aligned(_in_play(ball_x=120, ball_y=115, ball_dx=-1, game_on=False)))


def test_points_ignore_the_game_timeout():
    before = _in_play(ball_x=120, ball_y=115, ball_dx=-1, score_enemy=0)
    timed_out = before.replace(score_enemy=jnp.int32(1), game_on=jnp.bool_(False))
    assert [int(v) for v in shaping.points(before, timed_out)] == [0, 0]
    scored = before.replace(score_player=jnp.int32(4))
    assert [int(v) for v in shaping.points(before, scored)] == [1, 0]


@pytest.fixture(scope="module")
def shaped():
    env = RewardShaping(AtariEnv(frameskip=4), point=75, concede=-75, aligned=15, hit=30)
    params = AtariParams(repeat_action_probability=0.0)
    return env, params, jax.jit(env.transition)


def _step(shaped, game):
    env, params, transition = shaped
    state = AtariState(game=game, last_action=jnp.int32(0))
    _, state, reward, _, _, info = transition(jax.random.PRNGKey(0), state, 0, params)
    return float(reward), info, state.game


def test_hit_scores_30_in_the_step_of_the_hit(shaped):
    # x 182 -> 184, 186, 188 (columns 139-140 overlap the paddle at 140-143 in frame 3's picture),
    # the hit is processed in frame 4, which turns the ball away: +30, and no longer aligned.
    reward, info, game = _step(shaped, _in_play(ball_x=182, ball_y=115, ball_dx=-2))
    assert int(info["player_hits"]) == 1 and int(game.ball_dx) > 0
    assert reward == 30.0 and float(info["raw_reward"]) == 0.0


def test_agent_point_scores_75(shaped):
    # x 54 -> 52 after frame 1; frame 2's goal check sees x <= 52: the agent scores.
    reward, info, game = _step(shaped, _in_play(ball_x=54, ball_y=115, ball_dx=2))
    assert int(game.score_player) == 4 and float(info["raw_reward"]) == 1.0
    assert reward == 75.0


def test_opponent_point_scores_minus_75(shaped):
    # x 200 -> 202, 204, 206; frame 4's goal check sees x >= 205: the enemy scores. The paddle
    # (rows 26..41 at player_y 40) is nowhere near the ball (rows 136..139).
    reward, info, game = _step(shaped, _in_play(ball_x=200, ball_y=150, ball_dx=-2, player_y=40, pot_smoothed=40))
    assert int(game.score_enemy) == 5 and float(info["raw_reward"]) == -1.0
    assert reward == -75.0


def test_aligned_scores_15_per_step(shaped):
    # x 100 -> 104, moving toward the agent, ball centre 102.5 within rows 96..111.
    reward, info, _ = _step(shaped, _in_play(ball_x=100, ball_y=115, ball_dx=-1))
    assert reward == 15.0 and float(info["shaping_aligned"]) == 15.0


def test_weights_are_parameters():
    env, params = jaxpong.make("PongDQN-v0", hit_reward=7.0, aligned_reward=0.0)
    inner = env.env  # FrameStack(RewardShaping(...))
    assert inner.weights == {"point": 75.0, "concede": -75.0, "aligned": 0.0, "hit": 7.0}
