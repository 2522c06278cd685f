"""The raw game against live ALE: whole episodes from reset, every frame, reward, terminal and RAM byte.

ALE is the oracle: every expected value here comes from ale-py at test time.
"""

import jax
import numpy as np
import pytest

from env import ale as bridge
from jaxpong import env as jenv
from jaxpong.state import PADDLE_DEFAULT


def _assert_identical(result):
    assert result.first_divergence is None, (
        f"{result.policy}: first divergence at frame {result.first_divergence}: {result.divergence}; "
        f"mismatching frames by class: {result.mismatch_classes}"
    )
    assert result.identical == result.frames > 0


def test_reset_observation_and_state_match_ale():
    _, ale = bridge.make_ale(seed=0)
    obs, state = jenv.reset(jax.random.PRNGKey(0))
    np.testing.assert_array_equal(np.asarray(obs), ale.getScreenRGB())
    from_ale = bridge.state_from_ale(ale, PADDLE_DEFAULT, fire_latch=False)
    for name, ours in vars(state).items():
        assert int(getattr(from_ale, name)) == int(ours), name


_EPISODES = {}


def _episode(policy):
    if policy not in _EPISODES:
        _EPISODES[policy] = bridge.run_side_by_side(policy, frames=1, seed=0)
    return _EPISODES[policy]


@pytest.mark.parametrize("policy", ["random", "held", "tracking-lapses"])
def test_whole_episode_parity(policy):
    result = _episode(policy)
    _assert_identical(result)
    assert result.episodes == 1 and max(result.scores[0]) == 21  # played to the end: a side won


def test_tracking_policy_reaches_every_ball_speed_and_both_angles():
    """Coverage of the tracking episode: long rallies with FIRE reach |dx| = 4 both ways."""
    result = _episode("tracking-lapses")
    dx = {v - 256 if v >= 128 else v for v in result.ball_dx_seen}
    dy = {v - 256 if v >= 128 else v for v in result.ball_dy_seen}
    assert {-4, -3, -2, -1, 1, 2, 3, 4} <= dx
    assert {-2, -1, 0, 1, 2} <= dy


def _time_out_soon(ale):
    """Make the 16-bit game timer wrap on the next frame (it naturally does 65,209 frames in)."""
    for _ in range(80):  # into play: the ball is served at frame 58
        ale.act(0)
    ale.setRAM(8, 254)
    ale.setRAM(9, 255)
    ale.act(0)


def test_game_timeout_and_attract_mode_match_ale():
    """The timer ends the game without a winner; ALE plays on in attract mode, colours shifting
    every 256 frames, until truncation. 3,000 frames cover the timeout and 11 colour shifts."""
    result = bridge.run_side_by_side(
        "random", frames=3000, seed=0, whole_episodes=False, prepare=_time_out_soon
    )
    _assert_identical(result)
    # That those frames are the time-out and attract mode, as ALE itself shows: RAM[16] bit 7 (a
    # game in progress) cleared for good, and RAM[10] (the attract colour offset) ticking.
    env, ale = bridge.make_ale(seed=0)
    action_set = bridge.ale_action_set(env)
    _time_out_soon(ale)
    rng = np.random.default_rng(0)
    game_on, offsets = [], []
    for _ in range(3000):
        ale.act(action_set[int(rng.integers(6))])
        ram = ale.getRAM()
        game_on.append(bool(ram[16] & 0x80))
        offsets.append(int(ram[10]))
    assert not any(game_on[10:]), "the game timer did not end the game"
    assert len(set(offsets)) >= 11, f"attract colour offsets seen: {sorted(set(offsets))}"


def test_truncation_matches_ale():
    import ale_py
    import gymnasium as gym

    gym.register_envs(ale_py)
    cap = 500
    env = gym.make("ALE/Pong-v5", frameskip=1, repeat_action_probability=0.0, max_num_frames_per_episode=cap)
    ale_obs, _ = env.reset(seed=0)
    params = jenv.EnvParams(max_num_frames_per_episode=cap)
    obs, state = jenv.reset(None, params)
    rng = np.random.default_rng(0)
    for t in range(cap + 5):  # past the cap ALE stops emulating: same frame, reward 0
        a = int(rng.integers(6))
        ale_obs, ale_r, ale_term, ale_trunc, _ = env.step(a)
        obs, state, r, term, trunc, _ = jenv.step(None, state, a, params)
        np.testing.assert_array_equal(np.asarray(obs), ale_obs, err_msg=f"frame {t}")
        assert (float(r), bool(term), bool(trunc)) == (ale_r, ale_term, ale_trunc), t
    assert bool(trunc) and int(state.episode_frame) == cap


def test_after_game_over_state_and_frame_stay_as_ale():
    env, ale = bridge.make_ale(seed=0)
    action_set = bridge.ale_action_set(env)
    _, state = jenv.reset(None)
    step = jax.jit(jenv.step_state)
    frames = 0
    while not ale.game_over():  # NOOP loses 0-21
        ale.act(action_set[0])
        state, *_ = step(state, 0, jenv.default_params())
        frames += 1
        assert bool(state.game_over) == ale.game_over(), frames  # ends on ALE's frame, not after
    assert frames == 3056  # ALE's count
    frozen = np.asarray(jenv.render(state))
    for a in range(6):
        assert ale.act(action_set[a]) == 0
        obs, state, r, term, trunc, _ = jenv.step(None, state, a)
        np.testing.assert_array_equal(np.asarray(obs), ale.getScreenRGB())
        np.testing.assert_array_equal(np.asarray(obs), frozen)
        assert float(r) == 0.0 and bool(term)


@pytest.mark.slow
@pytest.mark.parametrize("policy", list(bridge.POLICIES))
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_long_parity_sweep(policy, seed):
    """Several whole episodes per policy; the plain tracking policy plays 108,000-frame games."""
    _assert_identical(bridge.run_side_by_side(policy, frames=30_000, seed=seed))


@pytest.mark.parametrize("args, message", [
    (["--frames", "0"], "--frames must be >= 1, got 0"),
    (["--seed", "-1"], "--seed must be >= 0 (numpy's seeds are non-negative), got -1"),
])
def test_the_parity_report_refuses_bad_flags_by_name(args, message, capsys):
    from env import parity

    with pytest.raises(SystemExit) as exit_:
        parity.main(args)
    assert exit_.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == f"python -m env.parity: error: {message}"
