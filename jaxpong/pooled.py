"""gymnasium's max-pooled frame, held as the game states it is made of, and its INTER_AREA
observation computed from them without drawing the frame.

``AtariPreprocessing`` keeps two buffers: buffer 1 gets the second-to-last frame of a step, buffer
0 the last one, and buffer 0 is then max-pooled with buffer 1 in place. When an episode ends inside
a frame skip, the loop breaks before the grabs, so buffer 0 can hold the maximum of three frames:
the last step's two and this step's second-to-last. jaxpong holds buffer 0 as up to three game
states (``PooledFrames``), and a pixel of it is the maximum of those frames' pixels, so any window
of it can be drawn on demand (``render.pixels``).

The observation is mostly background. Every pixel that is not a sprite is the background colour of
every pooled frame, so the pooled pixel there is the largest of those colours; an output pixel whose
source window holds only such pixels is the resize of a uniform image of that level, which is the
level itself at 160x160 or 210x160 -> 84x84 (checked at construction, else a table of the 256
uniform outputs is used). ``SparseObservation`` starts from that fill and recomputes, with the same
float32 operations in the same order as the full resize, every output that reads a pixel that can
be anything else: fixed rectangles (score, walls, the HMOVE blank, the power-on ball, the two
paddle columns) and, per pooled frame, a small window at each of the ball's two columns.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxpong import render
from jaxpong.resize import AxisWindows, check_scale, resize_window, uniform_outputs
from jaxpong.state import EnvState

SLOTS = 3  # buffer 0 holds at most three frames (see the module docstring)


@struct.dataclass
class PooledFrames:
    states: EnvState  # each field with a leading axis of SLOTS
    valid: jax.Array  # bool[SLOTS]; the valid slots are a prefix


def single(state: EnvState) -> PooledFrames:
    """Buffer 0 after a grab: one frame."""
    states = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (SLOTS,) + jnp.shape(x)), state)
    return PooledFrames(states=states, valid=jnp.arange(SLOTS) == 0)


def union(pooled: PooledFrames, frame: EnvState, add) -> PooledFrames:
    """Buffer 0 max-pooled with buffer 1 (``frame``), where buffer 1 was grabbed this step (``add``).

    When buffer 1 was not grabbed this step it is already one of buffer 0's frames (or the zero
    buffer of a reset), and the maximum changes nothing.
    """
    slot = jnp.minimum(pooled.valid.sum(), SLOTS - 1)
    put = add & (jnp.arange(SLOTS) == slot)
    states = jax.tree_util.tree_map(
        lambda s, f: jnp.where(put.reshape((SLOTS,) + (1,) * (s.ndim - 1)), f, s), pooled.states, frame
    )
    return PooledFrames(states=states, valid=pooled.valid | put)


def _gray_palettes(pooled: PooledFrames):
    """uint8[SLOTS, 5]: each pooled frame's grey level of every colour role."""
    return jax.vmap(lambda s: render.role_palette(s, 3))(pooled.states)


def _level(pooled: PooledFrames, role: int):
    """Buffer 0's value where every pooled frame shows ``role``: the largest of their levels."""
    return jnp.where(pooled.valid, _gray_palettes(pooled)[:, role], jnp.uint8(0)).max()


def _max_over_frames(pooled: PooledFrames, draw):
    """Buffer 0 from its frames: the maximum of ``draw(state, grey_palette)`` over the valid ones."""
    each = jax.vmap(draw)(pooled.states, _gray_palettes(pooled))
    valid = pooled.valid.reshape((SLOTS,) + (1,) * (each.ndim - 1))
    return jnp.where(valid, each, jnp.uint8(0)).max(axis=0)


def pooled_pixels(pooled: PooledFrames, r, c, digits: bool = True):
    """Buffer 0's grayscale pixels at absolute rows ``r`` (h, 1) and columns ``c`` (1, w), uint8[h, w]."""
    return _max_over_frames(pooled, lambda s, palette: render.pixels(s, palette, r, c, digits))


