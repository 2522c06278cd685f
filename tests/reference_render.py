"""The renderer as first written, kept as an independent oracle for the sprite renderer: every
colour role as a full-frame mask, composited in drawing order (the closed form the ALE tests
validated before the sprite stamping replaced it)."""

import jax.numpy as jnp

from jaxpong.state import EnvState

from jaxpong.render import (
    _DIGITS, BALL_FIRST_ROW, BLACK, BOTTOM_WALL, DIGIT_COLS, ENEMY, ENEMY_COLS, HEIGHT, PADDLE_HEIGHT,
    PLAYER, PLAYER_COLS, PLAYFIELD, SCORE_ROWS, STALE_BALL, TOP_WALL, WHITE, WIDTH, BG, ball_rows,
    enemy_top_row, player_top_row, role_palette,
)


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


def render_masks(state, channels):
    """What ``jaxpong.render.render`` (channels [0, 1, 2]) or ``render_grayscale`` (3) must draw."""
    colours = role_palette(state, channels)
    shape = (HEIGHT, WIDTH) + ((len(channels),) if isinstance(channels, list) else ())
    expand = (lambda m: m[..., None]) if isinstance(channels, list) else (lambda m: m)
    image = jnp.broadcast_to(colours[BG], shape)
    for role, mask in colour_masks(state).items():
        image = jnp.where(expand(mask), colours[role], image)
    return image
