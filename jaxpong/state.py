"""The raw game's state and parameters as pytrees.

Every field is a scalar ``int32`` (or ``bool``) so that a batch of games is just a ``vmap`` over this
pytree. Fields are named after what they are in the game; the ALE RAM byte each one mirrors is given
in brackets (RAM index i is 6502 address ``0x80 + i``), so a state can be built from, and compared
with, a running ALE (see ``env.ale``). Byte-valued fields hold 0..255 and are wrapped with ``& 255``
exactly where the 6502 wraps; signed bytes (the ball velocity) are held as small signed integers.

A few fields are not in RAM: the paddle potentiometer resistance that ALE keeps on the host, the TIA
collision latches of the last drawn frame, and how the last frame was drawn (which score digits and
which colour offset it showed, because the game draws the score and colours computed one frame
earlier, and the power-on ball left in the reset frame).

The game has a length limit: a 16-bit frame counter (``timer_hi:frame_counter``) starts at 1:71 on
reset, and when it wraps to 0 (65,209 frames later) the ROM ends the game without a winner and drops
into attract mode: the ball disappears, the player's score is blanked, the enemy's reads 1, and the
colours shift every 256 frames. ALE does not call that terminal; the episode runs on to truncation.
"""

from __future__ import annotations

import chex
import jax.numpy as jnp
from flax import struct

# ALE's paddle model (ale_state.cpp): resistance bounds and the change per action frame.
PADDLE_MIN = 27450
PADDLE_MAX = 790196
PADDLE_DEFAULT = (PADDLE_MAX - PADDLE_MIN) // 2 + PADDLE_MIN  # 408823, set on every reset
PADDLE_DELTA = 23000

WINNING_SCORE = 21

ALE_MAX_FRAMES_PER_EPISODE = 108_000  # ALE v5's truncation cap (30 minutes at 60 frames/s)


@struct.dataclass
class EnvParams:
    """Runtime parameters of the raw game (one emulator frame per step, ALE Pong-v5's game).

    ``max_num_frames_per_episode`` is ALE's truncation cap (Pong-v5: 108,000 frames); 0 disables it.
    Frameskip and sticky actions are not part of the raw game: they are wrappers (``jaxpong.wrappers``).
    """

    max_num_frames_per_episode: int = ALE_MAX_FRAMES_PER_EPISODE


@struct.dataclass
class EnvState:
    """One frame of Pong, as ALE holds it after ``act()``."""

    ball_x: chex.Array  # [49] ball x; pixel column = (ball_x - 49) mod 160
    ball_y: chex.Array  # [54] ball y; 0 = no ball; rows ball_y-14 .. ball_y-11 (see render.ball_rows)
    ball_dx: chex.Array  # [58] signed; x -= dx each frame (positive = toward the enemy, left)
    ball_dy: chex.Array  # [56] signed; y += dy each frame
    enemy_y: chex.Array  # [50] enemy paddle bottom row (top row = enemy_y - 15)
    enemy_target: chex.Array  # [21] enemy AI position, copied to enemy_y every frame
    player_y: chex.Array  # [51] player paddle line (top row = (player_y - 13) & ~1)
    pot_smoothed: chex.Array  # [60] smoothed potentiometer reading of the player's paddle
    pot_reading: chex.Array  # [4] potentiometer reading of the last drawn frame (player's or 110)
    resistance: chex.Array  # ALE's paddle resistance (host side, not in RAM)
    score_enemy: chex.Array  # [13]
    score_player: chex.Array  # [14]
    shown_score_enemy: chex.Array  # score drawn in the last frame (digit pointers [69],[73])
    shown_score_player: chex.Array  # score drawn in the last frame (digit pointers [71],[75])
    serve_timer: chex.Array  # [11] frames until the serve; ball hidden while > 0
    frame_counter: chex.Array  # [8] +1 per frame, wraps at 256
    timer_hi: chex.Array  # [9] +1 when frame_counter wraps; the game times out when it wraps to 0
    game_on: chex.Array  # [16] bit 7: a game is in progress (cleared by the time-out; bool)
    last_hitter: chex.Array  # [18] 0 enemy, 1 player, 255 at game start; picks serve direction
    attract_timer: chex.Array  # [10] attract-mode timer: cleared every frame of play, +1 per wrap
    fire_latch: chex.Array  # [64] player's FIRE held in the last frame (bool)
    ball_hit_wall: chex.Array  # TIA CXBLPF latch of the last drawn frame (bool)
    ball_hit_enemy: chex.Array  # TIA CXP0FB ball bit of the last drawn frame (bool)
    ball_hit_player: chex.Array  # TIA CXP1FB ball bit of the last drawn frame (bool)
    colour_offset: chex.Array  # added to every colour of the last frame: nibble-swap of [10]
    stale_ball: chex.Array  # the last frame shows the power-on ball left over by the reset (bool)
    episode_frame: chex.Array  # ALE's episode frame number
    game_over: chex.Array  # a side reached 21; ALE no longer emulates (bool)


def _i(v: int) -> chex.Array:
    return jnp.asarray(v, dtype=jnp.int32)


def _b(v: bool) -> chex.Array:
    return jnp.asarray(v, dtype=jnp.bool_)


def initial_state() -> EnvState:
    """The state right after ALE's ``reset()``.

    ALE's reset is deterministic (power-on, 60 NOOP frames, RESET held), so this is a constant: the
    RAM values are those ALE 0.12.1 shows after ``reset()``; ``tests/test_env_parity.py`` checks them.
    """
    return EnvState(
        ball_x=_i(0),
        ball_y=_i(60),
        ball_dx=_i(0),
        ball_dy=_i(0),
        enemy_y=_i(22),
        enemy_target=_i(22),
        player_y=_i(109),
        pot_smoothed=_i(109),
        pot_reading=_i(110),
        resistance=_i(PADDLE_DEFAULT),
        score_enemy=_i(0),
        score_player=_i(0),
        shown_score_enemy=_i(0),
        shown_score_player=_i(0),
        serve_timer=_i(59),
        frame_counter=_i(71),
        timer_hi=_i(1),
        game_on=_b(True),
        last_hitter=_i(255),
        attract_timer=_i(60),
        fire_latch=_b(False),
        ball_hit_wall=_b(False),
        ball_hit_enemy=_b(False),
        ball_hit_player=_b(False),
        colour_offset=_i(0xC3),  # nibble-swap(60): the reset frame is drawn in attract colours
        stale_ball=_b(True),
        episode_frame=_i(0),
        game_over=_b(False),
    )
