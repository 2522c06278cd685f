"""The ALE-side PongDQN pipeline (used by ``train.evaluate --backend ale``) sees exactly what
jaxpong's PongDQN-v0 shows the agent, on the same actions, for a whole episode."""

import jax
import numpy as np

import jaxpong
from env.dqn_ale import AlePongDQN, pipeline_settings


def test_ale_pipeline_equals_jaxpong_pong_dqn_whole_episode():
    # One no-op at reset on both sides (noop_max=1), so the starts agree without sharing an RNG.
    env, params = jaxpong.make("PongDQN-v0", noop_max=1)
    settings = pipeline_settings(env)
    assert settings.actions == (0, 2, 3) and settings.stack_size == 4 and settings.crop == (34, 194, 0, 160)
    ale = AlePongDQN(settings)
    ale_obs = ale.reset(seed=0)
    obs, state = env.reset(jax.random.PRNGKey(0), params)
    np.testing.assert_array_equal(np.asarray(obs), ale_obs)
    transition = jax.jit(env.transition)
    rng = np.random.default_rng(0)
    steps, score = 0, 0.0
    while True:
        a = int(rng.integers(3))
        ale_obs, ale_reward, ale_term, ale_trunc = ale.step(a)
        obs, state, _, term, trunc, info = transition(jax.random.PRNGKey(steps), state, a, params)
        np.testing.assert_array_equal(np.asarray(obs), ale_obs, err_msg=f"step {steps}")
        assert float(info["raw_reward"]) == ale_reward and bool(term) == ale_term, steps
        score += ale_reward
        steps += 1
        if ale_term or ale_trunc:
            break
    assert steps > 500 and score <= -15
