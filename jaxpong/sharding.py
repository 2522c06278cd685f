"""One device's share of a batch that is split evenly across the devices of a mesh axis.

Code that runs under ``shard_map`` draws its random numbers for the *whole* batch (all envs, all
samples) and keeps its own contiguous slice. Random streams then do not depend on how many devices
share the work, so a run on D devices computes what a run on one device computes (up to the order
of floating-point sums in collectives), which is what makes scaling out testable.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class Shards:
    """``count`` equal shards along mesh axis ``axis_name``; ``Shards()`` is the unsharded case."""

    axis_name: str | None = None
    count: int = 1

    def __post_init__(self):
        if self.count < 1 or (self.count > 1 and self.axis_name is None):
            raise ValueError(f"invalid Shards(axis_name={self.axis_name!r}, count={self.count}): "
                             "count must be >= 1, and a sharded axis needs a name")

    def local(self, size: int) -> int:
        """This device's part of ``size`` items; the size must split evenly."""
        if size % self.count:
            raise ValueError(f"{size} items do not split evenly across {self.count} devices")
        return size // self.count

    def index(self):
        return 0 if self.count == 1 else jax.lax.axis_index(self.axis_name)

    def take(self, x, axis: int = 0):
        """This device's contiguous slice of a whole-batch array ``x`` along ``axis``."""
        if self.count == 1:
            return x
        n = self.local(x.shape[axis])
        return jax.lax.dynamic_slice_in_dim(x, self.index() * n, n, axis=axis)

    def mean(self, x):
        """Mean over the shards of a per-shard value (``x`` itself when unsharded)."""
        return x if self.count == 1 else jax.lax.pmean(x, self.axis_name)

    def combine(self, tree):
        """Sum per-device parts in one all-reduce: int32 leaves are added, and every other leaf must
        be non-zero on at most one device (each device fills in its own elements).

        XLA splits an all-reduce of mixed dtypes into one per dtype, which may then run at the same
        time; on CPU, devices waiting at different collectives can hold all of the shared thread
        pool's threads (a deadlock seen on 2 cores). So every leaf travels as int32 words of its
        bytes, concatenated: for disjoint parts adding the words is exact in any dtype.
        """
        if self.count == 1:
            return tree
        leaves, treedef = jax.tree_util.tree_flatten(tree)
        words, layout = [], []
        for x in leaves:
            x = jnp.asarray(x)
            raw = x.astype(jnp.uint8) if x.dtype == jnp.bool_ else x
            b = jax.lax.bitcast_convert_type(raw, jnp.uint8).reshape(-1) if raw.dtype.itemsize > 1 else raw.reshape(-1).astype(jnp.uint8)
            pad = -b.size % 4
            b = jnp.pad(b, (0, pad))
            words.append(jax.lax.bitcast_convert_type(b.reshape(-1, 4), jnp.int32))
            layout.append((x.shape, x.dtype, raw.dtype, b.size - pad))
        summed = jax.lax.psum(jnp.concatenate(words), self.axis_name)
        out, start = [], 0
        for shape, dtype, raw_dtype, nbytes in layout:
            n = (nbytes + 3) // 4
            b = jax.lax.bitcast_convert_type(summed[start : start + n], jnp.uint8).reshape(-1)[:nbytes]
            start += n
            size = jnp.dtype(raw_dtype).itemsize
            v = jax.lax.bitcast_convert_type(b.reshape(-1, size), raw_dtype) if size > 1 else b.astype(raw_dtype)
            out.append(v.reshape(shape).astype(dtype))
        return jax.tree_util.tree_unflatten(treedef, out)
