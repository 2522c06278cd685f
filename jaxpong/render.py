"""What the TIA draws for a state: the frame, and the collisions that the next frame's logic reads.

The picture is a handful of rectangles on a background, so it is computed in closed form with
broadcast comparisons (no per-pixel loops). The one subtle part is the ball: the kernel changes the
ball's enable register mid-line, so on the right of the screen a ball column can start or end one row
early depending on branch timing in the same kernel pass (``ball_rows``). Collisions are computed
from the same geometry, so game logic never needs a rendered image.
"""

from __future__ import annotations

from importlib import resources

import jax.numpy as jnp
import numpy as np

from jaxpong.state import EnvState

HEIGHT, WIDTH = 210, 160

# Colour roles of the picture, in the order of the palettes below.
BG, WHITE, ENEMY, PLAYER, BLACK = range(5)

# Palette index of each colour role before the colour offset (TIA colours ignore bit 0). White's
# base is 0x0F so that the attract offset 0xC3 lands on 0xD2 as the ROM's addition does. Black is
# the HMOVE blank, not a colour register, so it never shifts.
ROLE_BASE = np.array([0x22, 0x0F, 0x38, 0xC8], dtype=np.int32)


def _load_palette() -> np.ndarray:
    """(128, 4) uint8: ALE's NTSC palette, row k = index 2k as (R, G, B, grayscale)."""
    with resources.files("jaxpong.data").joinpath("ntsc_palette.npy").open("rb") as f:
        return np.load(f)


NTSC_PALETTE = _load_palette()

TOP_WALL = (24, 33)  # inclusive rows
BOTTOM_WALL = (194, 209)
PLAYFIELD = (34, 193)  # rows between the walls; paddles are visible only here
BALL_FIRST_ROW = 24  # the kernel draws no ball above the top wall
ENEMY_COLS = (16, 19)
PLAYER_COLS = (140, 143)
PADDLE_HEIGHT = 16
SCORE_ROWS = (1, 20)
# Left column of each score digit: enemy tens, enemy ones, player tens, player ones.
DIGIT_COLS = (20, 36, 100, 116)
STALE_BALL = ((45, 48), (2, 3))  # rows, cols of the power-on ball in the reset observation


def _load_glyphs() -> np.ndarray:
    with resources.files("jaxpong.data").joinpath("glyphs_5x3.npy").open("rb") as f:
        return np.load(f)


def _digit_bitmaps() -> np.ndarray:
    """(11, 20, 12) bool: digits 0-9 as 3x5 cells of 4x4 pixels, and index 10 = blank."""
    cells = _load_glyphs().astype(bool)  # (10, 5, 3)
    pixels = cells.repeat(4, axis=1).repeat(4, axis=2)
    return np.concatenate([pixels, np.zeros((1, 20, 12), bool)])


_DIGITS = _digit_bitmaps()


def player_top_row(player_y):
    """Top row of the player's paddle: GRP1 is written once per two-line kernel pass."""
    return (player_y - 13) & ~1


def enemy_top_row(enemy_y):
    return enemy_y - 15


def ball_rows(state: EnvState):
    """Columns and inclusive row spans of the ball's two pixel columns in the drawn frame.

    Returns ``(cols, tops, bottoms, visible)`` with ``cols``, ``tops``, ``bottoms`` of shape (2,).
    The kernel's two-line pass X0 = 38, 40, ... draws rows X0-15 and X0-14; the ball enable changes
    mid-line at a write column that depends on the cycles spent in the same pass (player paddle
    drawn or not, enemy paddle on the next pass, pot still charging), so columns left of it show the
    previous row's state. With y odd the ENABL write decides (VDELBL off), with y even the GRP1 write
    (VDELBL on). Columns below 127 always get rows y-14 .. y-11.
    """
    y = state.ball_y

    def cycles(x0):
        p = jnp.where(((x0 - state.player_y) & 255) < 16, 3, 4)
        q = jnp.where(((x0 + 2 - state.enemy_y) & 255) < 16, 3, 4)
        a = jnp.where(x0 <= state.pot_reading, 5, 3)
        return p, q, a

    def write_enable(x0):
        p, q, a = cycles(x0)
        return 100 + 3 * (p + q + a)

    def write_grp1(x0):
        p, _, a = cycles(x0)
        return 131 + 3 * (p + a)

    odd = (y & 1) == 1
    w_first = jnp.where(odd, write_enable(y - 1), write_grp1(y))
    w_last = jnp.where(odd, write_enable(y + 3), write_grp1(y + 4))
    c0 = (state.ball_x - 49) % WIDTH
    cols = jnp.stack([c0, (c0 + 1) % WIDTH])
    tops = y - 15 + (cols < w_first)
    bottoms = y - 12 + (cols < w_last)
    visible = y != 0
    return cols, tops, bottoms, visible


def _spans_overlap(lo1, hi1, lo2, hi2):
    return (lo1 <= hi2) & (lo2 <= hi1)


