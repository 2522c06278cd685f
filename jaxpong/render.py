"""What the TIA draws for a state: the frame, and the collisions that the next frame's logic reads.

The picture is a few sprites on a static background whose rows are each one colour. A single
frame is the background broadcast plus window-sized stamps (paddles, ball, score digits); a batch
of grayscale frames is one pass in which each pixel tests a row span and a column span per sprite
(``_frame_function`` says why each). The one subtle part is the ball: the kernel changes the
ball's enable register mid-line, so on the right of the screen a ball column can start or end one row
early depending on branch timing in the same kernel pass (``ball_rows``). Collisions are computed
from the same geometry, so game logic never needs a rendered image.
"""

from __future__ import annotations

import functools
from importlib import resources

import jax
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


def _score_glyphs(state: EnvState):
    """bool[4, 20, 12]: the lit pixels of the four score digits (enemy tens, ones, player tens, ones),
    from the scores of the last overscan."""
    et, eo = _score_digits(state.shown_score_enemy)
    pt, po = _score_digits(state.shown_score_player)
    # The kernel masks the player's digits with the game-on flag: blank once the game timed out.
    pt = jnp.where(state.game_on, pt, 10)
    po = jnp.where(state.game_on, po, 10)
    return jnp.asarray(_DIGITS)[jnp.stack([et, eo, pt, po])]


def _in_span(v, lo, hi):
    return (v >= lo) & (v <= hi)


