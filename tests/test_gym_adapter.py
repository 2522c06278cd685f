"""The gymnasium adapter (env/gym.py): gymnasium's API contract, frames equal to live ALE through
gymnasium, reproducible seeding, and the vector env's SAME_STEP auto-reset and episode statistics.

Compiling dominates the run time, so envs are shared through module fixtures and few are built.
"""

import warnings

import ale_py
import gymnasium as gym
import jax
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import jaxpong
from env import gym as jgym

gym.register_envs(ale_py)

IDS = ["jaxpong/Pong-v5", "jaxpong/PongNoFrameskip-v4", "jaxpong/PongDQN-v0"]
CAP = 200  # frames per episode in the vector test, so that episodes end within ~50 steps


@pytest.fixture(scope="module")
def pong():
    """Pong-v5 without sticky actions (shares its compiled functions with the sticky one)."""
    env = gym.make("jaxpong/Pong-v5", repeat_action_probability=0.0)
    yield env
    env.close()


@pytest.fixture(scope="module")
def dqn():
    env = gym.make("jaxpong/PongDQN-v0")
    yield env
    env.close()


@pytest.mark.parametrize("gym_id", IDS)
def test_check_env_passes_without_warnings(gym_id):
    env = gym.make(gym_id)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert not [str(w.message) for w in caught]
    assert env.unwrapped.observation_space.contains(env.reset(seed=0)[0])
    env.close()


def test_spaces_and_action_meanings(pong, dqn):
    assert pong.observation_space == gym.spaces.Box(0, 255, (210, 160, 3), np.uint8)
    assert pong.action_space == gym.spaces.Discrete(6)
    assert pong.unwrapped.get_action_meanings() == ["NOOP", "FIRE", "RIGHT", "LEFT", "RIGHTFIRE", "LEFTFIRE"]
    assert dqn.observation_space == gym.spaces.Box(0, 255, (4, 84, 84), np.uint8)
    assert dqn.action_space == gym.spaces.Discrete(3)


def test_steps_equal_jaxpong_stepped_directly(pong):
    env, params = jaxpong.make("Pong-v5", repeat_action_probability=0.0)
    key = jax.random.PRNGKey(0)
    expected, state = env.reset(key, params)
    obs, _ = pong.reset(seed=0)
    np.testing.assert_array_equal(obs, np.asarray(expected))
    for action in np.random.default_rng(1).integers(0, 6, 100):
        expected, state, reward, terminated, truncated, _ = env.step(key, state, int(action), params)
        obs, r, term, trunc, _ = pong.step(action)
        np.testing.assert_array_equal(obs, np.asarray(expected))
        assert (r, term, trunc) == (float(reward), bool(terminated), bool(truncated))


def test_frames_equal_ale_through_gymnasium(pong):
    """Code written for ALE/Pong-v5 through gymnasium sees exactly the same frames."""
    ale = gym.make("ALE/Pong-v5", repeat_action_probability=0.0)
    a_obs, a_info = ale.reset(seed=0)
    obs, info = pong.reset(seed=0)
    np.testing.assert_array_equal(obs, a_obs)
    assert info["lives"] == a_info["lives"] and info["episode_frame_number"] == a_info["episode_frame_number"]
    total = 0.0
    for t, action in enumerate(np.random.default_rng(0).integers(0, 6, 400)):
        a_obs, a_r, a_term, a_trunc, a_info = ale.step(action)
        obs, r, term, trunc, info = pong.step(action)
        assert np.array_equal(obs, a_obs), f"frame of step {t} differs from ALE"
        assert (r, term, trunc) == (a_r, a_term, a_trunc), t
        assert info["episode_frame_number"] == a_info["episode_frame_number"], t
        total += abs(a_r)
    assert total >= 1  # points were scored: the comparison covered more than the serve
    ale.close()


