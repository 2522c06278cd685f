"""N envs under ``vmap`` with auto-reset and episode statistics, pure and scan-friendly.

Auto-reset is same-step: the step on which an env's episode ends returns the first observation of
its next episode, with the last one in ``info["final_observation"]`` and the finished episode's
statistics in ``info["episode"]`` (valid where ``info["done"]``).

Resets come from a table: ALE's reset is deterministic and a no-op start only varies its count, so
``initial`` builds every possible reset once (``env.reset_table``: 30 rows for ``PongDQN-v0``) and
keeps it in the state; an ending env gets its row copied in, and only the envs that ended are
touched. An env without a table is reset by its ``initial``, all envs under a ``lax.cond`` on "any
env done". The table is built from the ``params`` given to ``initial``; ``step`` checks that later
params match them.

``chunk`` steps the envs in chunks (``lax.map`` over ``vmap``) with the same envs and random
numbers. It is off by default: with frames held as game states and resets from the table, a
``PongDQN-v0`` env's working set is its 28 KB frame stack, steps/s per env holds from N = 64 to
1024 on a 2-core CPU, and chunks of 64 measured 2x slower there (``benchmarks/README.md``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxpong.core import Environment, reset_from_table, select_tree
from jaxpong.sharding import Shards
from jaxpong.tree import RowPacking


@struct.dataclass
class VectorState:
    env_state: object  # batched
    episode_return: jax.Array  # (N,) float32, the env's (possibly shaped) reward summed
    episode_raw_return: jax.Array  # (N,) float32, the game's reward summed: the raw score difference
    episode_length: jax.Array  # (N,) int32, agent steps
    reset_table: object = None  # (obs[K], state[K]) of env.reset_table(params), shared by all envs


class VectorEnv:
    """``num_envs`` copies of ``env``: ``reset(key, params) -> (obs[N], state)``,
    ``step(key, state, actions[N], params) -> (obs[N], state, reward[N], terminated[N], truncated[N], info)``."""

    def __init__(self, env: Environment, num_envs: int, shards: Shards = Shards(), chunk: int | None = None):
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"invalid num_envs {num_envs!r}: must be an integer >= 1")
        if chunk is not None and (not isinstance(chunk, int) or chunk < 1):
            raise ValueError(f"invalid chunk {chunk!r}: must be an integer >= 1 (or None for the default)")
        self.chunk = chunk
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
        obs, state = self._jit("initial")(key, params)
        if state.reset_table is not None:
            self._table_params = params
        return obs, state

    def step(self, key, state, actions, params=None):
        params = self.default_params() if params is None else params
        self.env.check_action(actions)
        self.check_table_params(state, params)
        return self._jit("transition")(key, state, actions, params)

    def state_spec(self, env_axis):
        """The ``PartitionSpec`` tree of a ``VectorState`` whose envs are split over ``env_axis``:
        per-env arrays split, the reset table replicated."""
        return VectorState(env_state=env_axis, episode_return=env_axis, episode_raw_return=env_axis,
                           episode_length=env_axis, reset_table=jax.sharding.PartitionSpec())

    def check_table_params(self, state: VectorState, params):
        """Raise ``ValueError`` when concrete ``params`` differ from those the reset table was built from."""
        if state.reset_table is None or any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(params)):
            return
        built = self.__dict__.get("_table_params", params)
        same = jax.tree_util.tree_structure(params) == jax.tree_util.tree_structure(built) and all(
            np.array_equal(np.asarray(a), np.asarray(b))
            for a, b in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(built))
        )
        if not same:
            raise ValueError(
                f"params {params!r} differ from those this VectorEnv's state was reset with "
                f"({self._table_params!r}): its reset table holds their resets; call reset with the new params"
            )

    def _jit(self, name):
        cache = self.__dict__.setdefault("_jit_cache", {})
        if name not in cache:
            cache[name] = jax.jit(getattr(self, name))
        return cache[name]

    def _map_envs(self, fn, *args):
        """``vmap(fn)`` over the local envs, in chunks of ``chunk`` when that divides them."""
        chunk, n = self.chunk, self.local_envs
        if chunk is None or chunk >= n or n % chunk:
            return jax.vmap(fn)(*args)
        split = lambda x: x.reshape((n // chunk, chunk) + x.shape[1:])
        out = jax.lax.map(lambda a: jax.vmap(fn)(*a), jax.tree_util.tree_map(split, args))
        return jax.tree_util.tree_map(lambda x: x.reshape((n,) + x.shape[2:]), out)

    def _env_keys(self, key):
        return self.shards.take(jax.random.split(key, self.num_envs))

    def _reset_all(self, key, params):
        initial = self.env.traced("initial")
        return self._map_envs(lambda k: initial(k, params), self._env_keys(key))

    def reset_table(self, params):
        """The env's reset table (``None`` where it has none), computed by a program of its own: a
        trainer's init and its evaluation player take it as an input instead of each compiling the
        env's no-op resets into theirs. Called outside a trace it runs that program (compiled once
        per process and env, as ``params`` are its arguments); inside one, it is part of the caller."""
        return self.env.traced("reset_table")(params)

    def initial(self, key, params, table=None):
        """``(obs[N], state)``; ``table``: this env's ``reset_table(params)`` where the caller has it
        already (it must be built from ``params``), else it is built here."""
        table = self.reset_table(params) if table is None else table
        if table is None:
            obs, env_state = self._reset_all(key, params)
        else:
            obs, env_state = jax.vmap(lambda k: reset_from_table(self.env, k, params, table))(self._env_keys(key))
        zeros = jnp.zeros(self.local_envs, jnp.float32)
        return obs, VectorState(env_state, zeros, zeros, jnp.zeros(self.local_envs, jnp.int32), table)

    def _reset_from_table(self, key, params, table, done, obs, env_state):
        """Copy each ended env's reset row in, one env at a time: the work is the envs that ended
        (their keys too: env i's key is drawn only when it ended, as ``initial`` would draw it).
        The loop writes the state packed (``RowPacking``): a few arrays instead of ~90 leaves."""
        packing = RowPacking.of((obs, env_state))

        def reset_ended(_):
            rows = packing.pack(table)  # row r: reset_from_table's outcome for reset_row r

            def one(carry):
                current, left = carry
                i = jnp.argmax(left)
                row = self.env.reset_row(self._env_keys(key)[i])
                current = tuple(jax.lax.dynamic_update_index_in_dim(x, t[row], i, 0) for x, t in zip(current, rows))
                return current, left.at[i].set(False)

            current, _ = jax.lax.while_loop(lambda c: c[1].any(), one, (packing.pack((obs, env_state)), done))
            return packing.unpack(current)

        return jax.lax.cond(done.any(), reset_ended, lambda _: (obs, env_state), None)

    def transition(self, key, state: VectorState, actions, params):
        key_step, key_reset = jax.random.split(key)
        transition = self.env.traced("transition")
        obs, env_state, reward, terminated, truncated, info = self._map_envs(
            lambda k, s, a: transition(k, s, a, params), self._env_keys(key_step), state.env_state, actions
        )
        done = terminated | truncated
        raw_reward = info.get("raw_reward", reward)
        episode = {
            "return": state.episode_return + reward,
            "raw_return": state.episode_raw_return + raw_reward,
            "length": state.episode_length + 1,
        }

        if state.reset_table is None:
            def reset_done(_):
                fresh_obs, fresh_state = self._reset_all(key_reset, params)
                return select_tree(done, fresh_obs, obs), select_tree(done, fresh_state, env_state)

            next_obs, next_env_state = jax.lax.cond(done.any(), reset_done, lambda _: (obs, env_state), None)
        else:
            next_obs, next_env_state = self._reset_from_table(key_reset, params, state.reset_table, done, obs, env_state)
        keep = ~done
        new_state = VectorState(
            env_state=next_env_state,
            episode_return=jnp.where(keep, episode["return"], 0.0),
            episode_raw_return=jnp.where(keep, episode["raw_return"], 0.0),
            episode_length=jnp.where(keep, episode["length"], 0),
            reset_table=state.reset_table,
        )
        info = info | {"done": done, "final_observation": obs, "episode": episode}
        return next_obs, new_state, reward, terminated, truncated, info

