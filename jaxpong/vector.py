"""N envs under ``vmap`` with auto-reset and episode statistics, pure and scan-friendly.

Auto-reset is same-step: the step on which an env's episode ends returns the first observation of
its next episode, with the last one in ``info["final_observation"]`` and the finished episode's
statistics in ``info["episode"]`` (valid where ``info["done"]``). The reset runs under a
``lax.cond`` on "any env done", so the many steps on which no episode ends pay no reset (a reset of
``PongDQN-v0`` emulates up to 30 no-op frames).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxpong.core import Environment, select_tree
from jaxpong.sharding import Shards


@struct.dataclass
class VectorState:
    env_state: object  # batched
    episode_return: jax.Array  # (N,) float32, the env's (possibly shaped) reward summed
    episode_raw_return: jax.Array  # (N,) float32, the game's reward summed: the raw score difference
    episode_length: jax.Array  # (N,) int32, agent steps


class VectorEnv:
    """``num_envs`` copies of ``env``: ``reset(key, params) -> (obs[N], state)``,
    ``step(key, state, actions[N], params) -> (obs[N], state, reward[N], terminated[N], truncated[N], info)``."""

    def __init__(self, env: Environment, num_envs: int, shards: Shards = Shards()):
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"invalid num_envs {num_envs!r}: must be an integer >= 1")
        self.env = env
        self.num_envs = num_envs
        # Under shard_map each device holds local_envs of the num_envs; keys are drawn for all
        # num_envs and sliced, so env i sees the same randomness however many devices there are.
        self.shards = shards
        self.local_envs = shards.local(num_envs)
        self.num_actions = env.num_actions
        self.observation_shape = env.observation_shape
        self.single_observation_shape = env.observation_shape

    def default_params(self):
        return self.env.default_params()

    def reset(self, key, params=None):
        params = self.default_params() if params is None else params
        self.env.check_params(params)
        return self._jit("initial")(key, params)

    def step(self, key, state, actions, params=None):
        params = self.default_params() if params is None else params
        self.env.check_action(actions)
        return self._jit("transition")(key, state, actions, params)

    def _jit(self, name):
        cache = self.__dict__.setdefault("_jit_cache", {})
        if name not in cache:
            cache[name] = jax.jit(getattr(self, name))
        return cache[name]

    def _reset_all(self, key, params):
        keys = self.shards.take(jax.random.split(key, self.num_envs))
        return jax.vmap(self.env.initial, in_axes=(0, None))(keys, params)

    def initial(self, key, params):
        obs, env_state = self._reset_all(key, params)
        zeros = jnp.zeros(self.local_envs, jnp.float32)
        return obs, VectorState(env_state, zeros, zeros, jnp.zeros(self.local_envs, jnp.int32))

    def transition(self, key, state: VectorState, actions, params):
        key_step, key_reset = jax.random.split(key)
        keys = self.shards.take(jax.random.split(key_step, self.num_envs))
        obs, env_state, reward, terminated, truncated, info = jax.vmap(
            self.env.transition, in_axes=(0, 0, 0, None)
        )(keys, state.env_state, actions, params)
        done = terminated | truncated
        raw_reward = info.get("raw_reward", reward)
        episode = {
            "return": state.episode_return + reward,
            "raw_return": state.episode_raw_return + raw_reward,
            "length": state.episode_length + 1,
        }

        def reset_done(_):
            fresh_obs, fresh_state = self._reset_all(key_reset, params)
            return select_tree(done, fresh_obs, obs), select_tree(done, fresh_state, env_state)

        next_obs, next_env_state = jax.lax.cond(done.any(), reset_done, lambda _: (obs, env_state), None)
        keep = ~done
        new_state = VectorState(
            env_state=next_env_state,
            episode_return=jnp.where(keep, episode["return"], 0.0),
            episode_raw_return=jnp.where(keep, episode["raw_return"], 0.0),
            episode_length=jnp.where(keep, episode["length"], 0),
        )
        info = info | {"done": done, "final_observation": obs, "episode": episode}
        return next_obs, new_state, reward, terminated, truncated, info
