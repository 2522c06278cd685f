"""jaxpong behind gymnasium's API, so code written for ``ALE/Pong-v5`` through gymnasium runs unchanged.

jaxpong's own interface is pure and functional (``reset(key, params)`` / ``step(key, state, action,
params)``), which is what ``jit``/``vmap``/``scan`` want, but most RL code is written against
gymnasium's stateful ``Env`` and ``VectorEnv``. This module is the thin adapter between the two:

- ``JaxPongEnv``: a ``gymnasium.Env`` over ``jaxpong.make(env_id, **kwargs)``; numpy observations,
  python ``float`` / ``bool`` rewards and flags, numpy-scalar infos (what ``check_env`` demands);
  reproducible seeding (the JAX key is drawn from ``self.np_random``); ``render_mode="rgb_array"``.
- ``JaxPongVectorEnv``: a ``gymnasium.vector.VectorEnv`` over ``jaxpong.vector.VectorEnv`` (all copies
  in one jitted, vmapped step), gymnasium's SAME_STEP auto-reset conventions (``final_obs``,
  ``final_info`` and ``_key`` masks, as ``SyncVectorEnv``) and episode statistics in ``info["episode"]``
  (``r``, ``l``, ``raw_score``; mask ``_episode``), as ``RecordEpisodeStatistics``.
- ``register()``: the gymnasium ids ``jaxpong/Pong-v5``, ``jaxpong/PongNoFrameskip-v4`` and
  ``jaxpong/PongDQN-v0``; run on import, so ``import env.gym`` (or
  ``gymnasium.make("env.gym:jaxpong/Pong-v5")``) is all that is needed. Extra ``gymnasium.make``
  keywords (``repeat_action_probability``, ``max_num_frames_per_episode``, ...) go to ``jaxpong.make``;
  ``gymnasium.make_vec`` builds a ``JaxPongVectorEnv`` directly.

Compiled functions are cached per env id and static keywords (runtime ones such as
``repeat_action_probability`` are jit arguments), so the copies gymnasium makes of an env (e.g.
``check_env`` rebuilding it for each render mode) and envs differing only in runtime parameters do
not compile again.
"""

from __future__ import annotations

import dataclasses

import gymnasium
import jax
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

import jaxpong
from jaxpong import env as raw
from jaxpong.vector import VectorEnv
from jaxpong.wrappers import game_info

ENV_IDS = tuple(jaxpong.REGISTRY)  # "Pong-v5", "PongNoFrameskip-v4", "PongDQN-v0"
METADATA = {"render_modes": ["rgb_array"], "render_fps": 60}

_COMPILED: dict = {}


class _Compiled:
    """One jaxpong env's jitted pure functions (each step splits the key it is given)."""

    def __init__(self, env):
        self.env = env

        def reset(key, params):
            obs, state = env.initial(key, params)
            return obs, state, game_info(env.game_state(state))

        def step(key, state, action, params):
            key, sub = jax.random.split(key)
            return key, env.transition(sub, state, action, params)

        self.reset = jax.jit(reset)
        self.step = jax.jit(step)
        self.render = jax.jit(lambda state: raw.render(env.game_state(state)))
        self._vector = {}

    def vector(self, num_envs):
        """``(VectorEnv, jitted initial, jitted step, jitted render)`` for ``num_envs`` copies."""
        if num_envs not in self._vector:
            vec = VectorEnv(self.env, num_envs)

            def step(key, state, actions, params):
                key, sub = jax.random.split(key)
                return key, vec.transition(sub, state, actions, params)

            def initial(key, params):
                obs, state = vec.initial(key, params)
                return obs, state, game_info(self.env.game_state(state.env_state))  # elementwise

            render = jax.vmap(lambda state: raw.render(self.env.game_state(state)))
            self._vector[num_envs] = (vec, jax.jit(initial), jax.jit(step), jax.jit(render))
        return self._vector[num_envs]


def _compiled(env_id, kwargs) -> tuple[_Compiled, object]:
    """``(compiled functions, params)``. Keywords that are fields of the params pytree (e.g.
    ``repeat_action_probability``) are runtime arguments, so they do not split the cache."""
    env, params = jaxpong.make(env_id, **kwargs)  # raises ValueError on a bad id / keyword / value
    runtime = {f.name for f in dataclasses.fields(params)} if dataclasses.is_dataclass(params) else set()
    cache_key = (env_id, repr(sorted((k, v) for k, v in kwargs.items() if k not in runtime)))
    if cache_key not in _COMPILED:
        _COMPILED[cache_key] = _Compiled(env)
    return _COMPILED[cache_key], params


