"""VectorEnv: resets copied from the reset table equal resets emulated by ``initial``, chunked stepping
equals one vmap, and the table is checked against the params it was built from."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpong
from jaxpong import wrappers as W
from jaxpong.core import reset_from_table
from jaxpong.vector import VectorEnv


class _NoTable(W.Environment):
    """The same env with its reset table hidden, so VectorEnv emulates every reset."""

    def __init__(self, env):
        self.env = env
        self.num_actions, self.action_names = env.num_actions, env.action_names
        self.observation_shape, self.observation_dtype = env.observation_shape, env.observation_dtype

    def default_params(self):
        return self.env.default_params()

    def initial(self, key, params):
        return self.env.initial(key, params)

    def transition(self, key, state, action, params):
        return self.env.transition(key, state, action, params)


def _leaves_equal(a, b):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))


@pytest.mark.parametrize(
    "env_id, kwargs",
    [("PongDQN-v0", {}), ("PongDQN-v0", {"noop_max": 0}), ("Pong-v5", {}), ("PongNoFrameskip-v4", {})],
)
def test_reset_table_rows_are_initial(env_id, kwargs):
    env, params = jaxpong.make(env_id, **kwargs)
    keys = jax.random.split(jax.random.PRNGKey(3), 64)
    expected = jax.jit(jax.vmap(env.initial, in_axes=(0, None)))(keys, params)
    table = jax.jit(env.reset_table)(params)
    rows = jax.vmap(env.reset_row)(keys)
    assert _leaves_equal(jax.tree_util.tree_map(lambda t: t[rows], table), expected)
    if env_id == "PongDQN-v0" and not kwargs:
        assert jax.tree_util.tree_leaves(table)[0].shape[0] == 30 and len(np.unique(np.asarray(rows))) > 20


def test_reset_from_table_is_initial_with_a_table_and_without():
    """The one reset callers use: the table's row where the env has a table, ``initial`` where not."""
    env, params = jaxpong.make("PongDQN-v0")
    keys = jax.random.split(jax.random.PRNGKey(5), 16)
    expected = jax.jit(jax.vmap(env.initial, in_axes=(0, None)))(keys, params)
    table = jax.jit(env.reset_table)(params)
    from_table = jax.jit(jax.vmap(lambda k: reset_from_table(env, k, params, table)))(keys)
    hidden = _NoTable(env)
    assert hidden.reset_table(params) is None
    emulated = jax.jit(jax.vmap(lambda k: reset_from_table(hidden, k, params, None)))(keys)
    assert _leaves_equal(from_table, expected) and _leaves_equal(emulated, expected)
    assert len(np.unique(np.asarray(jax.vmap(env.reset_row)(keys)))) > 1  # the keys pick different rows


def test_table_resets_and_chunks_equal_emulated_resets_step_for_step():
    env, params = jaxpong.make("PongDQN-v0", max_num_frames_per_episode=150)  # episodes of ~20-37 steps
    n = 8
    variants = {
        "table": VectorEnv(env, n),
        "emulated": VectorEnv(_NoTable(env), n),
        "chunks of 2": VectorEnv(env, n, chunk=2),
    }
    runs = {}
    for name, venv in variants.items():
        obs, state = venv.reset(jax.random.PRNGKey(0), params)
        transition = jax.jit(venv.transition)
        record = [obs]
        for t in range(90):
            actions = jnp.asarray(np.random.default_rng(t).integers(0, 3, n))
            obs, state, r, term, trunc, info = transition(jax.random.PRNGKey(t), state, actions, params)
            record.append((obs, r, term, trunc, info["final_observation"], info["episode"], state.env_state))
        runs[name] = record
    ends = sum(int(np.asarray(step[2] | step[3]).sum()) for step in runs["table"][1:])
    assert ends >= 16  # every env reset at least twice
    # The cap bounds every episode: ceil(150 / 4) steps, fewer by up to 30 no-op frames.
    limit = env.episode_step_limit(params)
    lengths = np.concatenate([np.asarray(step[5]["length"])[np.asarray(step[2] | step[3])] for step in runs["table"][1:]])
    assert limit == 38 and lengths.max() <= limit and lengths.min() >= -(-(150 - 30) // 4)
    assert _leaves_equal(runs["table"], runs["emulated"])
    assert _leaves_equal(runs["table"], runs["chunks of 2"])


def test_step_refuses_params_the_table_was_not_built_from():
    env, params = jaxpong.make("PongDQN-v0")
    venv = VectorEnv(env, 2)
    _, state = venv.reset(jax.random.PRNGKey(0), params)
    other = params.replace(max_num_frames_per_episode=500)
    with pytest.raises(ValueError, match="differ from those this VectorEnv's state was reset with"):
        venv.step(jax.random.PRNGKey(1), state, jnp.array([0, 1]), other)
    with pytest.raises(ValueError, match="invalid chunk 0"):
        VectorEnv(env, 2, chunk=0)
