"""One emulator frame of Pong's game logic, in the order the ROM runs it.

ALE's frame t: the action moves the paddle resistance; the vertical blank checks the game timer,
then (while a game is in progress) runs the serve countdown,
the goal check, the wall bounce or else the paddle hits (both from the collision latches of frame
t-1's picture), the ball move, the player paddle copy and the enemy AI; the kernel then draws the
frame (reading the potentiometer and latching new collisions); the overscan smooths the paddle
reading, prepares the score digits for the next frame and counts the frame; VSYNC latches FIRE.

Everything is branch-free ``jnp.where`` arithmetic on int32 scalars, with the 6502's 8-bit
wrap-around applied where the ROM relies on it, so the function is ``jit``/``vmap`` friendly.
"""

from __future__ import annotations

from importlib import resources

import jax.numpy as jnp
import numpy as np

from jaxpong import render
from jaxpong.state import PADDLE_DELTA, PADDLE_MAX, PADDLE_MIN, WINNING_SCORE, EnvState

# Pong's ALE action set.
NOOP, FIRE, RIGHT, LEFT, RIGHTFIRE, LEFTFIRE = range(6)
ACTION_NAMES = ("NOOP", "FIRE", "RIGHT", "LEFT", "RIGHTFIRE", "LEFTFIRE")
NUM_ACTIONS = 6

SERVE_DELAY_AFTER_POINT = 63
OTHER_POT_READING = 110  # the second left-port paddle, read on the frames the player's is not


def _load_pot_thresholds() -> np.ndarray:
    with resources.files("jaxpong.data").joinpath("pot_thresholds.npy").open("rb") as f:
        return np.load(f)[:, 0].astype(np.int32)


POT_THRESHOLDS = _load_pot_thresholds()


def pot_reading(resistance):
    """The kernel line at which the player's potentiometer charged: 38 + 2 * thresholds passed."""
    return 38 + 2 * jnp.sum(resistance >= jnp.asarray(POT_THRESHOLDS)).astype(jnp.int32)


def _byte(v):
    return v & 255


def nibble_swap(v):
    return ((v & 15) << 4) | ((v >> 4) & 15)