def collisions(state: EnvState):
    """TIA collision latches of the frame drawn for ``state``: (ball-wall, ball-enemy, ball-player).

    Collisions ignore drawing priority, so parts of paddles hidden by the walls still collide.
    """
    cols, tops, bottoms, visible = ball_rows(state)
    wall = _spans_overlap(tops, bottoms, TOP_WALL[0], TOP_WALL[1]) | _spans_overlap(
        tops, bottoms, BOTTOM_WALL[0], BOTTOM_WALL[1]
    )
    e_top = enemy_top_row(state.enemy_y)
    enemy = (
        (cols >= ENEMY_COLS[0])
        & (cols <= ENEMY_COLS[1])
        & _spans_overlap(tops, bottoms, e_top, e_top + PADDLE_HEIGHT - 1)
    )
    p_top = player_top_row(state.player_y)
    player = (
        (cols >= PLAYER_COLS[0])
        & (cols <= PLAYER_COLS[1])
        & _spans_overlap(tops, bottoms, p_top, p_top + PADDLE_HEIGHT - 1)
    )
    return visible & wall.any(), visible & enemy.any(), visible & player.any()


def _score_digits(score):
    """(tens, ones) glyph indices; a leading zero is blank (index 10)."""
    return jnp.where(score >= 10, score // 10, 10), score % 10


def _score_lit(state: EnvState):
    """bool[20, 160]: lit pixels of the score rows (1-20), from the scores of the last overscan."""
    et, eo = _score_digits(state.shown_score_enemy)
    pt, po = _score_digits(state.shown_score_player)
    # The kernel masks the player's digits with the game-on flag: blank once the game timed out.
    pt = jnp.where(state.game_on, pt, 10)
    po = jnp.where(state.game_on, po, 10)
    glyphs = jnp.asarray(_DIGITS)[jnp.stack([et, eo, pt, po])]  # (4, 20, 12)
    pieces, col = [], 0
    for slot, c0 in enumerate(DIGIT_COLS):
        pieces += [jnp.zeros((20, c0 - col), bool), glyphs[slot]]
        col = c0 + 12
    pieces.append(jnp.zeros((20, WIDTH - col), bool))
    return jnp.concatenate(pieces, axis=1)


def colour_masks(state: EnvState):
    """Per colour role, a bool mask broadcastable to (210, 160), in drawing order (later wins)."""
    rows = jnp.arange(HEIGHT)[:, None]
    cols = jnp.arange(WIDTH)[None, :]

    def in_rows(lo, hi):
        return (rows >= lo) & (rows <= hi)

    def in_cols(lo, hi):
        return (cols >= lo) & (cols <= hi)

    in_field = in_rows(*PLAYFIELD)
    e_top = enemy_top_row(state.enemy_y)
    enemy = in_field & in_rows(e_top, e_top + PADDLE_HEIGHT - 1) & in_cols(*ENEMY_COLS)
    p_top = player_top_row(state.player_y)
    player = in_field & in_rows(p_top, p_top + PADDLE_HEIGHT - 1) & in_cols(*PLAYER_COLS)

    # Ball: playfield and ball have priority over the paddles, and share the wall's colour.
    bcols, tops, bottoms, visible = ball_rows(state)
    ball = visible & (rows >= BALL_FIRST_ROW) & (
        ((cols == bcols[0]) & (rows >= tops[0]) & (rows <= bottoms[0]))
        | ((cols == bcols[1]) & (rows >= tops[1]) & (rows <= bottoms[1]))
    )
    stale = in_rows(*STALE_BALL[0]) & in_cols(*STALE_BALL[1])
    ball = jnp.where(state.stale_ball, stale, ball)
    white = in_rows(*TOP_WALL) | in_rows(*BOTTOM_WALL) | ball

    # Score digits (rows 1-20), coloured by side.
    lit = jnp.pad(_score_lit(state), ((SCORE_ROWS[0], HEIGHT - SCORE_ROWS[1] - 1), (0, 0)))
    enemy = enemy | (lit & (cols < WIDTH // 2))
    player = player | (lit & (cols >= WIDTH // 2))
    black = (rows == 0) & (cols < 8)  # the HMOVE blank
    return {ENEMY: enemy, PLAYER: player, WHITE: white, BLACK: black}


def _paint(state: EnvState, channels):
    """Composite the colour masks over the background with the last frame's palette."""
    colours = role_palette(state, channels)
    shape = (HEIGHT, WIDTH) + ((len(channels),) if isinstance(channels, list) else ())
    expand = (lambda m: m[..., None]) if isinstance(channels, list) else (lambda m: m)
    image = jnp.broadcast_to(colours[BG], shape)
    for role, mask in colour_masks(state).items():
        image = jnp.where(expand(mask), colours[role], image)
    return image


def role_palette(state: EnvState, channels):
    """(5, len(channels)) uint8: the colour of each role in the last drawn frame."""
    index = (jnp.asarray(ROLE_BASE) + state.colour_offset) & 0xFE
    table = jnp.asarray(NTSC_PALETTE[:, channels])
    return jnp.concatenate([table[index >> 1], table[:1]])  # black = palette index 0


def render(state: EnvState):
    """uint8[210, 160, 3]: the RGB frame ALE's ``getScreenRGB()`` shows for ``state``."""
    return _paint(state, [0, 1, 2])


def render_grayscale(state: EnvState):
    """uint8[210, 160]: ALE's ``getScreenGrayscale()`` for ``state``, drawn without an RGB detour."""
    return _paint(state, 3)
