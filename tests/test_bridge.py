"""The ALE bridge: a state read out of a running ALE is the state jaxpong reached on the same
actions (hidden fields included), and jaxpong can jump into a running ALE game and stay in step."""

import jax
import numpy as np

from env import ale as bridge
from jaxpong import env as jenv

render = jax.jit(jenv.render)  # the same frames as eager, without 1,500 op-by-op renders


def _play(ale, action_set, policy, rng, state, frames, params, on_frame=None):
    resistance, step, a = int(state.resistance), jax.jit(jenv.step_state), 0
    for t in range(frames):
        a = policy(ale.getRAM(), rng)
        ale.act(action_set[a])
        resistance = bridge.next_resistance(resistance, a)
        state, *_ = step(state, a, params)
        if on_frame is not None:
            on_frame(t, a, resistance, state)
    return state, resistance, a


def test_state_from_ale_equals_the_state_jaxpong_reached():
    env, ale = bridge.make_ale(seed=3)
    action_set = bridge.ale_action_set(env)
    params = jenv.default_params()
    _, state = jenv.reset(None, params)
    checked = []

    def compare(t, a, resistance, ours):
        if t % 97 == 0:
            theirs = bridge.state_from_ale(ale, resistance, fire_latch=a in (1, 4, 5))
            for name in vars(ours):
                assert int(getattr(theirs, name)) == int(getattr(ours, name)), (t, name)
            checked.append(t)

    policy = bridge.make_tracking_policy(fire_prob=0.5, lapse_prob=0.3)
    _play(ale, action_set, policy, np.random.default_rng(3), state, 4000, params, compare)
    assert len(checked) > 40


def test_jump_into_a_running_ale_game_stays_identical():
    env, ale = bridge.make_ale(seed=4)
    action_set = bridge.ale_action_set(env)
    params = jenv.default_params()
    rng = np.random.default_rng(4)
    _, state = jenv.reset(None, params)
    policy = bridge.make_held_random_policy()
    _, resistance, last = _play(ale, action_set, policy, rng, state, 1500, params)
    # Jump in: only ALE's RAM and screen, and the resistance and FIRE tracked from the actions.
    jumped = bridge.state_from_ale(ale, resistance, fire_latch=last in (1, 4, 5))
    np.testing.assert_array_equal(np.asarray(render(jumped)), ale.getScreenRGB())

    def compare(t, a, resistance, ours):
        np.testing.assert_array_equal(np.asarray(render(ours)), ale.getScreenRGB(), err_msg=str(t))
        assert not bridge.ram_mismatches(ours, ale.getRAM()), t

    _play(ale, action_set, lambda ram, rng: int(rng.integers(6)), rng, jumped, 1500, params, compare)