def step_frame(state: EnvState, action) -> tuple[EnvState, dict]:
    """Advance one emulator frame. Returns the new state and the frame's events.

    ``action`` is an int in 0..5 (traced values outside it act as NOOP). The caller freezes the
    state once the game is over.
    """
    action = jnp.asarray(action, jnp.int32)
    fire = (action == FIRE) | (action == RIGHTFIRE) | (action == LEFTFIRE)
    up = (action == RIGHT) | (action == RIGHTFIRE)
    down = (action == LEFT) | (action == LEFTFIRE)
    resistance = jnp.clip(
        state.resistance + PADDLE_DELTA * (down.astype(jnp.int32) - up.astype(jnp.int32)),
        PADDLE_MIN,
        PADDLE_MAX,
    )

    x, y, dx, dy = state.ball_x, state.ball_y, state.ball_dx, state.ball_dy
    enemy_target = state.enemy_target

    # Game timer: play runs while a game is on, the timer has not run out and nobody has won. When
    # the timer runs out the game ends without a winner: attract mode, enemy score shown as 1 (the
    # game number), ball hidden from the next frame on. Only play clears the attract timer.
    timed_out = state.game_on & (state.timer_hi == 0)
    in_attract = ~state.game_on
    play = (
        state.game_on
        & ~timed_out
        & (state.score_enemy <= WINNING_SCORE - 1)
        & (state.score_player <= WINNING_SCORE - 1)
    )
    game_on = state.game_on & ~timed_out
    attract_timer = jnp.where(play, 0, state.attract_timer)
    y = jnp.where(in_attract, 0, y)
    score_enemy = jnp.where(timed_out | in_attract, 1, state.score_enemy)

    # (a) Serve countdown: the ball is hidden until it runs out, then served from the centre toward
    # whoever lost the last point (toward the enemy at game start), keeping the vertical direction.
    counting = play & (state.serve_timer > 0)
    serve_timer = state.serve_timer - counting.astype(jnp.int32)
    serving = counting & (serve_timer == 0)
    hidden = counting & (serve_timer > 0)
    x = jnp.where(serving, 128, x)
    y = jnp.where(serving, 128, jnp.where(hidden, 0, y))
    enemy_target = jnp.where(serving, 128, enemy_target)
    dy = jnp.where(serving, jnp.where(dy >= 0, 1, -1), dy)
    dx = jnp.where(serving, jnp.where(state.last_hitter & 1, 1, -1), dx)
    live = play & ~hidden

    # (b) Goal check, before any movement: the ball freezes where it is in the scoring frame.
    v = _byte(x - 1)
    enemy_side = v >= 128
    v = jnp.where(enemy_side, 255 - v, v)
    goal = live & ((v >> 2) < 13)
    player_scores = goal & ~enemy_side
    enemy_scores = goal & enemy_side
    score_player = state.score_player + player_scores.astype(jnp.int32)
    score_enemy = score_enemy + enemy_scores.astype(jnp.int32)
    serve_timer = jnp.where(goal, SERVE_DELAY_AFTER_POINT, serve_timer)
    last_hitter = jnp.where(goal, player_scores.astype(jnp.int32), state.last_hitter)
    moving = live & ~goal

    # (c) Wall bounce: the ball touched a wall in the last picture and is near one.
    t = _byte(y + 2)
    top_side = t < 128
    t = jnp.where(top_side, t, t ^ 255)
    bounce = moving & state.ball_hit_wall & ((t >> 3) < 6)
    y = jnp.where(bounce, _byte(jnp.where(top_side, y + 1, y - 1)), y)
    dy = jnp.where(bounce, -dy, dy)

    # (d) Paddle hits (skipped on a wall-bounce frame); the player's paddle is checked first.
    # The angle depends on where the ball met the paddle: dy = floor((y - paddle_y - 5) / 4).
    checks_paddles = moving & ~bounce
    hit_player = checks_paddles & state.ball_hit_player
    hit_enemy = checks_paddles & ~hit_player & state.ball_hit_enemy
    paddle_y = jnp.where(hit_player, state.player_y, state.enemy_y)
    offset = ((paddle_y + 6 - y) & 63) >> 1
    offset = jnp.where(offset >= 16, offset - 32, offset)
    dy = jnp.where(hit_player | hit_enemy, (-offset) >> 1, dy)
    dx = jnp.where(hit_player & (dx < 0), -dx, dx)
    dx = jnp.where(hit_enemy & (dx > 0), -dx, dx)
    last_hitter = jnp.where(hit_player, 1, jnp.where(hit_enemy, 0, last_hitter))
    # FIRE held in the frame whose picture shows the hit speeds the ball up (|dx| <= 4).
    speed_up = hit_player & state.fire_latch
    dx = jnp.where(speed_up, jnp.sign(dx) * jnp.minimum(jnp.abs(dx) + 1, 4), dx)

    # (e) Ball move.
    y = jnp.where(moving, _byte(y + dy), y)
    x = jnp.where(moving, _byte(x - dx), x)

    # (f) The player paddle drawn this frame is the reading smoothed at the end of the last one.
    player_y = state.pot_smoothed

    # (g) Enemy AI: 2 px toward the ball's current y, resting one frame in eight.
    ai_moves = ((state.frame_counter & 7) != 0) & (enemy_target != y)
    enemy_target = jnp.where(
        ai_moves, _byte(jnp.where(enemy_target < y, enemy_target + 2, enemy_target - 2)), enemy_target
    )

    # Kernel: the player's pot is read on odd frames (the counter is even after them).
    player_frame = (state.frame_counter & 1) == 1
    reading = jnp.where(player_frame, pot_reading(resistance), OTHER_POT_READING)

    drawn = state.replace(
        ball_x=x,
        ball_y=y,
        ball_dx=dx,
        ball_dy=dy,
        enemy_y=enemy_target,
        enemy_target=enemy_target,
        player_y=player_y,
        pot_reading=reading,
        resistance=resistance,
        shown_score_enemy=state.score_enemy,
        shown_score_player=state.score_player,
        game_on=game_on,
        # Colours were computed in the last overscan, before its wrap ticked the attract timer.
        colour_offset=nibble_swap(_byte(state.attract_timer - (state.frame_counter == 0))),
        stale_ball=jnp.asarray(False),
    )
    hit_wall_now, hit_enemy_now, hit_player_now = render.collisions(drawn)

    # Overscan and VSYNC: the 16-bit frame counter ticks; its wrap also ticks the attract timer.
    frame_counter = _byte(state.frame_counter + 1)
    wrapped = frame_counter == 0
    new_state = drawn.replace(
        pot_smoothed=jnp.where(player_frame, (state.pot_smoothed + reading) >> 1, state.pot_smoothed),
        score_enemy=score_enemy,
        score_player=score_player,
        serve_timer=serve_timer,
        frame_counter=frame_counter,
        timer_hi=_byte(state.timer_hi + wrapped),
        last_hitter=last_hitter,
        attract_timer=_byte(attract_timer + wrapped),
        fire_latch=fire,
        ball_hit_wall=hit_wall_now,
        ball_hit_enemy=hit_enemy_now,
        ball_hit_player=hit_player_now,
        episode_frame=state.episode_frame + 1,
        game_over=(score_enemy >= WINNING_SCORE) | (score_player >= WINNING_SCORE),
    )
    events = {
        # ALE's reward: the change of (player score - enemy score), whatever changed it.
        "reward": (score_player - score_enemy) - (state.score_player - state.score_enemy),
        "player_hit": hit_player,
        "enemy_hit": hit_enemy,
        "wall_bounce": bounce,
        "serve": serving,
    }
    return new_state, events
