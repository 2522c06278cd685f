"""The environment interface every jaxpong env and wrapper shares, and the raw game behind it.

An environment is a small Python object holding only static configuration (what changes shapes or
control flow: frame skip, screen size, action set); everything that varies at run time lives in the
``params`` pytree, and all state in the ``state`` pytree, so ``reset`` and ``step`` are pure and can be
``jit``-ed, ``vmap``-ed and ``scan``-ned. Besides the gymnax-style pair, each env exposes what outer
wrappers need without a detour through pixels: ``game_state(state)`` (the raw game underneath) and
``frame_info`` aggregated over the frames a step covered.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxpong import env as raw
from jaxpong import render
from jaxpong.state import EnvParams, EnvState, initial_state
from jaxpong.tree import RowPacking, select_tree  # noqa: F401  (select_tree re-exported for wrappers)


class Environment:
    """Base class: ``reset(key, params) -> (obs, state)``; ``step(key, state, action, params) ->
    (obs, state, reward, terminated, truncated, info)``.

    ``step`` and ``reset`` check concrete arguments on the host (a bad action or parameter raises a
    ``ValueError`` naming it) and run a jitted ``transition`` / ``initial``; subclasses implement
    those two pure functions, and wrappers call their inner env's pure functions directly.
    """

    num_actions: int
    observation_shape: tuple
    observation_dtype = jnp.uint8
    action_names: tuple

    def default_params(self):
        raise NotImplementedError

    def check_params(self, params):
        """Raise ``ValueError`` on a concrete parameter out of range (traced values pass)."""

    def initial(self, key, params):
        """Pure reset: ``(obs, state)``."""
        raise NotImplementedError

    def transition(self, key, state, action, params):
        """Pure step: ``(obs, state, reward, terminated, truncated, info)``."""
        raise NotImplementedError

    def initial_state(self, key, params):
        """``initial``'s state alone, for wrappers that draw their own observations (an env whose
        observation is costly to trace overrides it to skip drawing one)."""
        return self.initial(key, params)[1]

    def episode_step_limit(self, params) -> int | None:
        """The most agent steps an episode can last under ``params``' frame cap, or ``None`` where
        there is no cap (or it is traced). Each step emulates at least one frame until the episode
        ends, so the cap bounds the steps: a player sizes its scan chunks by it instead of scanning
        past the end of every game."""
        return None

    def reset_table(self, params):
        """Every outcome of ``initial``: ``(obs[K], state[K])`` such that ``initial(key, params)`` is
        row ``reset_row(key)`` of it, or ``None`` where a reset is not one of a few fixed outcomes.

        ALE's reset is deterministic and no-op starts only vary their count, so a vector env can
        build this once and reset an env by copying a row instead of emulating the no-ops again.
        """
        return None

    def reset_row(self, key):
        """The row of ``reset_table`` that ``initial(key, ...)`` returns."""
        raise NotImplementedError

    def reset(self, key, params=None):
        params = self.default_params() if params is None else params
        self.check_params(params)
        return self._jitted("initial")(key, params)

    def step(self, key, state, action, params=None):
        params = self.default_params() if params is None else params
        self.check_action(action)
        self.check_params(params)
        return self._jitted("transition")(key, state, action, params)

    def traced(self, name: str):
        """This env's pure ``initial``, ``transition`` or ``reset_table`` as a nested ``jax.jit``, one
        per env object. Called inside an outer jit, it is traced once per process and argument
        shapes: the programs that step one env (a training chunk, its probe states, the evaluation
        player, the GIF) share one trace of it instead of tracing it each (tracing and lowering,
        not XLA, are most of a warm-cache start). XLA inlines the call: what runs is unchanged."""
        if name not in ("initial", "transition", "reset_table"):
            raise ValueError(f"invalid name {name!r}: traced() wraps 'initial', 'transition' or 'reset_table'")
        return self._jitted(name)

    def _jitted(self, name):
        cache = self.__dict__.setdefault("_jit_cache", {})
        if name not in cache:
            cache[name] = jax.jit(getattr(self, name))
        return cache[name]

    def game_state(self, state) -> EnvState:
        """The raw game state inside this env's state."""
        raise NotImplementedError

    def check_action(self, action):
        raw.check_action(action, self.num_actions, self.action_names)

    def __repr__(self):
        return f"{type(self).__name__}({self._describe()})"

    def _describe(self) -> str:
        return ""


