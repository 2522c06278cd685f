"""OpenCV's INTER_AREA downscale, bit for bit: the full resize, and a sparse one that recomputes only
the output pixels a sprite can touch.

OpenCV accumulates in float32, in a fixed order: each source row is resized horizontally (products
added in source order), then the rows are added with their vertical weights, then rounded half to
even. ``resize_window`` does exactly those float32 operations in that order for any rectangle of
outputs, given the source pixels under it; the full resize is the one window that covers everything,
and the sparse resize is a handful of small windows over a constant fill. Both therefore give the
same bits by construction, and both are tested against ``cv2.resize``.

Fused multiply-adds: XLA's CPU backend lets LLVM contract a multiply feeding an add into one FMA
(rounded once), which flips ties. Each product is passed through ``where(x > limit, 0, x)`` with a
``limit`` (+inf) that the compiler cannot know, so the product must be rounded to float32 before it
is added. A guard on a fact the compiler can prove (``isnan`` of the product of a uint8 and a
constant) is folded away, and the contraction comes back.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def area_resize_table(n_in: int, n_out: int):
    """OpenCV's INTER_AREA table for one axis of a non-integer downscale (``computeResizeAreaTab``):
    for each output index, up to ``k`` (source index, float32 weight) pairs in source order, padded
    with (0, 0). Overlaps under 1e-3 of a pixel are dropped, as OpenCV drops them."""
    if n_out > n_in:
        raise ValueError(f"INTER_AREA is reproduced for downscaling only, got {n_in} -> {n_out}")
    scale = n_in / n_out
    entries = []
    for d in range(n_out):
        fsx1 = d * scale
        fsx2 = fsx1 + scale
        cell = min(scale, n_in - fsx1)
        sx1, sx2 = int(np.ceil(fsx1)), int(np.floor(fsx2))
        sx2 = min(sx2, n_in - 1)
        sx1 = min(sx1, sx2)
        row = []
        if sx1 - fsx1 > 1e-3:
            row.append((sx1 - 1, (sx1 - fsx1) / cell))
        for sx in range(sx1, sx2):
            row.append((sx, 1.0 / cell))
        if fsx2 - sx2 > 1e-3:
            row.append((sx2, min(min(fsx2 - sx2, 1.0), cell) / cell))
        entries.append(row)
    k = max(len(row) for row in entries)
    index = np.zeros((n_out, k), np.int32)
    weight = np.zeros((n_out, k), np.float32)
    for d, row in enumerate(entries):
        for j, (src, w) in enumerate(row):
            index[d, j], weight[d, j] = src, np.float32(w)
    return index, weight


def check_scale(in_shape, out_shape):
    (h, w), (oh, ow) = in_shape, out_shape
    if h % oh == 0 and w % ow == 0:
        raise ValueError(
            f"resize {tuple(in_shape)} -> {tuple(out_shape)} has integer scale factors, for which OpenCV's "
            f"INTER_AREA takes its fast path; pick a crop or screen size with a non-integer ratio"
        )


def opaque_inf(anchor):
    """+inf as a value computed from ``anchor`` at run time (an int array the caller knows is never
    negative, such as a frame counter), so the FMA guard cannot be folded."""
    return jnp.where(jnp.asarray(anchor).reshape(-1)[0] < 0, jnp.float32(0), jnp.float32(jnp.inf))


def _rounded(x, limit):
    return jnp.where(x > limit, jnp.float32(0), x)


def _take(x, index, axis):
    """``jnp.take(x, index, axis)``; a static ``index`` becomes a few strided slices (one per run of
    constant stride), which the CPU reads as contiguous rows instead of a per-element gather."""
    if not isinstance(index, np.ndarray):
        return jnp.take(x, index, axis=axis)
    pieces, start = [], 0
    while start < len(index):
        end = start + 1
        stride = int(index[end] - index[start]) if end < len(index) else 1
        while end < len(index) and stride > 0 and index[end] - index[end - 1] == stride:
            end += 1
        if stride <= 0:
            stride, end = 1, start + 1
        pieces.append(jax.lax.slice_in_dim(x, int(index[start]), int(index[end - 1]) + 1, stride, axis))
        start = end
    return pieces[0] if len(pieces) == 1 else jnp.concatenate(pieces, axis=axis)


def contiguous_taps(index, weight, n_in):
    """The table with each zero-weight (padding) tap moved next to the output's real taps: a tap of
    weight 0 adds +0.0 wherever it reads, and in place it keeps the runs of ``_take`` long."""
    taps = np.minimum(index[:, :1] + np.arange(index.shape[1])[None, :], n_in - 1).astype(np.int32)
    return np.where(weight > 0, index, taps), weight


def resize_window(src, row_index, row_weight, col_index, col_weight, limit):
    """INTER_AREA outputs for a rectangle: ``src`` float32[h, w(, C)] holds every source pixel the
    outputs read, ``row_index`` / ``col_index`` (outputs, taps) index into ``src`` (padded taps have
    weight 0), and the result is uint8[outputs_rows, outputs_cols(, C)]. Static (numpy) tables run
    the horizontal pass on the transposed source, so both passes slice major axes."""
    static = isinstance(col_index, np.ndarray) and isinstance(row_index, np.ndarray)
    col_weight, row_weight = jnp.asarray(col_weight), jnp.asarray(row_weight)
    extra = (1,) * (src.ndim - 2)
    # Horizontal: buf[:, d] = ((S[:, i0] * w0) + S[:, i1] * w1) + ...
    cols_first = jnp.swapaxes(src, 0, 1) if static else src
    col_axis = 0 if static else 1
    col_w = col_weight.reshape((col_weight.shape[0], 1) + extra + (-1,) if static else (1, col_weight.shape[0]) + extra + (-1,))
    buf = None
    for j in range(col_index.shape[1]):
        term = _rounded(_take(cols_first, col_index[:, j], col_axis) * col_w[..., j], limit)
        buf = term if buf is None else buf + term
    if static:
        buf = jnp.swapaxes(buf, 0, 1)
    # Vertical: out[d] = ((beta0 * buf[r0]) + beta1 * buf[r1]) + ...
    row_w = row_weight.reshape((row_weight.shape[0], 1) + extra + (-1,))
    out = None
    for j in range(row_index.shape[1]):
        term = _rounded(row_w[..., j] * _take(buf, row_index[:, j], 0), limit)
        out = term if out is None else out + term
    return jnp.clip(jnp.rint(out), 0, 255).astype(jnp.uint8)


class AreaResize:
    """``cv2.resize(image, (ow, oh), interpolation=INTER_AREA)`` for a fixed non-integer downscale,
    the whole image: the reference path (and the one RGB observations take)."""

    def __init__(self, in_shape: tuple[int, int], out_shape: tuple[int, int]):
        check_scale(in_shape, out_shape)
        self.in_shape, self.out_shape = tuple(in_shape), tuple(out_shape)
        self.rows = contiguous_taps(*area_resize_table(in_shape[0], out_shape[0]), in_shape[0])
        self.cols = contiguous_taps(*area_resize_table(in_shape[1], out_shape[1]), in_shape[1])

    def __call__(self, image, limit):
        """uint8[H, W] or uint8[H, W, C] -> uint8 resized. ``limit`` is +inf known only at run time
        (``opaque_inf``, or an argument of the jitted caller): the FMA guard."""
        src = jnp.asarray(image).astype(jnp.float32)
        return resize_window(src, *self.rows, *self.cols, limit)


def _touched(index, weight, n_in):
    """For each source index, the first and last output whose nonzero-weight taps read it."""
    first = np.full(n_in, index.shape[0], np.int64)
    last = np.full(n_in, -1, np.int64)
    for d in range(index.shape[0]):
        for src in index[d][weight[d] > 0]:
            first[src] = min(first[src], d)
            last[src] = max(last[src], d)
    if (last < 0).any():
        raise ValueError("INTER_AREA table leaves a source pixel unread")  # cannot happen for a downscale
    return first, last


class AxisWindows:
    """One axis of the sparse resize: which outputs a span of sources touches, and the taps of any
    run of ``size`` consecutive outputs relative to the start of the sources they read."""

    def __init__(self, n_in: int, n_out: int):
        self.index, self.weight = area_resize_table(n_in, n_out)
        self.n_in, self.n_out = n_in, n_out
        self.first, self.last = _touched(self.index, self.weight, n_in)
        nonzero = self.weight > 0
        self.src_lo = np.where(nonzero, self.index, n_in).min(axis=1)
        self.src_hi = np.where(nonzero, self.index, -1).max(axis=1)

    def outputs_of(self, lo: int, hi: int):
        """Static: the outputs (first, end) that read any source in ``lo..hi-1``."""
        return int(self.first[lo]), int(self.last[hi - 1]) + 1

    def span(self, span_len: int):
        """Static: the most outputs any ``span_len`` consecutive sources touch."""
        return int(max(self.last[a + span_len - 1] - self.first[a] + 1 for a in range(self.n_in - span_len + 1)))

    def window(self, size: int):
        """Tables for runs of ``size`` outputs starting at each ``d0`` in ``0..n_out-size``: source
        start ``s0[d0]``, source length ``length`` (static), taps relative to ``s0``."""
        starts = np.arange(self.n_out - size + 1)
        s0 = self.src_lo[starts]
        length = int((self.src_hi[starts + size - 1] - s0).max()) + 1
        rel = self.index[starts[:, None] + np.arange(size)[None, :]] - s0[:, None, None]
        w = self.weight[starts[:, None] + np.arange(size)[None, :]]
        rel = np.where(w > 0, rel, 0).astype(np.int32)
        return s0.astype(np.int32), length, rel, w

    def static(self, lo: int, hi: int):
        """Tables for outputs ``lo..hi-1``: source start, source length, relative taps, weights."""
        s0 = int(self.src_lo[lo])
        length = int(self.src_hi[hi - 1]) - s0 + 1
        w = self.weight[lo:hi]
        rel, w = contiguous_taps(np.where(w > 0, self.index[lo:hi] - s0, 0).astype(np.int32), w, length)
        return s0, length, rel, w


def uniform_outputs(rows: AxisWindows, cols: AxisWindows):
    """uint8[256, oh, ow]: the resize of a uniform image of each grey level, computed with the
    float32 operations (in order) the resize does, in numpy (which never contracts to FMAs)."""
    g = np.arange(256, dtype=np.float32)[:, None]
    buf = np.zeros((256, cols.n_out), np.float32)
    for j in range(cols.index.shape[1]):
        buf = buf + (g * cols.weight[:, j][None, :]).astype(np.float32)
    out = np.zeros((256, rows.n_out, cols.n_out), np.float32)
    for j in range(rows.index.shape[1]):
        out = out + (rows.weight[:, j][None, :, None] * buf[:, None, :]).astype(np.float32)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)
