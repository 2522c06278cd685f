"""The gymnasium adapter (env/gym.py) against live ale-py: gymnasium's API contract, seeding as ale-py
seeds, the ``ale`` surface that client wrappers call, ALE's info keys, and the vector env against
gymnasium's own SyncVectorEnv. Every expected value comes from ALE or from gymnasium's own classes.

Compiling dominates the run time, so envs are shared through module fixtures and few are built.
"""

import warnings

import ale_py
import gymnasium as gym
import jax
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import env.gym as jgym
import jaxpong

gym.register_envs(ale_py)
gym.register_envs(jgym)

IDS = ["jaxpong/Pong-v5", "jaxpong/PongNoFrameskip-v4", "jaxpong/PongDQN-v0"]
SEEDS = [20240917, 2**31 + 7]  # seeds nothing else in the project uses
CAP = 200  # frames per episode where a test wants episodes to end soon


@pytest.fixture(scope="module")
def pong():
    """Pong-v5 without sticky actions (shares its compiled functions with the sticky one)."""
    env = gym.make("jaxpong/Pong-v5", repeat_action_probability=0.0)
    yield env
    env.close()


@pytest.fixture(scope="module")
def noskip():
    """PongNoFrameskip-v4 with a short cap, and ale-py's, for frame-level comparisons."""
    ours = gym.make("jaxpong/PongNoFrameskip-v4", max_num_frames_per_episode=CAP)
    theirs = gym.make("PongNoFrameskip-v4", max_num_frames_per_episode=CAP)
    yield ours, theirs
    ours.close()
    theirs.close()


@pytest.fixture(scope="module")
def dqn():
    env = gym.make("jaxpong/PongDQN-v0")
    yield env
    env.close()


def _ale_info(info):
    return {k: info[k] for k in ("lives", "episode_frame_number", "frame_number", "seeds") if k in info}


# --- gymnasium's contract --------------------------------------------------------------------------


@pytest.mark.parametrize("gym_id", IDS)
def test_check_env_passes_without_warnings(gym_id):
    env = gym.make(gym_id)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert not [str(w.message) for w in caught]
    assert env.unwrapped.observation_space.contains(env.reset(seed=0)[0])
    env.close()


def test_spaces_and_action_meanings(pong, noskip, dqn):
    ale = gym.make("ALE/Pong-v5").unwrapped
    assert pong.observation_space == ale.observation_space and pong.action_space == ale.action_space
    assert pong.unwrapped.get_action_meanings() == ale.get_action_meanings()
    assert (pong.unwrapped._frameskip, noskip[0].unwrapped._frameskip) == (4, noskip[1].unwrapped._frameskip)
    assert dqn.observation_space == gym.spaces.Box(0, 255, (4, 84, 84), np.uint8)
    assert dqn.action_space == gym.spaces.Discrete(3)


def test_steps_equal_jaxpong_stepped_directly(pong):
    env, params = jaxpong.make("Pong-v5", repeat_action_probability=0.0)
    key = jax.random.PRNGKey(0)
    expected, state = env.reset(key, params)
    obs, _ = pong.reset(seed=0)
    np.testing.assert_array_equal(obs, np.asarray(expected))
    for action in np.random.default_rng(1).integers(0, 6, 100):
        expected, state, reward, terminated, truncated, info = env.step(key, state, int(action), params)
        obs, r, term, trunc, got = pong.step(action)
        np.testing.assert_array_equal(obs, np.asarray(expected))
        assert (r, term, trunc) == (float(reward), bool(terminated), bool(truncated))
        assert got["score_player"] == info["score_player"] and got["raw_reward"] == info["raw_reward"]