def _observation_space(env):
    shape, dtype = tuple(env.observation_shape), np.dtype(env.observation_dtype)
    if dtype == np.float32:
        return spaces.Box(0.0, 1.0, shape, np.float32)
    return spaces.Box(0, 255, shape, np.uint8)


def _seed_key(rng: np.random.Generator):
    """A JAX key (raw ``uint32[2]``) drawn from a numpy generator: seeding numpy seeds JAX."""
    return rng.integers(0, 2**32, size=2, dtype=np.uint32)


def _host_info(info: dict) -> dict:
    """jaxpong's info (already on the host) plus ALE's own keys, 0-d arrays as numpy scalars."""
    out = {"lives": np.int32(0)}  # ALE's info keys; Pong has no lives
    if "episode_frame" in info:
        out["episode_frame_number"] = info["episode_frame"]
    out.update(info)
    return {k: (v[()] if isinstance(v, np.ndarray) and v.ndim == 0 else v) for k, v in out.items()}


def _check_render_mode(render_mode):
    if render_mode is not None and render_mode not in METADATA["render_modes"]:
        raise ValueError(f"invalid render_mode {render_mode!r}: supported are None, 'rgb_array'")
    return render_mode


class JaxPongEnv(gymnasium.Env):
    """``gymnasium.Env`` over ``jaxpong.make(env_id, **kwargs)``."""

    metadata = METADATA

    def __init__(self, env_id: str = "Pong-v5", render_mode: str | None = None, **kwargs):
        self.render_mode = _check_render_mode(render_mode)
        self.env_id = env_id
        self._fns, self.params = _compiled(env_id, kwargs)
        self.jax_env = self._fns.env
        self.observation_space = _observation_space(self.jax_env)
        self.action_space = spaces.Discrete(self.jax_env.num_actions)
        self._key = None
        self._state = None

    def get_action_meanings(self) -> list[str]:
        """ALE's action names, as ``AtariEnv.get_action_meanings`` (wrappers such as FireReset use it)."""
        return list(self.jax_env.action_names)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        key, self._key = _seed_key(self.np_random), _seed_key(self.np_random)
        obs, self._state, info = self._fns.reset(key, self.params)
        obs, info = jax.device_get((obs, info))
        return np.array(obs), _host_info(info)

    def step(self, action):
        if self._state is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        if np.ndim(action) != 0:
            raise ValueError(f"invalid action {action!r}: expected a single integer action")
        self.jax_env.check_action(action)
        self._key, (obs, self._state, reward, terminated, truncated, info) = self._fns.step(
            self._key, self._state, np.int32(action), self.params
        )
        obs, reward, terminated, truncated, info = jax.device_get((obs, reward, terminated, truncated, info))
        return np.array(obs), float(reward), bool(terminated), bool(truncated), _host_info(info)

    def render(self):
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; use render_mode='rgb_array'")
            return None
        if self._state is None:
            raise gymnasium.error.ResetNeeded("call reset() before render()")
        return np.array(self._fns.render(self._state))


class JaxPongVectorEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` copies of ``jaxpong.make(env_id, **kwargs)`` stepped together under ``vmap``.

    Auto-reset is SAME_STEP: the step on which env i's episode ends returns its next episode's first
    observation, with the last one in ``info["final_obs"][i]`` and that step's info in
    ``info["final_info"]`` (masks ``_final_obs``, ``_final_info``). Unlike ``SyncVectorEnv``, the
    top-level info of a finished env is its last step's info, not the new episode's reset info.
    ``info["episode"]`` (mask ``_episode``) holds the finished episodes' ``r`` (return), ``l`` (agent
    steps) and ``raw_score`` (the game's reward summed: points won minus lost); pass
    ``record_episode_statistics=False`` to leave it out (e.g. under gymnasium's
    ``RecordEpisodeStatistics``, which refuses an existing ``episode`` key).

    ``reset(seed=s)`` seeds the whole batch from ``s``; per-env seed lists and ``reset_mask`` (a
    DISABLED-mode feature) are not supported.
    """

    def __init__(self, env_id: str = "Pong-v5", num_envs: int = 1, *, render_mode: str | None = None,
                 record_episode_statistics: bool = True, **kwargs):
        self.metadata = dict(METADATA, autoreset_mode=AutoresetMode.SAME_STEP)
        self.render_mode = _check_render_mode(render_mode)
        self.env_id = env_id
        fns, self.params = _compiled(env_id, kwargs)
        self.jax_env = fns.env
        self._vec, self._initial, self._step, self._render = fns.vector(num_envs)  # checks num_envs
        self.num_envs = num_envs
        self.record_episode_statistics = bool(record_episode_statistics)
        self.single_observation_space = _observation_space(self.jax_env)
        self.single_action_space = spaces.Discrete(self.jax_env.num_actions)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._key = None
        self._state = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None and not isinstance(seed, (int, np.integer)):
            raise ValueError(f"invalid seed {seed!r}: JaxPongVectorEnv takes one int seed for the whole batch")
        if options and "reset_mask" in options:
            raise ValueError("reset_mask is not supported: JaxPongVectorEnv auto-resets on the same step")
        super().reset(seed=seed)
        key, self._key = _seed_key(self.np_random), _seed_key(self.np_random)
        obs, self._state, info = self._initial(key, self.params)
        obs, info = jax.device_get((obs, info))
        return np.array(obs), self._batch_info(info)

    def _batch_info(self, info):
        """Per-env arrays with their ``_key`` masks (every env reports every key), as SyncVectorEnv."""
        infos = {}
        for k, v in _host_info(info).items():
            infos[k] = np.broadcast_to(v, (self.num_envs,) + np.shape(v)[1:]).copy()
            infos[f"_{k}"] = np.ones(self.num_envs, np.bool_)
        return infos

    def step(self, actions):
        if self._state is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs,):
            raise ValueError(f"invalid actions {actions.tolist()!r}: expected shape ({self.num_envs},)")
        self.jax_env.check_action(actions)
        self._key, (obs, self._state, reward, terminated, truncated, info) = self._step(
            self._key, self._state, actions.astype(np.int32), self.params
        )
        final_obs = info.pop("final_observation")  # fetched only when an episode ended
        obs, reward, terminated, truncated, info = jax.device_get((obs, reward, terminated, truncated, info))
        done, episode = info.pop("done"), info.pop("episode")
        infos = self._batch_info(info)
        if done.any():  # SyncVectorEnv's SAME_STEP keys: final_obs (object array), final_info, _masks
            masks = {k: done.reshape((-1,) + (1,) * (v.ndim - 1)) for k, v in infos.items()}
            infos["final_info"] = {
                k: done.copy() if k.startswith("_") else np.where(masks[k], v, np.zeros_like(v))
                for k, v in infos.items()
            }
            final_obs = np.array(final_obs)
            infos["final_obs"] = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(done):
                infos["final_obs"][i] = final_obs[i]
            infos["_final_obs"], infos["_final_info"] = done.copy(), done.copy()
            if self.record_episode_statistics:
                infos["episode"] = {
                    "r": np.where(done, episode["return"].astype(np.float64), 0.0),
                    "l": np.where(done, episode["length"], 0),
                    "raw_score": np.where(done, episode["raw_return"].astype(np.float64), 0.0),
                }
                infos["_episode"] = done.copy()
        return (np.array(obs), reward.astype(np.float64), terminated.copy(), truncated.copy(), infos)

    def render(self):
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; use render_mode='rgb_array'")
            return None
        if self._state is None:
            raise gymnasium.error.ResetNeeded("call reset() before render()")
        return tuple(np.array(self._render(self._state.env_state)))


def register() -> None:
    """Register ``jaxpong/<id>`` with gymnasium for every jaxpong id (idempotent)."""
    for env_id in ENV_IDS:
        gym_id = f"jaxpong/{env_id}"
        if gym_id not in gymnasium.registry:
            gymnasium.register(
                id=gym_id,
                entry_point=f"{__name__}:JaxPongEnv",
                vector_entry_point=f"{__name__}:JaxPongVectorEnv",
                kwargs={"env_id": env_id},
            )


register()
