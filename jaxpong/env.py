"""The raw game's face: gymnax-style ``reset`` / ``step`` / ``render``, one emulator frame per step.

``reset(key, params) -> (obs, state)`` and ``step(key, state, action, params) -> (obs, state, reward,
terminated, truncated, info)`` are pure and ``jit``/``vmap``-able; ``obs`` is ALE's RGB frame
``uint8[210, 160, 3]``. The game itself is deterministic (ALE's reset applies no random no-ops), so
``key`` is accepted for the common signature and used only by the wrappers (sticky actions, no-op
starts).

Actions follow ALE's Pong order: 0 NOOP, 1 FIRE, 2 RIGHT (up), 3 LEFT (down), 4 RIGHTFIRE,
5 LEFTFIRE. A concrete action outside 0..5 raises ``ValueError``. Inside ``jit`` the value cannot
be checked without a host round trip, so a traced action outside 0..5 moves nothing and presses
nothing: it acts as NOOP. Validate on the host (``check_action``) when the source is untrusted.

Once a side reaches 21 (``terminated``) or the frame cap is reached (``truncated``) ALE stops
emulating: further steps return the same frame and state with reward 0, as ALE does.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxpong import game
from jaxpong import render as _render
from jaxpong.game import ACTION_NAMES, NUM_ACTIONS
from jaxpong.state import EnvParams, EnvState, initial_state
from jaxpong.tree import select_tree

__all__ = [
    "ACTION_NAMES",
    "NUM_ACTIONS",
    "EnvParams",
    "EnvState",
    "check_action",
    "default_params",
    "render",
    "render_grayscale",
    "reset",
    "step",
]

OBSERVATION_SHAPE = (_render.HEIGHT, _render.WIDTH, 3)


def default_params() -> EnvParams:
    return EnvParams()


def check_action(action, num_actions: int = NUM_ACTIONS, names=ACTION_NAMES):
    """Raise ``ValueError`` naming any concrete action outside ``0..num_actions-1``.

    Traced values (inside ``jit``/``vmap``) pass through unchecked.
    """
    if isinstance(action, jax.core.Tracer):
        return
    a = np.asarray(action)
    allowed = ", ".join(f"{i} {n}" for i, n in enumerate(names))
    if a.dtype.kind not in "iub":
        raise ValueError(f"invalid action {a.tolist()!r}: an integer is required ({allowed})")
    bad = a[(a < 0) | (a >= num_actions)]
    if bad.size:
        raise ValueError(
            f"invalid action {bad.flat[0].item()!r}: allowed actions are 0..{num_actions - 1} ({allowed})"
        )


def check_params(params: EnvParams):
    cap = params.max_num_frames_per_episode
    if isinstance(cap, jax.core.Tracer):
        return
    if int(np.asarray(cap)) < 0:
        raise ValueError(
            f"invalid max_num_frames_per_episode {cap!r}: must be >= 0 (0 disables truncation)"
        )


def render(state: EnvState):
    """uint8[210, 160, 3]: the frame ALE shows for ``state``."""
    return _render.render(state)


def render_grayscale(state: EnvState):
    """uint8[210, 160]: ALE's grayscale frame for ``state``."""
    return _render.render_grayscale(state)


def is_truncated(state: EnvState, params: EnvParams):
    """ALE's truncation: the episode's frame count reached the cap (0 = no cap)."""
    cap = jnp.asarray(params.max_num_frames_per_episode)
    return (cap > 0) & (state.episode_frame >= cap)


def reset_pure(params: EnvParams):
    """``reset`` without host checks, for use inside ``jit``."""
    state = initial_state()
    return _render.render(state), state


_reset = jax.jit(reset_pure)


def step_state(state: EnvState, action, params: EnvParams):
    """One frame without drawing: ``(state, reward, terminated, truncated, info)``.

    For wrappers that observe only some frames (frameskip): the picture is a pure function of the
    state, so ``render(state)`` afterwards gives the same frame ``step`` would have returned.
    """
    ended = state.game_over | is_truncated(state, params)
    advanced, events = game.step_frame(state, action)
    new_state = select_tree(ended, state, advanced)
    reward = jnp.where(ended, 0, events["reward"]).astype(jnp.float32)
    terminated = new_state.game_over
    truncated = is_truncated(new_state, params)
    info = {
        "score_player": new_state.score_player,
        "score_enemy": new_state.score_enemy,
        "player_hit": events["player_hit"] & ~ended,
        "ball_in_play": (new_state.ball_y != 0) & (new_state.serve_timer == 0),
        "ball_x": new_state.ball_x,
        "ball_y": new_state.ball_y,
        "ball_dx": new_state.ball_dx,
        "player_y": new_state.player_y,
        "enemy_y": new_state.enemy_y,
        "episode_frame": new_state.episode_frame,
    }
    return new_state, reward, terminated, truncated, info


def step_pure(state: EnvState, action, params: EnvParams):
    """``step`` without host checks, for use inside ``jit``."""
    new_state, reward, terminated, truncated, info = step_state(state, action, params)
    return _render.render(new_state), new_state, reward, terminated, truncated, info


_step = jax.jit(step_pure)


def reset(key, params: EnvParams | None = None):
    """ALE's reset: ``(obs, state)``, obs the reset frame (attract colours, stale ball)."""
    del key  # ALE's reset is deterministic
    params = default_params() if params is None else params
    check_params(params)
    return _reset(params)


def step(key, state: EnvState, action, params: EnvParams | None = None):
    """One emulator frame: ``(obs, state, reward, terminated, truncated, info)``."""
    del key  # the raw game draws no random numbers
    params = default_params() if params is None else params
    check_action(action)
    check_params(params)
    return _step(state, action, params)
