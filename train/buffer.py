"""Replay memory as a pytree of fixed-size arrays with pure ``init`` / ``add`` / ``sample``.

Each observation's newest frame is stored once (a 4-frame stack shares 3 frames with its
neighbours), per env, in a circular array indexed by logical time ``t`` (vector-env step). A stack
is rebuilt from the 4 frames ending at ``t``; frames from before the episode's first observation are
replaced by that first frame, exactly as ``FrameStackObservation`` pads a reset. So stacks never
cross an episode boundary, and 1M transitions of 84x84 frames take 7.06 GB.

Transitions whose episode ended (terminated *or* truncated) are not bootstrapped: the final
observation of an auto-reset episode is not stored. In Pong truncation comes after 27,000 agent
steps, so this treats a handful of transitions per truncated episode as terminal.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxpong.sharding import Shards


@struct.dataclass
class ReplayBuffer:
    frames: jax.Array  # uint8[C, N, H, W]: newest frame of the observation at each step
    actions: jax.Array  # uint8[C, N]
    rewards: jax.Array  # float32[C, N]: reward after the action
    dones: jax.Array  # bool[C, N]: the episode ended after the action
    firsts: jax.Array  # bool[C, N]: the observation is the first of its episode
    count: jax.Array  # int32: steps written so far (logical time of the next write)

    @property
    def steps_capacity(self) -> int:
        return self.frames.shape[0]

    @property
    def num_envs(self) -> int:
        return self.frames.shape[1]


STACK = 4


def init(capacity_transitions: int, num_envs: int, frame_shape=(84, 84)) -> ReplayBuffer:
    """An empty buffer holding ``capacity_transitions`` (split evenly across envs)."""
    steps = capacity_transitions // num_envs
    return ReplayBuffer(
        frames=jnp.zeros((steps, num_envs) + tuple(frame_shape), jnp.uint8),
        actions=jnp.zeros((steps, num_envs), jnp.uint8),
        rewards=jnp.zeros((steps, num_envs), jnp.float32),
        dones=jnp.zeros((steps, num_envs), bool),
        firsts=jnp.zeros((steps, num_envs), bool),
        count=jnp.int32(0),
    )


def add(buffer: ReplayBuffer, obs, actions, rewards, dones, firsts) -> ReplayBuffer:
    """Write one vector step: ``obs`` (N, 4, H, W) stacks (only the newest frame is kept)."""
    i = buffer.count % buffer.steps_capacity
    return buffer.replace(
        frames=buffer.frames.at[i].set(obs[:, -1]),
        actions=buffer.actions.at[i].set(actions.astype(jnp.uint8)),
        rewards=buffer.rewards.at[i].set(rewards.astype(jnp.float32)),
        dones=buffer.dones.at[i].set(jnp.asarray(dones, bool)),
        firsts=buffer.firsts.at[i].set(jnp.asarray(firsts, bool)),
        count=buffer.count + 1,
    )


def valid_range(buffer: ReplayBuffer, n_step: int):
    """Inclusive logical-time range of sampleable steps: the stack's frames still stored, and the
    ``n_step`` later steps written."""
    oldest = jnp.maximum(buffer.count - buffer.steps_capacity, 0)
    low = jnp.where(oldest > 0, oldest + STACK - 1, 0)
    high = buffer.count - 1 - n_step
    return low, high


def can_sample(buffer: ReplayBuffer, n_step: int):
    low, high = valid_range(buffer, n_step)
    return high >= low


def stack_at(buffer: ReplayBuffer, t, env):
    """The observation stack (4, H, W) at logical time ``t`` for env ``env``."""
    window = t - (STACK - 1) + jnp.arange(STACK)
    pos = window % buffer.steps_capacity
    firsts = buffer.firsts[pos, env] & (window >= 0)
    # The latest episode start inside the window: earlier frames belong to another episode.
    start = jnp.max(jnp.where(firsts, window, -1))
    idx = jnp.maximum(window, start) % buffer.steps_capacity
    return buffer.frames[idx, env]


def sample(buffer: ReplayBuffer, key, batch_size: int, n_step: int, gamma: float, shards: Shards = Shards()):
    """A uniform batch of n-step transitions over valid steps and envs.

    Returns ``obs``, ``actions``, ``returns`` (discounted n-step reward, cut at the episode's end),
    ``discounts`` (gamma**n, or 0 if the episode ended within the n steps) and ``next_obs``.

    Sharded (under ``shard_map``, each device holding the buffer of its own envs), the whole batch
    is drawn over all envs as on one device and each device returns its share: the samples of its
    envs, zeros elsewhere. Their sum across devices is the batch; the caller does that sum, in the
    one all-reduce of its step.
    """
    local = buffer.num_envs
    key_t, key_e = jax.random.split(key)
    low, high = valid_range(buffer, n_step)
    t = jax.random.randint(key_t, (batch_size,), low, high + 1)
    env = jax.random.randint(key_e, (batch_size,), 0, local * shards.count) - shards.index() * local
    if shards.count == 1:
        return _gather(buffer, t, env, n_step, gamma)
    mine = (env >= 0) & (env < local)
    batch = _gather(buffer, t, jnp.clip(env, 0, local - 1), n_step, gamma)
    return jax.tree_util.tree_map(lambda x: jnp.where(mine.reshape((-1,) + (1,) * (x.ndim - 1)), x, 0), batch)


def _gather(buffer: ReplayBuffer, t, env, n_step: int, gamma: float):
    batch_size = t.shape[0]
    steps = t[:, None] + jnp.arange(n_step)[None, :]
    pos = steps % buffer.steps_capacity
    rewards = buffer.rewards[pos, env[:, None]]
    dones = buffer.dones[pos, env[:, None]]
    # alive[k]: no episode end among the first k steps.
    alive = jnp.concatenate([jnp.ones((batch_size, 1), bool), ~jnp.cumsum(dones, axis=1).astype(bool)[:, :-1]], axis=1)
    powers = gamma ** jnp.arange(n_step, dtype=jnp.float32)
    returns = jnp.sum(rewards * powers * alive, axis=1)
    discounts = jnp.where(dones.any(axis=1), 0.0, gamma**n_step).astype(jnp.float32)
    stacks = jax.vmap(stack_at, in_axes=(None, 0, 0))
    return {
        "obs": stacks(buffer, t, env),
        "actions": buffer.actions[t % buffer.steps_capacity, env].astype(jnp.int32),
        "returns": returns,
        "discounts": discounts,
        "next_obs": stacks(buffer, t + n_step, env),
    }