def _row_class(r: int) -> str:
    """What a frame row can hold, whatever the state: the walls are one colour (the ball is drawn in
    it, the paddles only in the playfield), rows 21-23 only background, row 0 the HMOVE blank."""
    if render.TOP_WALL[0] <= r <= render.TOP_WALL[1] or render.BOTTOM_WALL[0] <= r <= render.BOTTOM_WALL[1]:
        return "wall"
    if render.SCORE_ROWS[1] < r < render.BALL_FIRST_ROW:
        return "blank"
    if r == 0:
        return "hmove"
    if render.SCORE_ROWS[0] <= r <= render.SCORE_ROWS[1]:
        return "score"
    return "any"


def fixed_pixels(pooled: PooledFrames, rows: np.ndarray, cols: np.ndarray):
    """Buffer 0's grayscale pixels on a static grid of consecutive absolute ``rows`` x consecutive
    ``cols``, each run of rows drawn by the cheapest rule that holds for it (``_row_class``): a wall
    or blank row is one level, the score rows only glyphs on background, the playfield the full
    ``render.pixels``."""
    c = jnp.arange(int(cols[0]), int(cols[-1]) + 1, dtype=jnp.int32)[None, :]
    pieces, start = [], 0
    classes = [_row_class(int(r)) for r in rows]
    while start < len(rows):
        end = start + 1
        while end < len(rows) and classes[end] == classes[start]:
            end += 1
        kind, n = classes[start], end - start
        r = jnp.arange(int(rows[start]), int(rows[end - 1]) + 1, dtype=jnp.int32)[:, None]
        if kind == "wall":
            piece = jnp.full((n, len(cols)), _level(pooled, render.WHITE), jnp.uint8)
        elif kind == "blank":
            piece = jnp.full((n, len(cols)), _level(pooled, render.BG), jnp.uint8)
        elif kind == "hmove":
            piece = jnp.where(c < 8, _level(pooled, render.BLACK), _level(pooled, render.BG)).astype(jnp.uint8)
        elif kind == "score":
            def score(state, palette):
                side = jnp.where(c < render.WIDTH // 2, palette[render.ENEMY], palette[render.PLAYER])
                return jnp.where(render._digits_lit(state, r, c), side, palette[render.BG])

            piece = _max_over_frames(pooled, score)
        else:
            piece = pooled_pixels(pooled, r, c, digits=False)
        pieces.append(piece)
        start = end
    return pieces[0] if len(pieces) == 1 else jnp.concatenate(pieces, axis=0)


def pooled_frame(pooled: PooledFrames, crop, grayscale: bool = True):
    """Buffer 0 itself, the crop's rows and columns: what gymnasium resizes."""
    top, bottom, left, right = crop
    draw = render.render_grayscale if grayscale else render.render
    return _max_over_frames(pooled, lambda s, _: draw(s, (top, bottom))[:, left:right])


# Absolute (first row, last row, first col, last col) of every fixed place that can differ from the
# background: the HMOVE blank, the score digits, the walls, the power-on ball, the paddle columns.
_FIXED = (
    (0, 0, 0, 7),
    (render.SCORE_ROWS[0], render.SCORE_ROWS[1], render.DIGIT_COLS[0], render.DIGIT_COLS[1] + 11),  # enemy's
    (render.SCORE_ROWS[0], render.SCORE_ROWS[1], render.DIGIT_COLS[2], render.DIGIT_COLS[3] + 11),  # player's
    render.TOP_WALL + (0, render.WIDTH - 1),
    render.BOTTOM_WALL + (0, render.WIDTH - 1),
    render.STALE_BALL[0] + render.STALE_BALL[1],
    render.PLAYFIELD + render.ENEMY_COLS,
    render.PLAYFIELD + render.PLAYER_COLS,
)
_BALL_ROWS = 5  # the ball spans rows ball_y-15 .. ball_y-11 at most (render.ball_rows)


def _merge(rects):
    """Merge output rectangles with the same columns whose rows overlap or touch."""
    out = []
    for r0, r1, c0, c1 in sorted(rects, key=lambda t: (t[2], t[3], t[0])):
        if out and out[-1][2:] == (c0, c1) and r0 <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], r1), c0, c1)
        else:
            out.append((r0, r1, c0, c1))
    return out


