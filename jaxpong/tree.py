"""Pytree helpers shared by the game and its wrappers."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np


def select_tree(pred, on_true, on_false):
    """Element-wise ``where`` over two pytrees of the same structure (``pred`` broadcasts)."""
    return jax.tree_util.tree_map(
        lambda a, b: jnp.where(jnp.reshape(pred, pred.shape + (1,) * (a.ndim - pred.ndim)), a, b),
        on_true,
        on_false,
    )


@dataclasses.dataclass(frozen=True)
class RowPacking:
    """A pytree of leaves with a leading row axis, ``(rows, ...)``, as a few arrays: the small leaves
    of one dtype side by side in one ``(rows, width)`` array; each large leaf stays an array of its
    own, as it is.

    Why: an env's state is ~90 small leaves (the game's registers, the pooled states), and XLA:CPU
    compiles ops per leaf. A ``lax.while_loop`` that writes one row of every leaf took 18.7 s to
    compile on a 2-vCPU Zen 3, and 1.8 s with the leaves packed. Large leaves (a frame stack) are
    not copied, so packing costs a few hundred bytes per row.
    """

    treedef: object
    groups: tuple  # (leaf indices, packed?) per array
    shapes: tuple  # each leaf's shape after its row axis

    @classmethod
    def of(cls, tree, small: int = 256) -> RowPacking:
        """The packing of ``tree``'s structure: leaves of at most ``small`` elements per row are packed."""
        flat, treedef = jax.tree_util.tree_flatten_with_path(tree)
        paths, leaves = [jax.tree_util.keystr(path) for path, _ in flat], [leaf for _, leaf in flat]
        rows = {np.shape(leaf)[0] if np.ndim(leaf) else None for leaf in leaves}
        if None in rows or len(rows) > 1:
            found = ", ".join(f"{path or 'the tree'}: {np.shape(leaf)}" for path, leaf in zip(paths, leaves))
            raise ValueError(f"RowPacking needs every leaf to have the same leading row axis; got shapes {found}")
        shapes = tuple(tuple(leaf.shape[1:]) for leaf in leaves)
        by_dtype: dict = {}
        alone = []
        for i, leaf in enumerate(leaves):
            if int(np.prod(shapes[i], dtype=int)) <= small:
                by_dtype.setdefault(jnp.dtype(leaf.dtype), []).append(i)
            else:
                alone.append(((i,), False))
        return cls(treedef, tuple(alone) + tuple((tuple(ix), True) for ix in by_dtype.values()), shapes)

    def pack(self, tree) -> tuple:
        """``tree`` (of this structure, any number of rows) as one array per group."""
        leaves = self.treedef.flatten_up_to(tree)
        return tuple(jnp.concatenate([leaves[i].reshape(leaves[i].shape[0], -1) for i in indices], axis=1)
                     if packed else leaves[indices[0]] for indices, packed in self.groups)

    def unpack(self, arrays):
        """The tree that ``pack`` made ``arrays`` from."""
        leaves = [None] * len(self.shapes)
        for array, (indices, packed) in zip(arrays, self.groups, strict=True):
            if not packed:
                leaves[indices[0]] = array
                continue
            start = 0
            for i in indices:
                width = int(np.prod(self.shapes[i], dtype=int))
                leaves[i] = array[:, start : start + width].reshape(array.shape[:1] + self.shapes[i])
                start += width
        return self.treedef.unflatten(leaves)
