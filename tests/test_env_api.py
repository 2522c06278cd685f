"""The raw game's API contract: pure, jit- and vmap-compatible, bad actions rejected on the host."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from env import ale as bridge
from jaxpong import env as jenv

FRAMES = 400


def _actions(seed, n=FRAMES):
    return jnp.asarray(np.random.default_rng(seed).integers(0, 6, n), jnp.int32)


def _rollout(state, actions, params):
    def frame(state, action):
        obs, state, reward, terminated, truncated, info = jenv.step(None, state, action, params)
        return state, (obs, reward, info["player_hit"])

    return jax.lax.scan(frame, state, actions)


_jit_rollout = jax.jit(_rollout)


def test_vmapped_batch_equals_single_envs():
    params = jenv.default_params()
    _, state = jenv.reset(None, params)
    # Start from a state in play so that the batch diverges quickly.
    state, _ = _jit_rollout(state, _actions(0, 120), params)
    seeds = [1, 2, 3, 4]
    batch_actions = jnp.stack([_actions(s) for s in seeds], axis=1)  # (T, B)
    batch_state = jax.tree_util.tree_map(lambda a: jnp.stack([a] * len(seeds)), state)

    def batched(state, actions):
        def frame(state, action):
            obs, state, reward, *_ = jax.vmap(jenv.step, in_axes=(None, 0, 0, None))(
                None, state, action, params
            )
            return state, (obs, reward)

        return jax.lax.scan(frame, state, actions)

    _, (batch_obs, batch_rewards) = jax.jit(batched)(batch_state, batch_actions)
    for b, seed in enumerate(seeds):
        _, (obs, rewards, _) = _jit_rollout(state, _actions(seed), params)
        np.testing.assert_array_equal(np.asarray(batch_obs[:, b]), np.asarray(obs))
        np.testing.assert_array_equal(np.asarray(batch_rewards[:, b]), np.asarray(rewards))
    assert not np.array_equal(np.asarray(batch_obs[-1, 0]), np.asarray(batch_obs[-1, 1]))


def test_jit_and_eager_agree():
    params = jenv.default_params()
    _, state = jenv.reset(None, params)
    actions = _actions(7, 90)
    final_jit, (obs_jit, rew_jit, _) = _jit_rollout(state, actions, params)
    with jax.disable_jit():
        eager = state
        for t, a in enumerate(np.asarray(actions)):
            obs, eager, reward, *_ = jenv.step(None, eager, int(a), params)
            np.testing.assert_array_equal(np.asarray(obs), np.asarray(obs_jit[t]))
    for name in vars(final_jit):
        assert int(getattr(final_jit, name)) == int(getattr(eager, name)), name


@pytest.mark.parametrize("bad", [6, -1, 17, 255])
def test_out_of_range_action_raises_naming_it(bad):
    _, state = jenv.reset(None)
    with pytest.raises(ValueError, match=rf"invalid action {bad}\b.*0\.\.5"):
        jenv.step(None, state, bad)


def test_out_of_range_action_in_a_batch_raises_naming_it():
    import jaxpong
    from jaxpong.vector import VectorEnv

    with pytest.raises(ValueError, match=r"invalid action 9\b"):
        jenv.check_action(np.array([0, 5, 9, 2]))
    env, params = jaxpong.make("Pong-v5")
    venv = VectorEnv(env, 2)
    _, state = venv.reset(jax.random.PRNGKey(0), params)
    with pytest.raises(ValueError, match=r"invalid action 7\b"):  # before anything is traced
        venv.step(jax.random.PRNGKey(1), state, np.array([0, 7]), params)


def test_non_integer_action_raises():
    _, state = jenv.reset(None)
    with pytest.raises(ValueError, match=r"invalid action 2\.5.*integer"):
        jenv.step(None, state, 2.5)


def test_traced_out_of_range_action_acts_as_noop():
    """Documented behaviour inside jit: an action outside 0..5 moves nothing and presses nothing."""
    params = jenv.default_params()
    _, state = jenv.reset(None, params)
    state, _ = _jit_rollout(state, _actions(3, 150), params)
    _, (obs_bad, _, _) = _jit_rollout(state, jnp.full((60,), 9, jnp.int32), params)
    _, (obs_noop, _, _) = _jit_rollout(state, jnp.zeros((60,), jnp.int32), params)
    np.testing.assert_array_equal(np.asarray(obs_bad), np.asarray(obs_noop))


def test_negative_frame_cap_is_rejected():
    with pytest.raises(ValueError, match="max_num_frames_per_episode -5"):
        jenv.reset(None, jenv.EnvParams(max_num_frames_per_episode=-5))


def test_info_reports_player_hits_and_positions_as_ale_ram_shows():
    """The info the reward shaping relies on, checked against ALE's RAM: every frame in which ALE's
    last-hitter byte turns to the player without a player point is a reported hit, and every
    reported hit leaves the player as last hitter with the ball on the player's side."""
    env, ale = bridge.make_ale(seed=5)
    action_set = bridge.ale_action_set(env)
    policy = bridge.make_tracking_policy(fire_prob=0.3)
    rng = np.random.default_rng(5)
    _, state = jenv.reset(None)
    first_hits = 0
    for t in range(3000):
        before = ale.getRAM().copy()
        a = policy(before, rng)
        ale.act(action_set[a])
        after = ale.getRAM()
        _, state, _, _, _, info = jenv.step(None, state, a)
        first_hit = before[18] != 1 and after[18] == 1 and after[14] == before[14]
        if first_hit:
            assert bool(info["player_hit"]), t
            first_hits += 1
        if bool(info["player_hit"]):
            assert after[18] == 1 and after[49] > 150, t
        assert int(info["ball_x"]) == after[49] and int(info["ball_y"]) == after[54]
        assert int(info["player_y"]) == after[51] and int(info["enemy_y"]) == after[50]
        assert int(info["score_player"]) == after[14] and int(info["score_enemy"]) == after[13]
    assert first_hits > 10  # the checks above ran on many hits