class Wrapper(Environment):
    """An env around ``env`` that keeps its params, state, resets and observations, so a subclass
    overrides only what it changes (which actions there are, what the reward is); the rest is
    ``env``'s own pure functions, called directly."""

    def __init__(self, env: Environment):
        self.env = env
        self.num_actions = env.num_actions
        self.action_names = env.action_names
        self.observation_shape = env.observation_shape
        self.observation_dtype = env.observation_dtype

    def default_params(self):
        return self.env.default_params()

    def game_state(self, state):
        return self.env.game_state(state)

    def check_params(self, params):
        self.env.check_params(params)

    def initial(self, key, params):
        return self.env.initial(key, params)

    def reset_table(self, params):
        return self.env.reset_table(params)

    def reset_row(self, key):
        return self.env.reset_row(key)

    def episode_step_limit(self, params) -> int | None:
        return self.env.episode_step_limit(params)

    def transition(self, key, state, action, params):
        return self.env.transition(key, state, action, params)


def frame_cap_steps(cap, frames_per_step: int) -> int | None:
    """Agent steps of ``frames_per_step`` emulated frames that a frame cap allows (``None``: no cap,
    0, or a traced one)."""
    if isinstance(cap, jax.core.Tracer) or int(cap) <= 0:
        return None
    return -(-int(cap) // frames_per_step)


def reset_from_table(env: Environment, key, params, table):
    """``env.initial(key, params)``, read from ``table = env.reset_table(params)`` (the table's
    definition) where the env has one: a program that has the table does not emulate the no-op
    start again. With ``table=None`` (an env without one) it is ``initial`` itself, so callers need
    not branch."""
    if table is None:
        return env.traced("initial")(key, params)
    # The row is read from the table packed (``RowPacking``): a few reads, not one per leaf.
    packing = RowPacking.of(table)
    row = env.reset_row(key)
    picked = packing.unpack(tuple(jax.lax.dynamic_index_in_dim(t, row, keepdims=True) for t in packing.pack(table)))
    return jax.tree_util.tree_map(lambda x: x[0], picked)


def deterministic_reset_table(env: Environment, params):
    """The one-row table of an env whose reset ignores its key."""
    return jax.tree_util.tree_map(lambda x: x[None], env.initial(jax.random.PRNGKey(0), params))


class RawPong(Environment):
    """The raw game: one emulator frame per step, RGB observations, ALE's 6 Pong actions."""

    num_actions = raw.NUM_ACTIONS
    observation_shape = (render.HEIGHT, render.WIDTH, 3)
    action_names = raw.ACTION_NAMES

    def default_params(self) -> EnvParams:
        return EnvParams()

    def check_params(self, params):
        raw.check_params(params)

    def initial(self, key, params):
        return raw.reset_pure(params)

    def initial_state(self, key, params):
        return initial_state()

    def reset_table(self, params):
        return deterministic_reset_table(self, params)

    def reset_row(self, key):
        return jnp.int32(0)

    def episode_step_limit(self, params) -> int | None:
        return frame_cap_steps(params.max_num_frames_per_episode, 1)

    def transition(self, key, state, action, params):
        return raw.step_pure(state, action, params)

    def step_state(self, key, state, action, params):
        """One frame without drawing it (for wrappers that observe only some frames)."""
        del key
        return raw.step_state(state, action, params)

    def game_state(self, state) -> EnvState:
        return state