class SparseObservation:
    """The grayscale observation ``cv2.resize(buffer0[crop], (ow, oh), INTER_AREA)`` computed from
    the pooled frames' states, recomputing only the outputs a sprite can touch (module docstring)."""

    def __init__(self, crop, out_shape):
        self.crop = top, bottom, left, right = crop
        h, w = bottom - top, right - left
        check_scale((h, w), out_shape)
        self.out_shape = oh, ow = out_shape
        self.rows, self.cols = AxisWindows(h, oh), AxisWindows(w, ow)
        uniform = uniform_outputs(self.rows, self.cols)
        levels_are_uniform = (uniform == np.arange(256, dtype=np.uint8)[:, None, None]).all()
        self.uniform = None if levels_are_uniform else uniform

        rects = []
        for r0, r1, c0, c1 in _FIXED:
            r0, r1 = max(r0, top) - top, min(r1, bottom - 1) - top
            c0, c1 = max(c0, left) - left, min(c1, right - 1) - left
            if r0 <= r1 and c0 <= c1:
                rects.append(self.rows.outputs_of(r0, r1 + 1) + self.cols.outputs_of(c0, c1 + 1))
        self.fixed = [(self.rows.static(r0, r1), self.cols.static(c0, c1), (r0, c0)) for r0, r1, c0, c1 in _merge(rects)]

        self.ball_h = min(self.rows.span(min(_BALL_ROWS, h)), oh)
        self.ball_w = min(self.cols.span(1), ow)
        self.ball_rows = self.rows.window(self.ball_h)
        self.ball_cols = self.cols.window(self.ball_w)

    def __call__(self, pooled: PooledFrames, limit):
        top, bottom, left, right = self.crop
        h, w = bottom - top, right - left
        oh, ow = self.out_shape
        background = _level(pooled, render.BG)
        if self.uniform is None:
            out = jnp.full(self.out_shape, background, jnp.uint8)
        else:
            out = jnp.asarray(self.uniform)[background]

        for (rs0, rlen, rrel, rw), (cs0, clen, crel, cw), (d0, e0) in self.fixed:
            rows = np.arange(top + rs0, top + rs0 + rlen)
            cols = np.arange(left + cs0, left + cs0 + clen)
            src = fixed_pixels(pooled, rows, cols).astype(jnp.float32)
            part = resize_window(src, rrel, rw, crel, cw, limit)
            out = out.at[d0 : d0 + part.shape[0], e0 : e0 + part.shape[1]].set(part)

        # The ball windows: one per pooled frame and ball column, computed as one batch.
        row_s0, row_len, row_rel, row_w = self.ball_rows
        col_s0, col_len, col_rel, col_w = self.ball_cols
        ball_cols = jax.vmap(lambda st: render.ball_rows(st)[0])(pooled.states)  # (SLOTS, 2)
        a = jnp.clip(pooled.states.ball_y - 15 - top, 0, h - 1)
        d0 = jnp.repeat(jnp.clip(jnp.asarray(self.rows.first)[a], 0, oh - self.ball_h), 2)
        x = jnp.clip(ball_cols.reshape(-1) - left, 0, w - 1)
        e0 = jnp.clip(jnp.asarray(self.cols.first)[x], 0, ow - self.ball_w)
        digits = top <= render.SCORE_ROWS[1]

        def ball_window(d0, e0):
            r = top + jnp.asarray(row_s0)[d0] + jnp.arange(row_len, dtype=jnp.int32)[:, None]
            c = left + jnp.asarray(col_s0)[e0] + jnp.arange(col_len, dtype=jnp.int32)[None, :]
            src = pooled_pixels(pooled, r, c, digits=digits).astype(jnp.float32)
            tables = (jnp.asarray(row_rel)[d0], jnp.asarray(row_w)[d0], jnp.asarray(col_rel)[e0], jnp.asarray(col_w)[e0])
            return resize_window(src, *tables, limit)

        parts = jax.vmap(ball_window)(d0, e0)
        for i in range(parts.shape[0]):
            out = jax.lax.dynamic_update_slice(out, parts[i], (d0[i], e0[i]))
        return out