def pixels(state: EnvState, colours, r, c, digits: bool = True):
    """The frame's pixels at absolute rows ``r`` (shape (h, 1)) and columns ``c`` (shape (1, w)),
    in ``colours`` (one value per colour role, any dtype): an ``(h, w)`` array.

    Every sprite is a row span times a column span, so a pixel is a few comparisons against
    per-row and per-column factors: drawing a window costs its own pixels, never the frame's. The
    TIA's priorities: playfield and ball (white) over the paddles, the HMOVE blank over all.
    ``digits=False`` leaves out the score (rows 1-20), for windows that cannot reach it.
    """
    field = _in_span(r, *PLAYFIELD)
    wall = _in_span(r, *TOP_WALL) | _in_span(r, *BOTTOM_WALL)
    e_top, p_top = enemy_top_row(state.enemy_y), player_top_row(state.player_y)
    enemy = field & _in_span(r, e_top, e_top + PADDLE_HEIGHT - 1) & _in_span(c, *ENEMY_COLS)
    player = field & _in_span(r, p_top, p_top + PADDLE_HEIGHT - 1) & _in_span(c, *PLAYER_COLS)
    bcols, tops, bottoms, visible = ball_rows(state)
    shown = visible & ~state.stale_ball & (r >= BALL_FIRST_ROW)
    ball = shown & (
        (_in_span(r, tops[0], bottoms[0]) & (c == bcols[0])) | (_in_span(r, tops[1], bottoms[1]) & (c == bcols[1]))
    )
    stale = state.stale_ball & _in_span(r, *STALE_BALL[0]) & _in_span(c, *STALE_BALL[1])
    if digits:
        lit = _digits_lit(state, r, c)
        enemy = enemy | (lit & (c < WIDTH // 2))
        player = player | (lit & (c >= WIDTH // 2))
    image = jnp.where(enemy, colours[ENEMY], colours[BG])
    image = jnp.where(player, colours[PLAYER], image)
    image = jnp.where(wall | ball | stale, colours[WHITE], image)
    return jnp.where((r == 0) & (c < 8), colours[BLACK], image)


def _digits_lit(state: EnvState, r, c):
    """bool (h, w): score-digit pixels at rows ``r``, columns ``c``, by a gather into the glyphs."""
    glyphs = _score_glyphs(state)  # (4, 20, 12)
    slot = jnp.zeros_like(c)
    for k, c0 in enumerate(DIGIT_COLS[1:], start=1):
        slot = jnp.where(c >= c0, k, slot)
    c0 = jnp.asarray(DIGIT_COLS)[slot]
    inside = _in_span(r, *SCORE_ROWS) & (c >= c0) & (c < c0 + 12)
    lit = glyphs[slot, jnp.clip(r - SCORE_ROWS[0], 0, 19), jnp.clip(c - c0, 0, 11)]
    return inside & lit


def _draw(state: EnvState, colours, rows):
    """Rows ``rows[0]..rows[1]-1`` of the frame, full width, in ``colours``, in one pass over the
    pixels (for batches of grayscale frames). The score rows are a band of their own, so only they
    pay for the glyph lookups."""
    lo, hi = rows
    c = jnp.arange(WIDTH, dtype=jnp.int32)[None, :]
    split = min(max(lo, SCORE_ROWS[1] + 1), hi)
    bands = [
        pixels(state, colours, jnp.arange(a, b, dtype=jnp.int32)[:, None], c, digits=with_digits)
        for a, b, with_digits in ((lo, split, True), (split, hi, False))
        if a < b
    ]
    return bands[0] if len(bands) == 1 else jnp.concatenate(bands, axis=0)


def _stamp(image, lo, top, height, col, width, colour, lit):
    """Paint ``colour`` where ``lit(row, col)`` in a ``height`` x ``width`` window whose top-left pixel
    is at absolute ``(top, col)`` (both may be traced), on an image of rows ``lo..``. The window is
    clamped into the image, which moves it but never cuts the part of the sprite on the image."""
    h = min(height, image.shape[0])
    start = jnp.clip(top - lo, 0, image.shape[0] - h)
    r = lo + start + jnp.arange(h)[:, None]
    c = col + jnp.arange(width)[None, :]
    index = (start, col) + (0,) * (image.ndim - 2)
    window = jax.lax.dynamic_slice(image, index, (h, width) + image.shape[2:])
    mask = jnp.broadcast_to(lit(r, c), (h, width)).reshape((h, width) + (1,) * (image.ndim - 2))
    return jax.lax.dynamic_update_slice(image, jnp.where(mask, colour, window), index)


def _draw_stamped(state: EnvState, colours, rows):
    """One frame's rows ``rows[0]..rows[1]-1`` in ``colours`` ((5,) or (5, 3)): the static picture
    (one colour per row) broadcast, then each sprite stamped into a small window in the TIA's
    priority order. On a single frame this writes each pixel about once; under ``vmap`` the windows
    become scatters, which XLA:CPU runs slowly (see ``_frame_function``)."""
    lo, hi = rows
    extra = (1,) * (colours.ndim - 1)
    r = np.arange(lo, hi)
    wall = ((r >= TOP_WALL[0]) & (r <= TOP_WALL[1])) | ((r >= BOTTOM_WALL[0]) & (r <= BOTTOM_WALL[1]))
    image = jnp.where(jnp.asarray(wall).reshape((-1, 1) + extra), colours[WHITE], colours[BG])
    image = jnp.broadcast_to(image, (hi - lo, WIDTH) + colours.shape[1:])
    for top, cols, role in ((enemy_top_row(state.enemy_y), ENEMY_COLS, ENEMY),
                            (player_top_row(state.player_y), PLAYER_COLS, PLAYER)):
        lit = lambda r, c, top=top: _in_span(r, *PLAYFIELD) & _in_span(r, top, top + PADDLE_HEIGHT - 1)
        image = _stamp(image, lo, top, PADDLE_HEIGHT, cols[0], cols[1] - cols[0] + 1, colours[role], lit)
    d_lo, d_hi = max(lo, SCORE_ROWS[0]), min(hi, SCORE_ROWS[1] + 1)
    if d_lo < d_hi:
        glyphs = _score_glyphs(state)[:, d_lo - SCORE_ROWS[0] : d_hi - SCORE_ROWS[0]]
        for slot, c0 in enumerate(DIGIT_COLS):
            colour = colours[ENEMY] if c0 < WIDTH // 2 else colours[PLAYER]
            span = (slice(d_lo - lo, d_hi - lo), slice(c0, c0 + 12))
            image = image.at[span].set(jnp.where(glyphs[slot].reshape(glyphs.shape[1:] + extra), colour, image[span]))
    bcols, tops, bottoms, visible = ball_rows(state)
    shown = visible & ~state.stale_ball
    for k in range(2):
        lit = lambda r, c, k=k: shown & (r >= BALL_FIRST_ROW) & _in_span(r, tops[k], bottoms[k])
        image = _stamp(image, lo, state.ball_y - 15, 5, bcols[k], 1, colours[WHITE], lit)
    (s0, s1), (c0, c1) = STALE_BALL
    lit = lambda r, c: jnp.broadcast_to(state.stale_ball, r.shape) & _in_span(r, s0, s1)
    image = _stamp(image, lo, s0, s1 - s0 + 1, c0, c1 - c0 + 1, colours[WHITE], lit)
    if lo == 0:
        image = image.at[0, :8].set(colours[BLACK])
    return image


@functools.lru_cache(maxsize=None)
def _frame_function(rows: tuple[int, int], rgb: bool):
    """``draw(state)`` for one frame, with a batching rule. A single frame is stamped
    (``_draw_stamped``). A batch of grayscale frames is drawn in one pass per frame (``_draw``); a
    batch of RGB frames is stamped frame by frame (``lax.map``), because XLA:CPU writes the one-pass
    fusion's three interleaved channels at ~1-2 GB/s (measured: 2.5x the frames/s at N = 64). Every
    path is exact (``tests/test_render.py``)."""
    channels = [0, 1, 2] if rgb else 3

    def one_pass(state):
        return _draw(state, role_palette(state, channels), rows)

    def _stamped(state):
        return _draw_stamped(state, role_palette(state, channels), rows)

    @jax.custom_batching.custom_vmap
    def draw(state):
        return _stamped(state)

    @draw.def_vmap
    def _batched(axis_size, in_batched, state):
        (batched,) = in_batched
        state = jax.tree_util.tree_map(
            lambda x, b: x if b else jnp.broadcast_to(x, (axis_size,) + jnp.shape(x)), state, batched
        )
        if rgb:
            return jax.lax.map(_stamped, state), True
        return jax.vmap(one_pass)(state), True

    return draw


def role_palette(state: EnvState, channels):
    """(5, len(channels)) uint8 (or (5,) for one channel): the colour of each role in the last drawn frame."""
    index = (jnp.asarray(ROLE_BASE) + state.colour_offset) & 0xFE
    table = jnp.asarray(NTSC_PALETTE[:, channels])
    return jnp.concatenate([table[index >> 1], table[:1]])  # black = palette index 0


def render(state: EnvState, rows: tuple[int, int] = (0, HEIGHT)):
    """uint8[210, 160, 3]: the RGB frame ALE's ``getScreenRGB()`` shows for ``state`` (only rows
    ``rows[0]..rows[1]-1`` of it when a crop needs no more)."""
    return _frame_function(_check_rows(rows), True)(state)


def render_grayscale(state: EnvState, rows: tuple[int, int] = (0, HEIGHT)):
    """uint8[210, 160]: ALE's ``getScreenGrayscale()`` for ``state``, drawn without an RGB detour
    (only rows ``rows[0]..rows[1]-1`` of it when a crop needs no more)."""
    return _frame_function(_check_rows(rows), False)(state)


def _check_rows(rows):
    lo, hi = (int(v) for v in rows)
    if not 0 <= lo < hi <= HEIGHT:
        raise ValueError(f"invalid rows {rows!r}: need 0 <= first < end <= {HEIGHT}")
    return lo, hi
