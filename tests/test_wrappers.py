"""ALE's conventions and gymnasium's preprocessing against live gymnasium + ale-py."""

import cv2
import gymnasium as gym
import ale_py
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.wrappers import AtariPreprocessing as GymAtariPreprocessing

import jaxpong
from jaxpong import wrappers as W

gym.register_envs(ale_py)


def _random_actions(seed, n, num_actions=6):
    return np.random.default_rng(seed).integers(0, num_actions, n)


@pytest.fixture(scope="module")
def v5_no_sticky():
    env, params = jaxpong.make("Pong-v5", repeat_action_probability=0.0)
    return env, params, jax.jit(env.transition)


def test_pong_v5_without_sticky_actions_equals_gymnasium_whole_episode(v5_no_sticky):
    env, params, transition = v5_no_sticky
    ale = gym.make("ALE/Pong-v5", repeat_action_probability=0.0)
    ale_obs, _ = ale.reset(seed=0)
    obs, state = env.reset(jax.random.PRNGKey(0), params)
    np.testing.assert_array_equal(np.asarray(obs), ale_obs)
    steps = 0
    for a in _random_actions(0, 100_000):
        ale_obs, ale_r, ale_term, ale_trunc, _ = ale.step(int(a))
        obs, state, r, term, trunc, info = transition(jax.random.PRNGKey(steps), state, int(a), params)
        np.testing.assert_array_equal(np.asarray(obs), ale_obs, err_msg=f"step {steps}")
        assert (float(r), bool(term), bool(trunc)) == (ale_r, ale_term, ale_trunc), steps
        steps += 1
        if ale_term or ale_trunc:
            break
    assert ale_term and steps > 700


def test_full_action_space_equals_gymnasium():
    env, params = jaxpong.make("Pong-v5", repeat_action_probability=0.0, full_action_space=True)
    assert env.num_actions == 18
    transition = jax.jit(env.transition)
    ale = gym.make("ALE/Pong-v5", repeat_action_probability=0.0, full_action_space=True)
    ale.reset(seed=0)
    _, state = env.reset(jax.random.PRNGKey(0), params)
    for t, a in enumerate(_random_actions(1, 600, 18)):
        ale_obs, ale_r, *_ = ale.step(int(a))
        obs, state, r, *_ = transition(jax.random.PRNGKey(t), state, int(a), params)
        np.testing.assert_array_equal(np.asarray(obs), ale_obs, err_msg=f"step {t}")
        assert float(r) == ale_r


def _ale_sticky_decisions(seed, frames, p=0.25):
    """ALE's sticky decisions for ``reset(seed)``: mt19937 seeded with the second word of
    SeedSequence(seed), two draws per frame (player A, then B), A sticks iff word < p * 2**32."""
    ale_seed = int(np.random.SeedSequence(seed).generate_state(2)[1])
    words = np.random.RandomState(ale_seed).randint(0, 2**32, size=2 * frames, dtype=np.uint64)
    return words[0::2] < int(p * 2**32)


def test_sticky_actions_replay_alE_decisions_exactly():
    """With ALE's own per-frame decisions replayed, jaxpong's sticky rule gives ALE's frames."""
    env, params = jaxpong.make("Pong-v5")  # p = 0.25, frameskip 4
    step, observe = jax.jit(env.step_with_decisions), jax.jit(env.observe)
    seed = 11
    ale = gym.make("ALE/Pong-v5")
    ale.reset(seed=seed)
    decisions = _ale_sticky_decisions(seed, 4 * 3000).reshape(-1, 4)
    _, state = env.reset(jax.random.PRNGKey(0), params)
    steps = 0
    for a, sticky in zip(_random_actions(2, len(decisions)), decisions):
        ale_obs, ale_r, ale_term, ale_trunc, _ = ale.step(int(a))
        state, r, term, trunc, _ = step(state, int(a), jnp.asarray(sticky), params)
        np.testing.assert_array_equal(np.asarray(observe(state)), ale_obs, err_msg=f"step {steps}")
        assert (float(r), bool(term)) == (ale_r, ale_term), steps
        steps += 1
        if ale_term or ale_trunc:
            break
    assert ale_term and steps > 700