def test_packed_results_round_trip_every_dtype():
    """A step's results travel as int32 words (bit-cast or widened); decoded they are the values
    themselves, as Python scalars for one env and as the arrays SyncVectorEnv stacks for a batch."""
    values = {"u": np.uint32(4_000_000_000), "f": np.array([1.5, -2.25], np.float32), "b": np.bool_(True),
              "i8": np.array([-3, 0, 7], np.int8), "h": np.int16(-300), "g": np.array([[True], [False]])}
    results = jgym._Results({k: jax.ShapeDtypeStruct(np.shape(v), np.asarray(v).dtype) for k, v in values.items()})
    packed = np.asarray(jax.jit(lambda: results.pack(np.float32(0.15), True, False, 7, values))())
    reward, terminated, truncated, frame, info = results.decode(packed)
    assert (reward, terminated, truncated, frame) == (float(np.float32(0.15)), True, False, 7)
    assert (type(info["u"]), type(info["b"]), type(info["h"])) == (int, bool, int)
    for k, v in values.items():
        np.testing.assert_array_equal(info[k], v)
        assert np.shape(info[k]) == np.shape(v)
    batch = results.decode_batch(np.stack([packed, packed]))[4]
    sync = gym.vector.SyncVectorEnv([lambda: gym.make("CartPole-v1")] * 2)  # for gymnasium's own batching
    expected = sync._add_info(sync._add_info({}, info, 0), info, 1)
    for k in info:
        assert batch[k].dtype == expected[k].dtype and np.array_equal(batch[k], expected[k]), k


def test_pickles_as_ale_does():
    """As ale-py's AtariEnv (EzPickle): a pickle rebuilds the env from its constructor's arguments."""
    import pickle

    env = jgym.JaxPongEnv("PongNoFrameskip-v4", max_num_frames_per_episode=CAP)
    copy = pickle.loads(pickle.dumps(env))
    assert (copy.env_id, copy.params) == (env.env_id, env.params)
    np.testing.assert_array_equal(copy.reset(seed=1)[0], env.reset(seed=1)[0])