def test_render_is_the_raw_frame():
    env = gym.make("jaxpong/Pong-v5", render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step(2)
    frame = env.render()
    assert frame.shape == (210, 160, 3) and frame.dtype == np.uint8
    np.testing.assert_array_equal(frame, obs)
    with pytest.raises(ValueError, match="render_mode 'ansi'"):
        jgym.JaxPongEnv("Pong-v5", render_mode="ansi")


def _trajectory(env, seed, steps=15):
    obs, info = env.reset(seed=seed)
    out = [(obs, info["episode_frame_number"])]
    for action in np.random.default_rng(7).integers(0, env.action_space.n, steps):
        obs, reward, *_, info = env.step(action)
        out.append((obs, info["episode_frame_number"], reward))
    return out


def _same(a, b):
    return len(a) == len(b) and all(
        np.array_equal(x[0], y[0]) and x[1:] == y[1:] for x, y in zip(a, b, strict=True)
    )


def test_seeding_is_reproducible_and_seeds_matter(dqn):
    runs = {seed: _trajectory(dqn, seed) for seed in range(4)}
    assert _same(_trajectory(dqn, 2), runs[2])
    # No-op starts (1..30 frames) differ between seeds: in frames played and, once the ball is served,
    # in what is seen.
    assert len({run[0][1] for run in runs.values()}) > 1
    assert any(not _same(runs[a], runs[b]) for a in runs for b in runs if a < b)


def test_sticky_actions_follow_the_seed():
    env = gym.make("jaxpong/Pong-v5")  # p = 0.25

    def sticky(seed):
        env.reset(seed=seed)
        return np.concatenate([env.step(2)[4]["sticky"] for _ in range(20)])

    np.testing.assert_array_equal(sticky(3), sticky(3))
    assert not np.array_equal(sticky(3), sticky(4))
    assert 0 < sticky(3).sum() < 80


def test_invalid_actions_raise(pong):
    pong.reset(seed=0)
    for bad in (6, -1):
        with pytest.raises(ValueError, match=f"invalid action {bad}"):
            pong.step(bad)
    with pytest.raises(ValueError, match="invalid action"):
        pong.step(1.5)
    with pytest.raises(ValueError, match="single integer"):
        pong.step(np.array([1, 2]))


def test_bad_id_or_keyword_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown keyword 'frame_skip' for Pong-v5"):
        gym.make("jaxpong/Pong-v5", frame_skip=4)
    with pytest.raises(ValueError, match="repeat_action_probability"):
        gym.make("jaxpong/Pong-v5", repeat_action_probability=1.5)
    with pytest.raises(ValueError, match="did you mean 'Pong-v5'"):
        jgym.JaxPongEnv("Pong-v6")
    with pytest.raises(gym.error.Error, match="Pong"):
        gym.make("jaxpong/Pong-v9")


def test_registration_is_idempotent_and_module_syntax_works():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        jgym.register()
    assert {f"jaxpong/{i}" for i in jaxpong.REGISTRY} <= set(gym.registry)
    assert gym.spec("jaxpong/PongDQN-v0").kwargs == {"env_id": "PongDQN-v0"}
    env = gym.make("env.gym:jaxpong/PongNoFrameskip-v4")  # gymnasium imports the module first
    assert env.unwrapped.env_id == "PongNoFrameskip-v4"


# --- vector env ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def vec():
    envs = gym.make_vec("jaxpong/PongDQN-v0", num_envs=3, max_num_frames_per_episode=CAP)
    yield envs
    envs.close()


def _run_until_each_done(envs, seed, steps=70):
    obs0, _ = envs.reset(seed=seed)
    rng = np.random.default_rng(seed)
    records = []
    for _ in range(steps):
        step = envs.step(rng.integers(0, 3, envs.num_envs))
        records.append(step)
    return obs0, records


def test_vector_spaces(vec):
    assert isinstance(vec, jgym.JaxPongVectorEnv)
    assert vec.metadata["autoreset_mode"] is gym.vector.AutoresetMode.SAME_STEP
    assert vec.single_observation_space == gym.spaces.Box(0, 255, (4, 84, 84), np.uint8)
    assert vec.observation_space.shape == (3, 4, 84, 84)
    assert vec.action_space == gym.spaces.MultiDiscrete([3, 3, 3])
    _, info = vec.reset(seed=0)
    assert info["episode_frame_number"].shape == (3,) and info["_episode_frame_number"].all()
    assert (1 <= info["episode_frame_number"]).all() and (info["episode_frame_number"] <= 30).all()  # no-ops


def test_vector_same_step_autoreset_and_episode_statistics(vec):
    obs0, records = _run_until_each_done(vec, seed=0)
    assert obs0.shape == (3, 4, 84, 84) and obs0.dtype == np.uint8
    returns, raw, length = np.zeros(3), np.zeros(3), np.zeros(3, int)
    ended = np.zeros(3, int)
    for obs, reward, term, trunc, info in records:
        assert obs.shape == (3, 4, 84, 84) and reward.shape == term.shape == trunc.shape == (3,)
        assert info["frames"].shape == (3,) and info["_frames"].all()
        returns += reward
        raw += info["raw_reward"]
        length += 1
        done = term | trunc
        if not done.any():
            assert "final_obs" not in info and "episode" not in info
            continue
        np.testing.assert_array_equal(info["_final_obs"], done)
        np.testing.assert_array_equal(info["_final_info"], done)
        np.testing.assert_array_equal(info["_episode"], done)
        assert set(info["final_info"]) == {k for k in info if k.lstrip("_") not in ("final_obs", "final_info", "episode")}
        assert info["final_info"]["ball_in_play"].dtype == np.bool_
        for i in np.flatnonzero(done):
            assert trunc[i] and not term[i]  # the frame cap, long before a side reaches 21
            final = info["final_obs"][i]
            assert final.shape == (4, 84, 84) and not np.array_equal(final, obs[i])
            np.testing.assert_array_equal(obs[i], obs0[i])  # the next episode's first observation
            assert info["final_info"]["episode_frame_number"][i] == CAP
            assert info["episode"]["l"][i] == length[i]
            assert info["episode"]["r"][i] == pytest.approx(returns[i])
            assert info["episode"]["raw_score"][i] == pytest.approx(raw[i])
        for i in np.flatnonzero(~done):
            assert info["final_obs"][i] is None and info["episode"]["l"][i] == 0
        returns[done], raw[done], length[done] = 0, 0, 0
        ended += done
    assert (ended >= 1).all()
    # The no-op starts differ, so the three episodes did not all end on the same step.
    assert len({np.flatnonzero([r[2][i] | r[3][i] for r in records])[0] for i in range(3)}) > 1


def test_vector_statistics_equal_gymnasium_record_episode_statistics(vec):
    """Without its own statistics the env runs under gymnasium's wrapper, which agrees with them."""
    plain = jgym.JaxPongVectorEnv(
        "PongDQN-v0", 3, max_num_frames_per_episode=CAP, record_episode_statistics=False, render_mode="rgb_array"
    )
    wrapped = gym.wrappers.vector.RecordEpisodeStatistics(plain)
    _, ours = _run_until_each_done(vec, seed=1)
    _, theirs = _run_until_each_done(wrapped, seed=1)
    for a, b in zip(ours, theirs, strict=True):
        np.testing.assert_array_equal(a[0], b[0])
        assert ("episode" in a[4]) == ("episode" in b[4])
        if "episode" in a[4]:
            np.testing.assert_array_equal(a[4]["_episode"], b[4]["_episode"])
            np.testing.assert_array_equal(a[4]["episode"]["l"], b[4]["episode"]["l"])
            np.testing.assert_allclose(a[4]["episode"]["r"], b[4]["episode"]["r"])
    frames = plain.render()
    assert len(frames) == 3 and frames[0].shape == (210, 160, 3) and frames[0].dtype == np.uint8


def test_vector_seeding_and_invalid_actions(vec):
    first = _run_until_each_done(vec, seed=5, steps=10)
    again = _run_until_each_done(vec, seed=5, steps=10)
    for a, b in zip(first[1], again[1], strict=True):
        np.testing.assert_array_equal(a[0], b[0])
    vec.reset(seed=0)
    with pytest.raises(ValueError, match="invalid action 3"):
        vec.step(np.array([0, 3, 1]))
    with pytest.raises(ValueError, match=r"expected shape \(3,\)"):
        vec.step(np.array([0, 1]))
    with pytest.raises(ValueError, match="reset_mask"):
        vec.reset(options={"reset_mask": np.array([True, False, False])})