def test_sticky_decisions_are_per_frame_at_the_requested_rate():
    env, params = jaxpong.make("Pong-v5", repeat_action_probability=0.25)
    keys = jax.random.split(jax.random.PRNGKey(0), 20_000)
    sticky = np.asarray(jax.vmap(env.sticky_decisions, in_axes=(0, None))(keys, params))  # (steps, 4)
    n = sticky.size
    rate = sticky.mean()
    assert abs(rate - 0.25) < 4 * np.sqrt(0.25 * 0.75 / n)  # 4 sigma
    # Per frame, not per agent step: steps with mixed decisions occur at 1 - 0.25^4 - 0.75^4.
    mixed = (sticky.any(1) & ~sticky.all(1)).mean()
    expected = 1 - 0.25**4 - 0.75**4
    assert abs(mixed - expected) < 4 * np.sqrt(expected * (1 - expected) / len(sticky))


def test_sticky_repeats_the_previously_executed_action():
    """A frame that sticks executes the last *executed* action, even when that was itself sticky."""
    env, params = jaxpong.make("Pong-v5", frameskip=1, repeat_action_probability=0.25)
    _, state = env.reset(jax.random.PRNGKey(0), params)
    step = jax.jit(env.step_with_decisions)
    state, *_ = step(state, 2, jnp.array([False]), params)  # executes RIGHT
    state, *_ = step(state, 3, jnp.array([True]), params)  # sticks: RIGHT again
    assert int(state.last_action) == 2
    state, *_ = step(state, 0, jnp.array([True]), params)  # still RIGHT
    assert int(state.last_action) == 2
    state, *_ = step(state, 0, jnp.array([False]), params)
    assert int(state.last_action) == 0


