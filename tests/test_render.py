"""The renderer on thousands of states placed into ALE with ``setRAM``, pixel for pixel.

Each sample restores one of a few dozen in-play ALE states (different paddle resistances and frame
parities, so both pot readings occur), writes ball position, paddles and scores into RAM, lets ALE
draw one frame, and compares ALE's picture with jaxpong's render of the state read back from ALE.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import reference_render
from env import ale as bridge
from jaxpong import env as jenv
from jaxpong import render as jrender
from jaxpong.state import PADDLE_DEFAULT, initial_state

SAMPLES = 2400
BATCH = 400


def _digit_pointers(score):
    return 202 + 5 * (score % 10), 202 + 5 * (score // 10)


def _bases(ale, action_set, rng, count=300):
    """In-play ALE states from natural play, so the ball's horizontal position (which the TIA
    keeps by relative motion, not from RAM) is consistent; near the goals (the wrap at column 0
    included) every frame is kept. Each comes with the resistance its last action left."""
    track = bridge.make_tracking_policy(fire_prob=0.7)

    def policy(ram):
        # Miss the fastest balls now and then, so the ball runs on to x = 208 (column 159 and 0).
        if ram[58] == 256 - 4 and ram[49] > 150 and rng.random() < 0.9:
            return 2 if ram[51] > 120 else 3  # away from the middle
        return track(ram, rng)

    bases, resistance, t = [], PADDLE_DEFAULT, 0
    while len(bases) < count:
        action = policy(ale.getRAM())
        ale.act(action_set[action])
        resistance = bridge.next_resistance(resistance, action)
        t += 1
        ram = ale.getRAM()
        near_goal = ram[49] >= 196 or ram[49] <= 60
        if ram[11] == 0 and ram[54] != 0 and (near_goal or t % 11 == 0):
            bases.append((ale.cloneState(), resistance))
        if ale.game_over():
            ale.reset_game()
            resistance = PADDLE_DEFAULT
    return bases


def _placements(rng, n):
    """Ball rows anywhere, paddles anywhere (half hidden in the walls included), every score 0-21
    on both sides. The enemy's y is kept even, as the AI's 2-pixel steps from 128 keep it."""
    i = np.arange(n)
    y = rng.integers(38, 216, n)
    enemy = 2 * rng.integers(0, 116, n)
    enemy[i % 7 == 0] = 2 * rng.integers(15, 25, (i % 7 == 0).sum())  # partly hidden at the top
    enemy[i % 7 == 1] = 2 * rng.integers(94, 106, (i % 7 == 1).sum())  # partly hidden at the bottom
    player = rng.integers(38, 204, n)
    player[i % 5 == 0] = rng.integers(38, 52, (i % 5 == 0).sum())
    player[i % 5 == 1] = rng.integers(190, 204, (i % 5 == 1).sum())
    score_enemy = i % 22
    score_player = (i * 7 + 3) % 22
    return y, enemy, player, score_enemy, score_player


def _shown_score(ram, ones, tens):
    return 10 * ((int(ram[tens]) - 202) // 5) + (int(ram[ones]) - 202) // 5


@pytest.fixture(scope="module")
def placed_states():
    """Place, let ALE run one frame (so the TIA's vertical delay follows the new ball row), then
    compare the second frame. Its digits come from the score pointers, placed after the first
    frame: a score of 21 in RAM would end the game, and ALE stops emulating at the end."""
    env, ale = bridge.make_ale(seed=0)
    action_set = bridge.ale_action_set(env)
    rng = np.random.default_rng(1234)
    bases = _bases(ale, action_set, rng)
    states, rgb, gray = [], [], []
    for y, e, p, se, sp in zip(*_placements(rng, SAMPLES)):
        snapshot, resistance = bases[int(rng.integers(len(bases)))]
        ale.restoreState(snapshot)
        for index, value in [(54, y), (21, e), (60, p), (13, min(se, 19)), (14, min(sp, 19))]:
            ale.setRAM(index, int(value))
        ale.act(action_set[0])
        for (ones, tens), score in [((69, 73), se), ((71, 75), sp)]:
            lo_ones, lo_tens = _digit_pointers(int(score))
            ale.setRAM(ones, lo_ones)
            ale.setRAM(tens, lo_tens)
        ale.act(action_set[0])
        assert not ale.game_over()
        state = bridge.state_from_ale(ale, resistance, fire_latch=False)
        state = state.replace(shown_score_enemy=np.int32(se), shown_score_player=np.int32(sp))
        states.append(state)
        rgb.append(ale.getScreenRGB())
        gray.append(ale.getScreenGrayscale())
    batch = jax.tree_util.tree_map(lambda *leaves: np.stack(leaves), *states)
    return batch, np.stack(rgb), np.stack(gray)


def _in_batches(fn, batch, n):
    out = []
    for start in range(0, n, BATCH):
        part = jax.tree_util.tree_map(lambda a: a[start : start + BATCH], batch)
        out.append(np.asarray(fn(part)))
    return np.concatenate(out)


def test_placed_states_cover_what_they_should(placed_states):
    batch, _, _ = placed_states
    cols = (np.asarray(batch.ball_x) - 49) % 160
    assert (cols == 159).any()  # second pixel at column 0
    assert set(np.asarray(batch.shown_score_enemy)) == set(range(22))
    assert set(np.asarray(batch.shown_score_player)) == set(range(22))
    assert set(np.asarray(batch.pot_reading)) > {110}  # both pot readings drive the ball-row rule
    enemy_top = np.asarray(batch.enemy_y) - 15
    assert ((enemy_top < 34) & (enemy_top + 15 >= 34)).any()
    assert ((enemy_top <= 193) & (enemy_top + 15 > 193)).any()


def test_rgb_render_matches_ale_on_placed_states(placed_states):
    batch, rgb, _ = placed_states
    ours = _in_batches(jax.jit(jax.vmap(jenv.render)), batch, SAMPLES)
    bad = np.flatnonzero((ours != rgb).any(axis=(1, 2, 3)))
    assert bad.size == 0, f"{bad.size} of {SAMPLES} frames differ, first at sample {bad[:5]}"


def test_grayscale_render_matches_ale_on_placed_states(placed_states):
    batch, _, gray = placed_states
    ours = _in_batches(jax.jit(jax.vmap(jenv.render_grayscale)), batch, SAMPLES)
    bad = np.flatnonzero((ours != gray).any(axis=(1, 2)))
    assert bad.size == 0, f"{bad.size} of {SAMPLES} frames differ, first at sample {bad[:5]}"


@pytest.mark.parametrize("rows", [(34, 194), (0, 21), (15, 40), (190, 210)])
def test_row_ranges_are_the_rows_of_ales_frame(placed_states, rows):
    """A crop draws only the rows it keeps, and they are ALE's rows."""
    batch, rgb, gray = placed_states
    lo, hi = rows
    ours = _in_batches(jax.jit(jax.vmap(lambda s: jrender.render_grayscale(s, rows))), batch, SAMPLES)
    np.testing.assert_array_equal(ours, gray[:, lo:hi])
    ours = _in_batches(jax.jit(jax.vmap(lambda s: jrender.render(s, rows))), batch, SAMPLES)
    np.testing.assert_array_equal(ours, rgb[:, lo:hi])


def test_pixel_windows_are_ales_pixels(placed_states):
    """``render.pixels`` on windows anywhere (score rows, walls, the wrap column) gives ALE's pixels."""
    batch, _, gray = placed_states
    rng = np.random.default_rng(7)
    r0 = rng.integers(0, 210 - 9, SAMPLES).astype(np.int32)
    c0 = rng.integers(0, 160 - 7, SAMPLES).astype(np.int32)
    c0[::5] = 153  # the last columns, where the ball's second pixel wraps to column 0

    def window(s, r, c):
        return jrender.pixels(s, jrender.role_palette(s, 3), r + jnp.arange(9)[:, None], c + jnp.arange(7)[None, :])

    ours = np.asarray(jax.jit(jax.vmap(window))(batch, r0, c0))
    expected = np.stack([gray[i, r0[i] : r0[i] + 9, c0[i] : c0[i] + 7] for i in range(SAMPLES)])
    np.testing.assert_array_equal(ours, expected)


def _random_states(seed, n):
    """Game states well outside play: any ball position and row (the wrap column included), any
    paddle place (half in the walls), every score, attract colours, the stale power-on ball."""
    rng = np.random.default_rng(seed)
    base = jax.tree_util.tree_map(lambda x: np.broadcast_to(np.asarray(x), (n,)).copy(), initial_state())
    ints = lambda lo, hi: rng.integers(lo, hi, n).astype(np.int32)
    return base.replace(
        ball_x=ints(0, 256), ball_y=np.where(rng.random(n) < 0.05, 0, ints(0, 240)).astype(np.int32),
        enemy_y=ints(0, 256), player_y=ints(0, 256), pot_reading=ints(0, 256),
        shown_score_enemy=ints(0, 22), shown_score_player=ints(0, 22), game_on=rng.random(n) < 0.8,
        colour_offset=ints(0, 256), stale_ball=rng.random(n) < 0.1,
    )


def test_sprite_renderer_equals_the_full_frame_mask_composite_on_random_states():
    """Against the renderer's first form (every colour role a full-frame mask, ALE-validated), on
    states ALE cannot be placed into."""
    batch = _random_states(0, 4000)
    for ours, channels in [(jrender.render, [0, 1, 2]), (jrender.render_grayscale, 3)]:
        got = np.asarray(jax.jit(jax.vmap(ours))(batch))
        expected = np.asarray(jax.jit(jax.vmap(lambda s: reference_render.render_masks(s, channels)))(batch))
        np.testing.assert_array_equal(got, expected)


def test_a_single_frame_is_stamped_exactly_as_a_batch_is_drawn():
    """One frame (no vmap) takes the stamped path, a batch the one-pass path: the same pixels."""
    batch = _random_states(1, 64)
    one_rgb, one_gray = jax.jit(jrender.render), jax.jit(lambda s: jrender.render_grayscale(s, (34, 194)))
    many_rgb = np.asarray(jax.jit(jax.vmap(jrender.render))(batch))
    many_gray = np.asarray(jax.jit(jax.vmap(lambda s: jrender.render_grayscale(s, (34, 194))))(batch))
    for i in range(64):
        state = jax.tree_util.tree_map(lambda x: x[i], batch)
        np.testing.assert_array_equal(np.asarray(one_rgb(state)), many_rgb[i])
        np.testing.assert_array_equal(np.asarray(one_gray(state)), many_gray[i])
    expected = np.asarray(jax.jit(jax.vmap(lambda s: reference_render.render_masks(s, [0, 1, 2])))(batch))
    np.testing.assert_array_equal(many_rgb, expected)