def test_render_is_the_screen():
    env = gym.make("jaxpong/Pong-v5", render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step(2)
    frame = env.render()
    assert frame.shape == (210, 160, 3) and frame.dtype == np.uint8 and frame.flags.writeable
    np.testing.assert_array_equal(frame, obs)
    with pytest.raises(ValueError, match="render_mode 'ansi'"):
        jgym.JaxPongEnv("Pong-v5", render_mode="ansi")


# --- seeding as ale-py seeds -----------------------------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
def test_np_random_and_game_seeds_as_ale(pong, seed):
    """A wrapper drawing from env.unwrapped.np_random (NoopResetEnv, AtariPreprocessing) draws the
    numbers it draws on ale-py, after a seeded reset and across the unseeded resets that follow."""
    ale = gym.make("ALE/Pong-v5", repeat_action_probability=0.0)
    for reset_seed in (seed, None, None):
        _, theirs = ale.reset(seed=reset_seed)
        _, ours = pong.reset(seed=reset_seed)
        assert ours == theirs  # lives, frame numbers and, after a seeded reset, ale-py's seeds
        assert pong.unwrapped.np_random_seed == ale.unwrapped.np_random_seed
        ours_rng, ale_rng = pong.unwrapped.np_random, ale.unwrapped.np_random
        assert ours_rng.integers(1, 31, 20).tolist() == ale_rng.integers(1, 31, 20).tolist()
        assert ours_rng.random() == ale_rng.random()
    ale.close()


def test_seeding_is_reproducible_and_seeds_matter(dqn):
    def trajectory(seed, steps=15):
        obs, info = dqn.reset(seed=seed)
        out = [(obs, info["episode_frame_number"])]
        for action in np.random.default_rng(7).integers(0, 3, steps):
            obs, reward, *_, info = dqn.step(action)
            out.append((obs, info["episode_frame_number"], reward))
        return out

    def same(a, b):
        return all(np.array_equal(x[0], y[0]) and x[1:] == y[1:] for x, y in zip(a, b, strict=True))

    runs = {seed: trajectory(seed) for seed in range(4)}
    assert same(trajectory(2), runs[2])
    # PongDQN-v0's own no-op starts (1..30 frames) come from the game seed: they differ between seeds.
    assert len({run[0][1] for run in runs.values()}) > 1
    assert any(not same(runs[a], runs[b]) for a in runs for b in runs if a < b)


def test_sticky_actions_follow_the_seed():
    env = gym.make("jaxpong/Pong-v5")  # p = 0.25

    def sticky(seed):
        env.reset(seed=seed)
        return np.concatenate([env.step(2)[4]["sticky"] for _ in range(20)])

    np.testing.assert_array_equal(sticky(3), sticky(3))
    assert not np.array_equal(sticky(3), sticky(4))
    # 80 draws (20 steps of 4 frames) at p = 0.25: 20 expected, sd 3.9; within 4 sd
    assert 5 <= sticky(3).sum() <= 35


# --- frames, infos and the ale surface against live ALE ----------------------------------------------


def test_pong_v5_equals_ale_over_several_episodes(pong):
    """jaxpong/Pong-v5 and ALE/Pong-v5 (no sticky actions), seeded alike: the same observations,
    rewards, flags and ALE infos at every step of whole games (random play loses 0-21)."""
    ale = gym.make("ALE/Pong-v5", repeat_action_probability=0.0)
    ours = pong
    rng = np.random.default_rng(SEEDS[0])
    episodes, points = 0, 0.0
    a_obs, a_info = ale.reset(seed=SEEDS[0])
    obs, info = ours.reset(seed=SEEDS[0])
    while episodes < 2:
        np.testing.assert_array_equal(obs, a_obs)
        assert _ale_info(info) == a_info
        action = rng.integers(0, 6)
        a_obs, a_r, a_term, a_trunc, a_info = ale.step(action)
        obs, r, term, trunc, info = ours.step(action)
        assert (r, term, trunc) == (a_r, a_term, a_trunc) and type(r) is type(a_r) is float
        points += abs(a_r)
        if a_term or a_trunc:
            np.testing.assert_array_equal(obs, a_obs)
            assert _ale_info(info) == a_info
            episodes += 1
            a_obs, a_info = ale.reset()
            obs, info = ours.reset()
    assert points >= 42  # two games played to 21
    ale.close()


def _ale_surface(env):
    ale = env.unwrapped.ale
    gray, rgb = np.zeros((210, 160), np.uint8), np.zeros((210, 160, 3), np.uint8)
    assert ale.getScreenGrayscale(gray) is None and ale.getScreenRGB(rgb) is None
    return (ale.lives(), ale.getEpisodeFrameNumber(), ale.getFrameNumber(), ale.game_over(),
            ale.game_over(with_truncation=False), ale.game_truncated(), ale.getScreenDims(),
            ale.getScreenRGB(), ale.getScreenGrayscale(), rgb, gray)


def _assert_same_surface(ours, theirs, where):
    for k, (a, b) in enumerate(zip(_ale_surface(ours), _ale_surface(theirs), strict=True)):
        assert type(a) is type(b), (where, k)
        assert np.array_equal(a, b), (where, k)


def test_ale_surface_equals_ale_across_resets(noskip):
    """lives, frame numbers (ALE counts frames across unseeded resets, from 0 at a seeded one),
    game_over / game_truncated, screens with and without ALE's out buffers: as ale-py's, step by step
    over episodes that end by the cap, and after frames past the end (which ALE does not emulate)."""
    ours, theirs = noskip
    rng = np.random.default_rng(SEEDS[1])
    for seed in (SEEDS[1], None, SEEDS[0], None):
        ours.reset(seed=seed)
        theirs.reset(seed=seed)
        _assert_same_surface(ours, theirs, ("reset", seed))
        for t in range(CAP + 3):  # 3 steps past the cap
            action = rng.integers(0, 6)
            a = theirs.step(action)
            b = ours.step(action)
            assert b[1:4] == a[1:4] and _ale_info(b[4]) == a[4], (seed, t)
            if t % 37 == 0 or t >= CAP - 1:
                _assert_same_surface(ours, theirs, (seed, t))


def test_clone_and_restore_state_as_ale(noskip):
    """cloneState/restoreState restore the game and its frame numbers; like ALE's, the screen stays
    the last emulated frame's until the next one; stepping on gives what ALE gives."""
    ours, theirs = noskip
    ours.reset(seed=SEEDS[0])
    theirs.reset(seed=SEEDS[0])
    rng = np.random.default_rng(1)
    for _ in range(60):
        action = rng.integers(0, 6)
        ours.step(action)
        theirs.step(action)
    states = ours.unwrapped.clone_state(), theirs.unwrapped.clone_state()
    assert states[0].getFrameNumber() == states[1].getFrameNumber() == 60
    later = rng.integers(0, 6, 40)
    for action in later:
        ours.step(action)
        theirs.step(action)
    ours.unwrapped.restore_state(states[0])
    theirs.unwrapped.restore_state(states[1])
    _assert_same_surface(ours, theirs, "restored")
    for t, action in enumerate(later):
        a, b = theirs.step(action), ours.step(action)
        np.testing.assert_array_equal(b[0], a[0])
        assert b[1:4] == a[1:4] and _ale_info(b[4]) == a[4], t
    with pytest.raises(ValueError, match="invalid state"):
        ours.unwrapped.ale.restoreState(states[1])


def test_act_is_one_ale_frame(noskip):
    """ale.act(a) emulates one frame of ALE action a (of the full set: Action.UP does nothing in
    Pong, Action.RIGHT moves the paddle up) and returns its reward, as ale-py's."""
    ours, theirs = noskip
    ours.reset(seed=1)
    theirs.reset(seed=1)
    rng = np.random.default_rng(2)
    rewards = []
    for _ in range(CAP + 2):
        action = ale_py.Action(int(rng.integers(0, 18)))
        a, b = theirs.unwrapped.ale.act(action), ours.unwrapped.ale.act(action)
        assert type(b) is type(a) is int and a == b
        rewards.append(a)
    _assert_same_surface(ours, theirs, "act")
    a, b = theirs.step(3), ours.step(3)
    assert b[1:4] == a[1:4] and _ale_info(b[4]) == a[4]


def test_unsupported_and_invalid_ale_calls_are_clear(noskip, dqn):
    ale = noskip[0].unwrapped.ale
    noskip[0].reset(seed=0)
    for name in ("setRAM", "getRAM", "loadROM"):
        with pytest.raises(AttributeError, match=f"ALEInterface.{name} is not available on jaxpong"):
            getattr(ale, name)
    assert not hasattr(ale, "getAudio")
    with pytest.raises(ValueError, match=r"invalid screen buffer uint8\[210, 160\]: expected .*uint8\[210, 160, 3\]"):
        ale.getScreenRGB(np.zeros((210, 160), np.uint8))
    with pytest.raises(ValueError, match=r"invalid screen buffer int32\[210, 160\]"):
        ale.getScreenGrayscale(np.zeros((210, 160), np.int32))
    with pytest.raises(ValueError, match="invalid ALE action 18"):
        ale.act(18)
    with pytest.raises(ValueError, match="invalid paddle_strength 0.5"):
        ale.act(0, 0.5)
    with pytest.raises(AttributeError, match="ALEInterface.act is not available on jaxpong/PongDQN-v0"):
        dqn.unwrapped.ale.act(0)


def test_invalid_actions_raise(pong):
    pong.reset(seed=0)
    for bad in (6, -1):
        with pytest.raises(ValueError, match=f"invalid action {bad}: allowed actions are 0..5 .*5 LEFTFIRE"):
            pong.step(bad)
    with pytest.raises(ValueError, match="invalid action 1.5"):
        pong.step(1.5)
    with pytest.raises(ValueError, match="single integer"):
        pong.step(np.array([1, 2]))
    assert pong.step(np.int64(2))[1] == 0.0 and pong.step(np.array(3))[1] == 0.0


def test_bad_id_or_keyword_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown keyword 'frame_skip' for Pong-v5"):
        gym.make("jaxpong/Pong-v5", frame_skip=4)
    with pytest.raises(ValueError, match="repeat_action_probability"):
        gym.make("jaxpong/Pong-v5", repeat_action_probability=1.5)
    with pytest.raises(ValueError, match="did you mean 'Pong-v5'"):
        jgym.JaxPongEnv("Pong-v6")
    with pytest.raises(gym.error.Error, match="Pong"):
        gym.make("jaxpong/Pong-v9")


def test_first_env_switches_jax_to_inline_dispatch_unless_the_user_chose():
    """Asynchronous CPU dispatch makes each small step program several times slower; the first env
    built turns it off while JAX has not started, and leaves a user's explicit choice alone."""
    import os
    import subprocess
    import sys

    code = ("import gymnasium as gym, env.gym; from jax._src import xla_bridge as xb; "
            "gym.make('jaxpong/PongNoFrameskip-v4'); print(xb._CPU_ENABLE_ASYNC_DISPATCH.value)")
    for chosen, expected in ((None, "False"), ("1", "True")):
        environ = {k: v for k, v in os.environ.items() if k != "JAX_CPU_ENABLE_ASYNC_DISPATCH"}
        if chosen is not None:
            environ["JAX_CPU_ENABLE_ASYNC_DISPATCH"] = chosen
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=environ,
                             cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))), timeout=120)
        assert out.returncode == 0, out.stderr
        assert out.stdout.split()[-1] == expected, (chosen, out.stdout)


