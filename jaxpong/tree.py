"""Pytree helpers shared by the game and its wrappers."""

import jax
import jax.numpy as jnp


def select_tree(pred, on_true, on_false):
    """Element-wise ``where`` over two pytrees of the same structure (``pred`` broadcasts)."""
    return jax.tree_util.tree_map(
        lambda a, b: jnp.where(jnp.reshape(pred, pred.shape + (1,) * (a.ndim - pred.ndim)), a, b),
        on_true,
        on_false,
    )
