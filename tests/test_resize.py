"""The sparse INTER_AREA observation against the full resize and against OpenCV, on pooled frames made
of random game states (sprites at every edge, the ball in the wrap column, paddles half hidden,
attract colours, one to three pooled frames)."""

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpong import pooled as P
from jaxpong import render
from jaxpong.resize import AreaResize, AxisWindows, uniform_outputs
from test_render import _random_states

CASES = [
    ((34, 194, 0, 160), (84, 84)),  # PongDQN-v0: the playfield
    ((0, 210, 0, 160), (84, 84)),  # gymnasium's AtariPreprocessing: the whole screen
    ((0, 210, 0, 160), (64, 48)),
    ((10, 200, 5, 150), (50, 70)),  # a crop that cuts through walls, digits and paddle columns
    ((30, 60, 0, 160), (11, 84)),
]


def _random_pooled(seed, n):
    states = jax.tree_util.tree_map(lambda x: x.reshape(n, P.SLOTS), _random_states(seed, n * P.SLOTS))
    count = np.random.default_rng(seed).integers(1, P.SLOTS + 1, n)
    return P.PooledFrames(states=states, valid=np.arange(P.SLOTS)[None] < count[:, None])


@pytest.mark.parametrize("crop, out_shape", CASES)
def test_sparse_observation_is_cv2_of_the_pooled_frame(crop, out_shape):
    pooled = _random_pooled(1, 1500)
    sparse = P.SparseObservation(crop, out_shape)
    ours = np.asarray(jax.jit(jax.vmap(sparse, in_axes=(0, None)))(pooled, jnp.float32(np.inf)))
    frames = np.asarray(jax.jit(jax.vmap(lambda p: P.pooled_frame(p, crop)))(pooled))
    oh, ow = out_shape
    theirs = np.stack([cv2.resize(f, (ow, oh), interpolation=cv2.INTER_AREA) for f in frames])
    np.testing.assert_array_equal(ours, theirs)
    full = jax.jit(jax.vmap(AreaResize(frames.shape[1:], out_shape), in_axes=(0, None)))
    np.testing.assert_array_equal(ours, np.asarray(full(frames, jnp.float32(np.inf))))


def test_pooled_pixels_are_the_maximum_of_the_frames():
    pooled = _random_pooled(2, 300)
    frames = np.asarray(jax.jit(jax.vmap(lambda p: P.pooled_frame(p, (0, 210, 0, 160))))(pooled))
    each = np.asarray(jax.jit(jax.vmap(jax.vmap(render.render_grayscale)))(pooled.states))
    expected = np.where(np.asarray(pooled.valid)[:, :, None, None], each, 0).max(axis=1)
    np.testing.assert_array_equal(frames, expected)
    r, c = jnp.arange(20, 60)[:, None], jnp.arange(150, 160)[None, :]  # score, wall, ball wrap column
    window = np.asarray(jax.jit(jax.vmap(lambda p: P.pooled_pixels(p, r, c)))(pooled))
    np.testing.assert_array_equal(window, expected[:, 20:60, 150:160])


def test_uniform_images_resize_to_their_level_as_opencv_does():
    """The fill the sparse observation starts from: numpy's float32 replay of the resize on uniform
    images, against OpenCV itself."""
    for (h, w), (oh, ow) in [((160, 160), (84, 84)), ((210, 160), (84, 84)), ((190, 145), (50, 70))]:
        table = uniform_outputs(AxisWindows(h, oh), AxisWindows(w, ow))
        for level in (0, 1, 87, 127, 147, 236, 255):
            image = np.full((h, w), level, np.uint8)
            np.testing.assert_array_equal(table[level], cv2.resize(image, (ow, oh), interpolation=cv2.INTER_AREA))


def test_union_keeps_every_frame_gymnasium_pools():
    """Buffer 0 after an episode ends on the last frame of a skip: the last step's two frames and this
    step's second-to-last (three slots), and nothing is added when buffer 1 was not grabbed."""
    states = _random_states(3, 3)
    frame = lambda i: jax.tree_util.tree_map(lambda x: x[i], states)
    pooled = P.union(P.single(frame(0)), frame(1), jnp.bool_(True))
    assert np.asarray(pooled.valid).tolist() == [True, True, False]
    same = P.union(pooled, frame(1), jnp.bool_(False))
    assert np.asarray(same.valid).tolist() == [True, True, False]
    three = P.union(pooled, frame(2), jnp.bool_(True))
    assert np.asarray(three.valid).tolist() == [True, True, True]
    np.testing.assert_array_equal(np.asarray(three.states.ball_x), np.asarray(states.ball_x))