def test_registration_is_idempotent_and_module_syntax_works():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        jgym.register()
    assert {f"jaxpong/{i}" for i in jaxpong.REGISTRY} <= set(gym.registry)
    assert gym.spec("jaxpong/PongDQN-v0").kwargs == {"env_id": "PongDQN-v0"}
    env = gym.make("env.gym:jaxpong/PongNoFrameskip-v4")  # gymnasium imports the module first
    assert env.unwrapped.env_id == "PongNoFrameskip-v4"


# --- the vector env --------------------------------------------------------------------------------


def _assert_same(a, b, where=""):
    """Deep equality of gymnasium outputs: same keys, dtypes, shapes and values; object arrays
    element by element (final_obs entries, seeds tuples)."""
    if isinstance(a, tuple):
        assert isinstance(b, tuple) and len(a) == len(b), where
        for k, (x, y) in enumerate(zip(a, b)):
            _assert_same(x, y, f"{where}[{k}]")
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), (where, sorted(a.keys() ^ b.keys()))
        for k in a:
            _assert_same(a[k], b[k], f"{where}/{k}")
    elif isinstance(a, np.ndarray) and a.dtype == object:
        assert b.dtype == object and a.shape == b.shape, where
        for x, y in zip(a, b, strict=True):
            assert (x is None) == (y is None), where
            if x is not None:
                _assert_same(x, y, where)
    else:
        a, b = np.asarray(a), np.asarray(b)
        assert a.dtype == b.dtype and a.shape == b.shape, (where, a.dtype, b.dtype, a.shape, b.shape)
        np.testing.assert_array_equal(a, b, err_msg=where)


