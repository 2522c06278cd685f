"""Same seed, same game, through clients nobody on this project wrote: Stable-Baselines3's Atari
pipeline and gymnasium's AtariPreprocessing, unchanged, over jaxpong and over ale-py, seeded alike.

Both wrappers draw their no-op starts from ``env.unwrapped.np_random``, read ``env.unwrapped.ale``
(lives, screens into their own buffers) and reset on their own; the comparison is of everything the
learner sees: observations, rewards and dones at every step, over several whole episodes per seed
(random play loses 0-21 in about 800 agent steps; the capped runs end by truncation instead).
"""

import ale_py
import gymnasium as gym
import numpy as np
import pytest

import env.gym as jgym

gym.register_envs(ale_py)
gym.register_envs(jgym)

SEEDS = [8_675_309, 1_999_999_973]  # seeds nothing else in the project uses


def _sb3_pair(seed, env_kwargs):
    from stable_baselines3.common.env_util import make_atari_env

    return [make_atari_env(env_id, n_envs=1, seed=seed, env_kwargs=dict(env_kwargs))
            for env_id in ("PongNoFrameskip-v4", "jaxpong/PongNoFrameskip-v4")]


@pytest.mark.parametrize("seed,env_kwargs,episodes", [
    (SEEDS[0], {}, 2),  # whole games
    (SEEDS[1], {"max_num_frames_per_episode": 2_000}, 4),  # truncated by ALE's frame cap
])
def test_sb3_atari_wrapper_defaults_same_game(seed, env_kwargs, episodes):
    pytest.importorskip("stable_baselines3")
    ale, ours = _sb3_pair(seed, env_kwargs)
    np.testing.assert_array_equal(ours.reset(), ale.reset())
    rng = np.random.default_rng(seed)
    ended = points = 0
    t = 0
    while ended < episodes:
        actions = rng.integers(0, 6, (1,))
        a_obs, a_reward, a_done, a_info = ale.step(actions)
        obs, reward, done, info = ours.step(actions)
        assert np.array_equal(obs, a_obs), f"step {t}: observation differs from ale-py's"
        np.testing.assert_array_equal(reward, a_reward)
        np.testing.assert_array_equal(done, a_done)
        assert info[0].get("TimeLimit.truncated") == a_info[0].get("TimeLimit.truncated")
        if a_done[0]:
            assert info[0]["episode"]["r"] == a_info[0]["episode"]["r"]
            assert info[0]["episode"]["l"] == a_info[0]["episode"]["l"]
            np.testing.assert_array_equal(info[0]["terminal_observation"], a_info[0]["terminal_observation"])
            ended += 1
        points += abs(a_reward[0])
        t += 1
    assert points >= 10
    ale.close()
    ours.close()


@pytest.mark.parametrize("seed", SEEDS)
def test_gymnasium_atari_preprocessing_defaults_same_game(seed):
    """AtariPreprocessing's defaults: 30 no-op starts drawn from np_random, frame skip 4 with a max
    over the last two frames it grabs with ``ale.getScreenGrayscale(buffer)``, 84x84 INTER_AREA."""
    envs = [gym.wrappers.AtariPreprocessing(gym.make(env_id, max_num_frames_per_episode=3_000))
            for env_id in ("PongNoFrameskip-v4", "jaxpong/PongNoFrameskip-v4")]
    rng = np.random.default_rng(seed)
    episodes, reset_seed = 0, seed
    while episodes < 3:
        (a_obs, a_info), (obs, info) = (e.reset(seed=reset_seed) for e in envs)
        reset_seed = None  # later resets continue the seeded streams, as a client's do
        np.testing.assert_array_equal(obs, a_obs)
        assert {k: info[k] for k in a_info} == a_info  # episode_frame_number: the no-op count
        done = False
        while not done:
            action = rng.integers(0, 6)
            a, b = (e.step(action) for e in envs)
            assert np.array_equal(b[0], a[0]), f"episode {episodes}: observation differs from ale-py's"
            assert b[1:4] == a[1:4] and {k: b[4][k] for k in a[4]} == a[4]
            done = a[2] or a[3]
        episodes += 1
    for e in envs:
        e.close()


def _cleanrl_make_env(env_id, seed, env_kwargs):
    """CleanRL's ``dqn_atari.py`` ``make_env``, as written for gymnasium 1.x."""
    from stable_baselines3.common.atari_wrappers import (
        ClipRewardEnv, EpisodicLifeEnv, FireResetEnv, MaxAndSkipEnv, NoopResetEnv,
    )

    def thunk():
        env = gym.make(env_id, **env_kwargs)
        env = gym.wrappers.RecordEpisodeStatistics(env)
        env = NoopResetEnv(env, noop_max=30)
        env = MaxAndSkipEnv(env, skip=4)
        env = EpisodicLifeEnv(env)
        if "FIRE" in env.unwrapped.get_action_meanings():
            env = FireResetEnv(env)
        env = ClipRewardEnv(env)
        env = gym.wrappers.ResizeObservation(env, (84, 84))
        env = gym.wrappers.GrayscaleObservation(env)
        env = gym.wrappers.FrameStackObservation(env, 4)
        env.action_space.seed(seed)
        return env

    return thunk


def test_cleanrl_make_env_same_game():
    """CleanRL's pattern: SB3's wrappers and gymnasium's under a SyncVectorEnv, seeded by
    ``envs.reset(seed=...)``; its episode statistics come from gymnasium's RecordEpisodeStatistics."""
    pytest.importorskip("stable_baselines3")
    seed, kwargs = SEEDS[1], {"max_num_frames_per_episode": 2_000}
    ale, ours = (gym.vector.SyncVectorEnv([_cleanrl_make_env(env_id, seed + i, kwargs) for i in range(2)])
                 for env_id in ("PongNoFrameskip-v4", "jaxpong/PongNoFrameskip-v4"))
    np.testing.assert_array_equal(ours.reset(seed=seed)[0], ale.reset(seed=seed)[0])
    episodes = 0
    for t, actions in enumerate(np.random.default_rng(seed).integers(0, 6, (600, 2))):
        a, b = ale.step(actions), ours.step(actions)
        for x, y in zip(a[:4], b[:4], strict=True):
            assert np.array_equal(x, y), f"step {t} differs from ale-py's"
        if "episode" in a[4]:
            np.testing.assert_array_equal(b[4]["_episode"], a[4]["_episode"])
            np.testing.assert_array_equal(b[4]["episode"]["r"], a[4]["episode"]["r"])
            np.testing.assert_array_equal(b[4]["episode"]["l"], a[4]["episode"]["l"])
            episodes += a[4]["_episode"].sum()
    assert episodes >= 2
    ale.close()
    ours.close()