@pytest.mark.parametrize("env_id, ale_id, frameskip", [("Pong-v5", "ALE/Pong-v5", 4), ("PongNoFrameskip-v4", "PongNoFrameskip-v4", 1)])
def test_the_episode_step_limit_is_where_ale_truncates(env_id, ale_id, frameskip):
    """An idle agent loses points but not 21 in 402 frames: the cap ends the episode, on the step
    ALE ends it, which ``episode_step_limit`` must name (and no cap, no limit)."""
    cap = 402
    env, params = jaxpong.make(env_id, repeat_action_probability=0.0, max_num_frames_per_episode=cap)
    ale = gym.make(ale_id, repeat_action_probability=0.0, max_num_frames_per_episode=cap)
    ale.reset(seed=0)
    ale_steps, truncated = 0, False
    while not truncated:
        _, _, terminated, truncated, _ = ale.step(0)
        ale_steps += 1
        assert not terminated
    assert env.episode_step_limit(params) == ale_steps == -(-cap // frameskip)

    def noop(state, _):
        _, state, _, terminated, truncated, _ = env.transition(jax.random.PRNGKey(0), state, 0, params)
        return state, terminated | truncated

    _, state = env.reset(jax.random.PRNGKey(0), params)
    _, ended = jax.jit(lambda s: jax.lax.scan(noop, s, None, length=ale_steps))(state)
    assert np.flatnonzero(np.asarray(ended)).tolist() == [ale_steps - 1]
    assert env.episode_step_limit(params.replace(max_num_frames_per_episode=0)) is None


def test_initial_state_is_the_state_initial_returns_and_traced_takes_only_pure_functions():
    from jaxpong.core import RawPong

    key = jax.random.PRNGKey(5)
    for env in (jaxpong.make("Pong-v5")[0], jaxpong.make("PongNoFrameskip-v4")[0], RawPong()):
        params = env.default_params()
        _, state = env.initial(key, params)
        for a, b in zip(jax.tree_util.tree_leaves(env.initial_state(key, params)), jax.tree_util.tree_leaves(state), strict=True):
            np.testing.assert_array_equal(a, b)
    env, params = jaxpong.make("PongDQN-v0")
    with pytest.raises(ValueError, match="invalid name 'step'.*'initial', 'transition' or 'reset_table'"):
        env.traced("step")


@pytest.fixture(scope="module")
def preprocessing():
    env = W.AtariPreprocessing(W.AtariEnv(frameskip=1), noop_max=30)
    params = W.AtariParams(repeat_action_probability=0.0)
    return env, params, jax.jit(env.reset_with_noops), jax.jit(env.transition)


@pytest.mark.parametrize("seed", [0, 1])
def test_atari_preprocessing_equals_gymnasium_whole_episode(preprocessing, seed):
    env, params, reset, transition = preprocessing
    gym_env = GymAtariPreprocessing(gym.make("PongNoFrameskip-v4"), noop_max=30)
    gym_obs, _ = gym_env.reset(seed=seed)
    noops = gym_env.unwrapped.ale.getEpisodeFrameNumber()  # the no-op count gymnasium drew
    obs, state = reset(jax.random.PRNGKey(seed), params, noops)
    np.testing.assert_array_equal(np.asarray(obs), gym_obs)
    steps = 0
    for a in _random_actions(10 + seed, 100_000):
        gym_obs, gym_r, gym_term, gym_trunc, _ = gym_env.step(int(a))
        obs, state, r, term, trunc, _ = transition(jax.random.PRNGKey(steps), state, int(a), params)
        np.testing.assert_array_equal(np.asarray(obs), gym_obs, err_msg=f"seed {seed} step {steps}")
        assert (float(r), bool(term), bool(trunc)) == (gym_r, gym_term, gym_trunc), steps
        steps += 1
        if gym_term or gym_trunc:
            break
    assert gym_term  # the episode's end (a stale observation inside the skip) is included


def test_area_resize_is_cv2_inter_area_bit_for_bit():
    rng = np.random.default_rng(0)
    for (h, w), (oh, ow) in [((210, 160), (84, 84)), ((160, 160), (84, 84)), ((210, 160), (64, 48))]:
        # The FMA guard's limit is a run-time argument here, as the wrappers make it.
        resize = jax.jit(jax.vmap(W.AreaResize((h, w), (oh, ow)), in_axes=(0, None)))
        # Pong-like images (few grey levels, sharp edges) and uniform noise.
        levels = np.array([0, 74, 87, 107, 121, 147, 148, 179, 236], np.uint8)
        images = np.concatenate(
            [levels[rng.integers(0, 9, (64, h, w))], rng.integers(0, 256, (64, h, w), dtype=np.uint8)]
        )
        ours = np.asarray(resize(images, jnp.float32(np.inf)))
        theirs = np.stack([cv2.resize(im, (ow, oh), interpolation=cv2.INTER_AREA) for im in images])
        np.testing.assert_array_equal(ours, theirs)


def test_cropped_observation_is_cv2_of_the_cropped_pooled_frame():
    crop = jaxpong.registry.PLAYFIELD_CROP
    env = W.AtariPreprocessing(W.AtariEnv(frameskip=1), noop_max=30, crop=crop)
    params = W.AtariParams(repeat_action_probability=0.0)
    obs, state = jax.jit(env.reset_with_noops)(jax.random.PRNGKey(0), params, 5)
    transition = jax.jit(env.transition)
    pooled_frame = jax.jit(env.pooled_frame)
    for t, a in enumerate(_random_actions(3, 300)):
        obs, state, *_ = transition(jax.random.PRNGKey(t), state, int(a), params)
        pooled = np.asarray(pooled_frame(state))
        assert pooled.shape == (crop[1] - crop[0], crop[3] - crop[2])
        expected = cv2.resize(pooled, (84, 84), interpolation=cv2.INTER_AREA)
        np.testing.assert_array_equal(np.asarray(obs), expected)


def test_frame_stack_across_auto_resets():
    from jaxpong.vector import VectorEnv

    env, params = jaxpong.make("PongDQN-v0", max_num_frames_per_episode=120)
    venv = VectorEnv(env, 2)
    obs, state = venv.reset(jax.random.PRNGKey(0), params)
    assert obs.shape == (2, 4, 84, 84)
    np.testing.assert_array_equal(np.asarray(obs[:, 0]), np.asarray(obs[:, 3]))  # padded with reset frame
    transition = jax.jit(venv.transition)
    previous, ended, since_reset = np.asarray(obs), 0, np.zeros(2, int)
    for t in range(60):
        obs, state, r, term, trunc, info = transition(jax.random.PRNGKey(t), state, jnp.array([1, 2]), params)
        obs, done = np.asarray(obs), np.asarray(info["done"])
        final = np.asarray(info["final_observation"])
        since_reset += 1
        for b in range(2):
            # The stack shifts by one frame each step: the final observation continues the old stack.
            np.testing.assert_array_equal(final[b, :3], previous[b, 1:])
            if done[b]:
                ended += 1
                assert all(np.array_equal(obs[b, 0], obs[b, k]) for k in range(4))  # fresh stack
                assert not np.array_equal(obs[b], final[b])
                assert int(info["episode"]["length"][b]) == since_reset[b]
                # 120 frames minus 1..30 no-op frames, 4 frames per step.
                assert 90 <= 4 * since_reset[b] <= 123
                since_reset[b] = 0
            else:
                np.testing.assert_array_equal(obs[b], final[b])
        previous = obs
    assert ended >= 2


def test_make_rejects_bad_ids_keywords_and_values():
    with pytest.raises(ValueError, match="unknown env id 'Pong-v4'"):
        jaxpong.make("Pong-v4")
    with pytest.raises(ValueError, match="unknown keyword 'frame_skip' for Pong-v5"):
        jaxpong.make("Pong-v5", frame_skip=4)
    with pytest.raises(ValueError, match="repeat_action_probability 1.5"):
        jaxpong.make("Pong-v5", repeat_action_probability=1.5)
    with pytest.raises(ValueError, match="frameskip 0"):
        jaxpong.make("Pong-v5", frameskip=0)
    with pytest.raises(ValueError, match="crop"):
        jaxpong.make("PongDQN-v0", crop=(100, 50, 0, 160))
    with pytest.raises(ValueError, match="must have frameskip=1"):
        W.AtariPreprocessing(W.AtariEnv(frameskip=4))
    env, params = jaxpong.make("PongDQN-v0")
    _, state = env.reset(jax.random.PRNGKey(0), params)
    with pytest.raises(ValueError, match=r"invalid action 3\b.*0\.\.2"):
        env.step(jax.random.PRNGKey(0), state, 3, params)


def test_rgb_observation_is_cv2_of_the_pooled_rgb_frame():
    env = W.AtariPreprocessing(W.AtariEnv(frameskip=1), noop_max=30, grayscale_obs=False)
    params = W.AtariParams(repeat_action_probability=0.0)
    obs, state = jax.jit(env.reset_with_noops)(jax.random.PRNGKey(0), params, 3)
    transition, pooled_frame = jax.jit(env.transition), jax.jit(env.pooled_frame)
    for t, a in enumerate(_random_actions(4, 40)):
        obs, state, *_ = transition(jax.random.PRNGKey(t), state, int(a), params)
        expected = cv2.resize(np.asarray(pooled_frame(state)), (84, 84), interpolation=cv2.INTER_AREA)
        assert obs.shape == (84, 84, 3)
        np.testing.assert_array_equal(np.asarray(obs), expected)