def _play(envs, seed, steps, num_actions, reset_options=None):
    out = [envs.reset(seed=seed)]
    rng = np.random.default_rng(5)
    for t in range(steps):
        out.append(envs.step(rng.integers(0, num_actions, envs.num_envs)))
        if t == steps // 2 and reset_options is not None:
            out.append(envs.reset(seed=[None, seed + 100, None], options=dict(reset_options)))
    return out


@pytest.mark.parametrize("env_id,kwargs,steps", [
    ("PongDQN-v0", {"max_num_frames_per_episode": CAP}, 110),  # own no-op starts from the game seed
    ("Pong-v5", {"max_num_frames_per_episode": CAP}, 110),  # sticky actions p = 0.25
])
def test_vector_env_is_sync_vector_env_of_single_envs(env_id, kwargs, steps):
    """make_vec(n) gives exactly what gymnasium's SyncVectorEnv (SAME_STEP) over n JaxPongEnv gives:
    observations, rewards, flags and every info key, mask, dtype, final_obs and final_info, through
    auto-resets at different steps, a seed list and a reset_mask."""
    n = 3
    ours = gym.make_vec(f"jaxpong/{env_id}", num_envs=n, **kwargs)
    assert isinstance(ours, jgym.JaxPongVectorEnv)
    assert ours.metadata["autoreset_mode"] is gym.vector.AutoresetMode.SAME_STEP
    theirs = gym.vector.SyncVectorEnv([lambda: jgym.JaxPongEnv(env_id, **kwargs)] * n,
                                      autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    assert ours.observation_space == theirs.observation_space and ours.action_space == theirs.action_space
    mask = {"reset_mask": np.array([True, True, False])}
    a = _play(ours, 11, steps, ours.single_action_space.n, mask)
    b = _play(theirs, 11, steps, ours.single_action_space.n, mask)
    ends = 0
    for t, (x, y) in enumerate(zip(a, b, strict=True)):
        _assert_same(x, y, f"output {t}")
        ends += "final_obs" in x[-1]
    assert ends >= 2  # episodes ended on several steps (110 steps of 4 frames against a 200-frame cap)
    ours.close()
    theirs.close()


@pytest.mark.parametrize("ale_id,env_id", [("PongNoFrameskip-v4", "PongNoFrameskip-v4"), ("ALE/Pong-v5", "Pong-v5")])
def test_vector_env_equals_ale_sync_vector_env(ale_id, env_id):
    """Against ALE's own envs in SyncVectorEnv (no sticky actions): the same observations, rewards,
    flags and ALE info keys, final_obs and final_info included."""
    kwargs = {"repeat_action_probability": 0.0, "max_num_frames_per_episode": CAP}
    ours = gym.make_vec(f"jaxpong/{env_id}", num_envs=2, **kwargs)
    theirs = gym.vector.SyncVectorEnv([lambda: gym.make(ale_id, **kwargs)] * 2,
                                      autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    steps = 60 if env_id == "Pong-v5" else 3 * CAP // 2
    keys = {"lives", "episode_frame_number", "frame_number", "seeds"}
    for t, (x, y) in enumerate(zip(_play(ours, 3, steps, 6), _play(theirs, 3, steps, 6), strict=True)):
        for u, v in zip(x[:-1], y[:-1], strict=True):
            _assert_same(u, v, f"step {t}")
        info = {k: v for k, v in x[-1].items() if k.lstrip("_") in keys | {"final_obs"}}
        if "final_info" in x[-1]:
            info["final_info"] = {k: v for k, v in x[-1]["final_info"].items() if k.lstrip("_") in keys}
            info["_final_info"] = x[-1]["_final_info"]
        _assert_same(info, y[-1], f"info {t}")
    ours.close()
    theirs.close()


def test_vector_record_episode_statistics_with_its_defaults():
    envs = gym.wrappers.vector.RecordEpisodeStatistics(
        gym.make_vec("jaxpong/PongDQN-v0", num_envs=3, max_num_frames_per_episode=CAP))
    envs.reset(seed=0)
    returns, lengths, seen = np.zeros(3), np.zeros(3, int), 0
    for actions in np.random.default_rng(0).integers(0, 3, (70, 3)):
        _, reward, term, trunc, info = envs.step(actions)
        returns += reward
        lengths += 1
        done = term | trunc
        if done.any():
            np.testing.assert_array_equal(info["_episode"], done)
            np.testing.assert_array_equal(info["episode"]["l"][done], lengths[done])
            np.testing.assert_allclose(info["episode"]["r"][done], returns[done])
            returns[done], lengths[done], seen = 0, 0, seen + done.sum()
    assert seen >= 3
    frames = jgym.JaxPongVectorEnv("PongDQN-v0", 2, render_mode="rgb_array")
    frames.reset(seed=0)
    shown = frames.render()
    assert len(shown) == 2 and shown[0].shape == (210, 160, 3) and shown[0].dtype == np.uint8


def test_vector_invalid_input_is_a_clear_error():
    envs = gym.make_vec("jaxpong/PongNoFrameskip-v4", num_envs=3)
    with pytest.raises(gym.error.ResetNeeded):
        envs.step(np.zeros(3, int))
    envs.reset(seed=0)
    with pytest.raises(ValueError, match=r"invalid actions .*expected shape \(3,\) of integers in 0..5 \(bad: 6\)"):
        envs.step(np.array([0, 6, 1]))
    with pytest.raises(ValueError, match=r"expected shape \(3,\)"):
        envs.step(np.array([0, 1]))
    with pytest.raises(ValueError, match="invalid seed"):
        envs.reset(seed=[1, 2])
    with pytest.raises(ValueError, match="invalid reset_mask"):
        envs.reset(options={"reset_mask": np.array([1, 0, 0])})
    with pytest.raises(ValueError, match="invalid autoreset_mode"):
        jgym.JaxPongVectorEnv("PongNoFrameskip-v4", 2, autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)
    with pytest.raises(ValueError, match="invalid num_envs 0"):
        jgym.JaxPongVectorEnv("PongNoFrameskip-v4", 0)
