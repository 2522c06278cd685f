"""``RowPacking``: a pytree of row-major leaves as a few arrays, and back."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpong.tree import RowPacking


def _tree(rows):
    r = np.arange(rows)
    return {
        "frames": jnp.asarray(np.arange(rows * 300, dtype=np.uint8).reshape(rows, 3, 100)),  # large: alone
        "x": jnp.asarray(r, jnp.int32),
        "pair": (jnp.asarray(np.stack([r, -r], 1), jnp.int32), jnp.asarray(r % 2 == 0)),
        "grid": jnp.asarray(np.arange(rows * 6, dtype=np.int32).reshape(rows, 2, 3) * 7),
        "flag": jnp.asarray(r > 1),
    }


def test_packing_groups_small_leaves_by_dtype_and_leaves_large_ones_alone():
    tree = _tree(4)
    packing = RowPacking.of(tree)
    packed = packing.pack(tree)
    # Leaves in flattening order: flag, frames, grid, pair[0], pair[1], x; the large one first.
    assert [(p.shape, np.dtype(p.dtype)) for p in packed] == [((4, 3, 100), np.uint8), ((4, 2), np.bool_),
                                                             ((4, 6 + 2 + 1), np.int32)]
    assert packed[0] is tree["frames"]
    np.testing.assert_array_equal(packed[1], [[False, True], [False, False], [True, True], [True, False]])
    np.testing.assert_array_equal(packed[2][1], [42, 49, 56, 63, 70, 77, 1, -1, 1])


def test_unpack_inverts_pack_for_any_number_of_rows():
    packing = RowPacking.of(_tree(4))
    for rows in (1, 4, 7):
        tree = _tree(rows)
        back = packing.unpack(packing.pack(tree))
        assert jax.tree_util.tree_structure(back) == jax.tree_util.tree_structure(tree)
        for a, b in zip(jax.tree_util.tree_leaves(back), jax.tree_util.tree_leaves(tree), strict=True):
            assert a.dtype == b.dtype and a.shape == b.shape
            np.testing.assert_array_equal(a, b)


def test_a_row_written_packed_is_the_row_of_the_tree():
    """What ``VectorEnv``'s reset does: rows of a table written into a state, packed."""
    table, state = _tree(5), _tree(3)
    packing = RowPacking.of(state)
    written = packing.unpack(tuple(x.at[1].set(t[4]) for x, t in zip(packing.pack(state), packing.pack(table))))
    for a, s, t in zip(jax.tree_util.tree_leaves(written), jax.tree_util.tree_leaves(state), jax.tree_util.tree_leaves(table)):
        np.testing.assert_array_equal(a[1], t[4])
        np.testing.assert_array_equal(a[::2], s[::2])


def test_a_leaf_without_the_shared_row_axis_is_named():
    tree = _tree(4)
    with pytest.raises(ValueError, match=r"same leading row axis; got shapes .*\['x'\]: \(\)"):
        RowPacking.of({**tree, "x": jnp.int32(3)})
    with pytest.raises(ValueError, match=r"\['flag'\]: \(3,\)"):
        RowPacking.of({**tree, "flag": jnp.zeros(3, bool)})
