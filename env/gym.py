"""jaxpong behind gymnasium's API, as a drop-in for ale-py's envs.

Code written for ale-py through gymnasium (Stable-Baselines3's and CleanRL's Atari wrappers, gymnasium's
``AtariPreprocessing``) runs on jaxpong with two lines changed::

    import env.gym as jaxpong_gym; gym.register_envs(jaxpong_gym)  # was: import ale_py; gym.register_envs(ale_py)
    env = gym.make("jaxpong/PongNoFrameskip-v4")                    # was: gym.make("PongNoFrameskip-v4")

Importing this module registers ``jaxpong/Pong-v5``, ``jaxpong/PongNoFrameskip-v4`` and
``jaxpong/PongDQN-v0`` (gymnasium 1.x loads no plugins, so the import is the registration, as with
ale-py). What such clients rely on, and how it is honoured:

- ``env.unwrapped.ale`` (``JaxPongALE``): the part of ``ale_py.ALEInterface`` those wrappers call:
  ``lives``, ``getEpisodeFrameNumber``, ``getFrameNumber``, ``getScreenRGB`` / ``getScreenGrayscale``
  (with ALE's optional out buffer), ``game_over``, ``game_truncated``, ``cloneState`` /
  ``restoreState`` (the state is a pytree, so a clone is exact), ``act`` (one emulated frame) and
  ``getScreenDims``. Anything else raises ``AttributeError`` naming it.
- Seeding as ale-py's ``AtariEnv.seed_game``: ``reset(seed=s)`` splits ``SeedSequence(s)`` into a
  seed for ``np_random`` and one for the game (here the JAX key behind sticky actions and
  ``PongDQN-v0``'s no-op starts), so a wrapper that draws from ``env.unwrapped.np_random``
  (``NoopResetEnv``, ``AtariPreprocessing``) draws what it draws on ale-py. ``reset()`` continues both.
- ALE's ``info``: ``lives``, ``episode_frame_number``, ``frame_number`` (frames emulated since the last
  seeded reset, as ALE counts them), ``seeds`` after a seeded reset, as Python ints; after them
  jaxpong's own step info (scores, ball, sticky decisions, ``raw_reward``, ...).
- ``JaxPongVectorEnv`` (``gymnasium.make_vec``): all copies advanced in one jitted ``vmap``; env
  ``i`` of ``reset(seed=s)`` plays what ``JaxPongEnv`` plays after ``reset(seed=s + i)``; the step and
  reset infos, masks, ``final_obs`` / ``final_info`` are exactly those of gymnasium's
  ``SyncVectorEnv`` over ``JaxPongEnv`` with ``autoreset_mode=SAME_STEP``; no ``episode`` key of its
  own, so gymnasium's ``RecordEpisodeStatistics`` wraps it with its defaults.

Host cost. A gymnasium step is a small XLA program whose every result the caller needs at once, so
the host side of the call weighs as much as the game. A step is one jitted call with a handful of
arrays in and out (plus one more that draws the screen, see ``_Compiled``): the ~30 scalars of the
state and its JAX key travel packed in one int32 vector (``_Layout``), the params likewise, the
actions are device constants made once, and the scalar results come back in one vector that one
``struct.unpack`` decodes (``_Results``). JAX's asynchronous CPU dispatch makes such programs several
times slower, so the first env built switches it off while that is still possible
(``_inline_cpu_dispatch``).

Compiled functions are cached per env id and static keywords (runtime ones such as
``repeat_action_probability`` are arguments), so the copies gymnasium makes of an env (``check_env``,
``make_vec``) and envs differing only in runtime parameters do not compile again.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math
import operator
import os
import struct

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

import jaxpong
from jaxpong import render as screen
from jaxpong.wrappers import AtariEnv

ENV_IDS = tuple(jaxpong.REGISTRY)  # "Pong-v5", "PongNoFrameskip-v4", "PongDQN-v0"
METADATA = {"render_modes": ["rgb_array"], "render_fps": 60}
FULL_ACTIONS = 18  # ALE's legal action set; ale.act takes these (ale_py.Action values)
_SMALL = 64  # leaves of up to this many elements travel packed (see _Layout)


def _inline_cpu_dispatch():
    """Run JAX's CPU computations inline instead of on a dispatch thread.

    Measured here (a jitted frame of game logic, 4 processes each way): 91-95 us a call with
    asynchronous dispatch, 26-31 us inline. Asynchronous dispatch lets the caller run ahead of the
    device; a gymnasium step needs its result before it can return, so it buys nothing. The flag is
    read when JAX starts its CPU backend, so it is set only if that has not happened yet and the user
    has not chosen (``JAX_CPU_ENABLE_ASYNC_DISPATCH``).
    """
    from jax._src import xla_bridge

    if "JAX_CPU_ENABLE_ASYNC_DISPATCH" not in os.environ and not xla_bridge.backends_are_initialized():
        jax.config.update("jax_cpu_enable_async_dispatch", False)


# --- packing: few arrays per jitted call ---------------------------------------------------------


def _bits(x):
    """A leaf as int32 values: bit-cast where 4 bytes wide (float32, uint32), converted (exactly)
    where narrower (bool, int8, uint16, ...)."""
    x = jnp.asarray(x)
    if x.dtype.itemsize == 4 and x.dtype != jnp.int32:
        return jax.lax.bitcast_convert_type(x, jnp.int32).reshape(-1)
    return x.astype(jnp.int32).reshape(-1)


def _unbits(v, shape, dtype):
    if dtype.itemsize == 4 and dtype != np.int32:
        return jax.lax.bitcast_convert_type(v, dtype).reshape(shape)
    return v.astype(dtype).reshape(shape)


class _Layout:
    """How a pytree of a fixed structure travels through a jitted call: every leaf of up to _SMALL
    elements (bool, int, uint, float32) as int32 in one vector, larger leaves (frame stacks, pooled
    frames) as they are. Dispatch costs per argument and result, and a game state has ~30 scalars."""

    def __init__(self, example):
        leaves, self.treedef = jax.tree.flatten(example)
        self.specs = [(tuple(x.shape), np.dtype(x.dtype)) for x in leaves]
        self.packed = [
            i for i, (shape, dtype) in enumerate(self.specs)
            if math.prod(shape) <= _SMALL and ((dtype.kind in "biu" and dtype.itemsize <= 4) or dtype == np.float32)
        ]
        self.big = [i for i in range(len(leaves)) if i not in self.packed]
        ends = np.cumsum([math.prod(self.specs[i][0]) for i in self.packed], dtype=int)
        self.spans = {i: (int(e - math.prod(self.specs[i][0])), int(e)) for i, e in zip(self.packed, ends)}

    def pack(self, tree):
        leaves = self.treedef.flatten_up_to(tree)
        vec = jnp.concatenate([_bits(leaves[i]) for i in self.packed]) if self.packed else jnp.zeros(0, jnp.int32)
        return vec, tuple(leaves[i] for i in self.big)

    def unpack(self, vec, big):
        leaves = [None] * len(self.specs)
        for i in self.packed:
            a, b = self.spans[i]
            leaves[i] = _unbits(vec[..., a:b], self.specs[i][0], self.specs[i][1])
        for j, i in enumerate(self.big):
            leaves[i] = big[j]
        return jax.tree.unflatten(self.treedef, leaves)


class _Results:
    """The scalar results of a step (reward, flags, episode frame, the env's info) in one int32
    vector, and their decoding on the host into what ale-py returns: Python scalars for 0-d values,
    numpy arrays otherwise; for a batch, the arrays ``SyncVectorEnv`` builds from those."""

    def __init__(self, info: dict):
        self.names = [k for k in info if k != "episode_frame"]  # that one is ALE's episode_frame_number
        head = [jax.ShapeDtypeStruct((), d) for d in (jnp.float32, jnp.bool_, jnp.bool_, jnp.int32)]
        self.specs = head + [info[k] for k in self.names]
        self.layout = _Layout(tuple(self.specs))
        if self.layout.big:
            raise ValueError(f"info values too large to pack: {[self.names[i - 4] for i in self.layout.big]}")
        self.fields = [(*self.layout.spans[i], *self.layout.specs[i]) for i in range(len(self.specs))]
        self._struct = struct.Struct("<" + "".join(_STRUCT_CODE.get(d, "i") * (b - a) for a, b, _, d in self.fields))
        self._getters = [_getter(*field) for field in self.fields]

    def pack(self, reward, terminated, truncated, episode_frame, info):
        values = (reward, terminated, truncated, episode_frame, *(info[k] for k in self.names))
        return self.layout.pack(tuple(jnp.asarray(v, s.dtype) for v, s in zip(values, self.specs)))[0]

    def decode(self, vec: np.ndarray):
        """One env: ``(reward, terminated, truncated, episode_frame, {name: value})``; one ``struct``
        unpack of the vector's bytes, then a precomputed getter per value."""
        words = self._struct.unpack(vec.tobytes())
        values = [get(words, vec) for get in self._getters]
        return values[0], values[1], values[2], values[3], dict(zip(self.names, values[4:]))

    def decode_batch(self, mat: np.ndarray):
        """N envs: the same, as the arrays SyncVectorEnv makes of N such values (int -> int64,
        float -> float64, bool -> bool, arrays stacked): each kind converted once for the whole
        matrix, then a column (copied) per value."""
        n = mat.shape[0]
        as_kind = {"i": mat.astype(np.int64), "b": mat != 0, "f": mat.view(np.float32).astype(np.float64),
                   "u": mat.view(np.uint32).astype(np.int64)}
        values = []
        for a, b, shape, dtype in self.fields:
            if shape == ():
                values.append(as_kind[dtype.kind if dtype.itemsize == 4 or dtype.kind == "b" else "i"][:, a].copy())
            else:
                values.append(_host_array(mat[:, a:b], (n,) + shape, dtype))
        return values[0], values[1], values[2], values[3], dict(zip(self.names, values[4:]))


_STRUCT_CODE = {np.dtype(np.float32): "f", np.dtype(np.uint32): "I"}  # the others are int32 words


def _getter(a, b, shape, dtype):
    """``get(words, vec)``: one value of an unpacked results vector, as ale-py would give it."""
    if len(shape) == 1:
        return lambda words, vec: np.array(words[a:b], dtype)
    if shape != ():
        return lambda words, vec: np.array(words[a:b], dtype).reshape(shape)
    if dtype.kind == "b":
        return lambda words, vec: words[a] != 0
    return lambda words, vec: words[a]  # a Python int, or a float for float32 words


def _host_array(bits: np.ndarray, shape, dtype):
    if dtype.itemsize == 4 and dtype != np.int32:
        return np.ascontiguousarray(bits).view(dtype).reshape(shape).copy()
    return (bits != 0 if dtype.kind == "b" else bits.astype(dtype)).reshape(shape)


# --- compiled functions, shared by every env of one id and static keywords ------------------------


class _Compiled:
    """One jaxpong env's jitted functions on packed carries ``(vec, big)`` of ``(key, state)``.

    ``reset(key, params) -> (obs, vec, big, episode_frame)`` and ``step(vec, big, action, params)
    -> (obs, vec, big, results)`` split the key they carry as the env needs it, so a state and its
    key are one value: stepping, cloning and restoring them needs nothing else.

    Where the observation is the screen (``AtariEnv``: Pong-v5, PongNoFrameskip-v4), the game is
    advanced by one compiled call and drawn by another (``rgb``, also ``getScreenRGB``'s). Compiled
    together, XLA fuses the scalar logic that makes the state into the per-pixel loop that draws
    it and so runs the logic once per pixel: one PongNoFrameskip-v4 step took 190 us fused against
    147 us as two calls (interleaved in one run, machine shared; optimization barriers do not
    survive XLA:CPU's fusion, and a ``lax.cond`` around the drawing cost more than the second call).
    """

    def __init__(self, env, params):
        self.env = env
        self.params_layout = _Layout(jax.eval_shape(lambda p: jax.tree.map(jnp.asarray, p), params))
        key = jax.eval_shape(lambda: jax.random.PRNGKey(0))
        _, state = jax.eval_shape(env.initial, key, params)
        self.carry = _Layout((key, state))
        self.key_end = self.carry.spans[0][1]  # the key is the carry's first leaf
        self.results = _Results(jax.eval_shape(env.transition, key, state, jnp.int32(0), params)[5])
        self.frame_results = _Results({})
        self.draws_screen = isinstance(env, AtariEnv)
        unpack_params = self.params_layout.unpack

        def reset_body(key, pvec, pbig):
            key, sub = jax.random.split(key)
            obs, state = env.initial(sub, unpack_params(pvec, pbig))
            obs = None if self.draws_screen else obs
            return obs, *self.carry.pack((key, state)), env.game_state(state).episode_frame

        def step_body(vec, big, action, pvec, pbig, env=env, results=self.results):
            key, state = self.carry.unpack(vec, big)
            key, sub = jax.random.split(key)
            if self.draws_screen:
                obs, (state, reward, terminated, truncated, info) = None, env.step_state(
                    sub, state, action, unpack_params(pvec, pbig))
            else:
                obs, state, reward, terminated, truncated, info = env.transition(
                    sub, state, action, unpack_params(pvec, pbig))
            packed = results.pack(reward, terminated, truncated, env.game_state(state).episode_frame, info)
            return (obs, *self.carry.pack((key, state)), packed)

        def key_of(vec, big):
            return self.carry.unpack(vec, big)[0]

        def game(vec, big):
            return env.game_state(self.carry.unpack(vec, big)[1])

        self._reset_body, self._step_body, self._key_of, self._game = reset_body, step_body, key_of, game
        self._reset, self._step = jax.jit(reset_body), jax.jit(step_body)
        self.key_of = jax.jit(key_of)
        self.rgb = jax.jit(lambda vec, big: screen.render(game(vec, big)))
        self.gray = jax.jit(lambda vec, big: screen.render_grayscale(game(vec, big)))
        # ALE's act() emulates one frame of ALE's full action set. For envs whose state is the
        # emulator's (AtariEnv, any frameskip), a frameskip-1 full-action AtariEnv on that state does.
        self.act = None
        if self.draws_screen:
            frame = functools.partial(step_body, env=AtariEnv(frameskip=1, full_action_space=True),
                                      results=self.frame_results)
            self.act = jax.jit(lambda *args: frame(*args)[1:])
        self._vector = {}

    def reset(self, key, params):
        obs, vec, big, episode_frame = self._reset(key, *params)
        return (self.rgb(vec, big) if obs is None else obs), vec, big, episode_frame

    def step(self, vec, big, action, params):
        obs, vec, big, results = self._step(vec, big, action, *params)
        return (self.rgb(vec, big) if obs is None else obs), vec, big, results

    def params(self, params) -> tuple:
        """``params`` packed once per env, as device arrays ``(vec, big)``."""
        return jax.device_put(jax.jit(self.params_layout.pack)(params))

    def vector(self, num_envs: int) -> _Vector:
        if num_envs not in self._vector:
            self._vector[num_envs] = _Vector(self)
        return self._vector[num_envs]


class _Vector:
    """The functions of ``_Compiled`` under ``vmap``, for any number of copies.

    ``reset(keys, mask, old, params)`` resets the copies in ``mask`` (the others keep ``old``);
    ``step`` auto-resets the copies that ended, on the same step, under ``lax.cond`` so that steps
    on which no episode ends pay no reset. Both give ``(obs, vec, big, episode_frame)``; ``step``
    also the final observations (a function: drawn only when asked for) and the packed results.
    """

    def __init__(self, fns: _Compiled):
        self.draws_screen = fns.draws_screen
        reset = jax.vmap(fns._reset_body, in_axes=(0, None, None))
        step = jax.vmap(fns._step_body, in_axes=(0, 0, 0, None, None))
        keys_of = jax.vmap(fns._key_of)

        def reset_some(keys, mask, old, pvec, pbig):
            return _select(mask, reset(keys, pvec, pbig), old)

        def step_all(vec, big, actions, pvec, pbig):
            obs, vec, big, results = step(vec, big, actions, pvec, pbig)
            done = (results[:, 1] != 0) | (results[:, 2] != 0)  # terminated | truncated
            stepped = (obs, vec, big, results[:, 3])  # results[:, 3]: the episode frame

            def reset_done(_):
                return _select(done, reset(keys_of(vec, big), pvec, pbig), stepped)

            return jax.lax.cond(done.any(), reset_done, lambda _: stepped, None), (obs, vec, big), results

        self._reset, self._step = jax.jit(reset_some), jax.jit(step_all)
        self.keys_of = jax.jit(keys_of)
        # render.render decides how a batch is drawn (frame by frame, with sprite stamps).
        self.rgb = jax.jit(jax.vmap(lambda vec, big: screen.render(fns._game(vec, big))))
        self._shapes = lambda keys, params: jax.eval_shape(reset, keys, *params)

    def reset(self, keys, mask, old, params):
        if old is None:  # the first reset: every copy is reset, nothing of ``old`` is kept
            old = jax.tree.map(lambda x: np.zeros(x.shape, x.dtype), self._shapes(keys, params))
        elif self.draws_screen:  # screens are drawn from the state, not kept
            old = (None, *old[1:])
        obs, vec, big, episode_frame = self._reset(keys, mask, old, *params)
        return (self.rgb(vec, big) if obs is None else obs), vec, big, episode_frame

    def step(self, vec, big, actions, params):
        (obs, vec, big, episode_frame), (final, fvec, fbig), results = self._step(vec, big, actions, *params)
        obs = self.rgb(vec, big) if obs is None else obs
        final_obs = (lambda: self.rgb(fvec, fbig)) if final is None else (lambda: final)
        return (obs, vec, big, episode_frame), final_obs, results


def _select(mask, new, old):
    """Per env: ``new`` where ``mask``, else ``old`` (pytrees with a leading env axis)."""
    return jax.tree.map(lambda a, b: jnp.where(mask.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), new, old)


_COMPILED: dict = {}


def _compiled(env_id, kwargs) -> tuple[_Compiled, object]:
    """``(compiled functions, params)``. Keywords that are fields of the params pytree (e.g.
    ``repeat_action_probability``) are runtime arguments, so they do not split the cache."""
    _inline_cpu_dispatch()
    env, params = jaxpong.make(env_id, **kwargs)  # raises ValueError on a bad id / keyword / value
    runtime = {f.name for f in dataclasses.fields(params)} if dataclasses.is_dataclass(params) else set()
    cache_key = (env_id, repr(sorted((k, v) for k, v in kwargs.items() if k not in runtime)))
    if cache_key not in _COMPILED:
        _COMPILED[cache_key] = _Compiled(env, params)
    return _COMPILED[cache_key], params


def _observation_space(env):
    shape, dtype = tuple(env.observation_shape), np.dtype(env.observation_dtype)
    if dtype == np.float32:
        return spaces.Box(0.0, 1.0, shape, np.float32)
    return spaces.Box(0, 255, shape, np.uint8)


def _seed_words(seed):
    """ale-py's ``seed_game``: ``(np_seed, game_seed)`` from ``SeedSequence(seed)``."""
    np_seed, game_seed = np.random.SeedSequence(seed).generate_state(n_words=2)
    return np_seed, game_seed


def _game_key(game_seed):
    """The JAX key a game seed stands for (ALE seeds its own generator with it)."""
    return np.asarray(jax.random.PRNGKey(int(game_seed)))


def _check_render_mode(render_mode):
    if render_mode is not None and render_mode not in METADATA["render_modes"]:
        raise ValueError(f"invalid render_mode {render_mode!r}: supported are None, 'rgb_array'")
    return render_mode


def _action_error(action, n, names):
    allowed = ", ".join(f"{i} {name}" for i, name in enumerate(names))
    if np.ndim(action) != 0:
        return ValueError(f"invalid action {action!r}: expected a single integer action ({allowed})")
    return ValueError(f"invalid action {action!r}: allowed actions are 0..{n - 1} ({allowed})")


# --- the single env --------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class JaxPongALEState:
    """``cloneState()``'s result, as ``ale_py.ALEState``: the whole game (a pytree, so exact), its
    frame counters and, with ``include_rng``, the random key (sticky actions) to restore too."""

    owner: object = dataclasses.field(repr=False)  # the _Compiled whose layout the carry has
    vec: jax.Array = dataclasses.field(repr=False)
    big: tuple = dataclasses.field(repr=False)
    frame_number: int
    episode_frame: int
    terminated: bool
    truncated: bool
    include_rng: bool

    def getFrameNumber(self) -> int:  # noqa: N802 (ALE's names)
        return self.frame_number

    def getEpisodeFrameNumber(self) -> int:  # noqa: N802
        return self.episode_frame


class JaxPongALE:
    """The ``ale_py.ALEInterface`` calls that gymnasium, SB3 and CleanRL wrappers make, on jaxpong.

    Screens are drawn on demand from the state of the last emulated frame, once per frame; like
    ALE's, they stay that frame's through ``restoreState`` until the next frame is emulated.
    """

    _IMPLEMENTED = (
        "act", "cloneState", "game_over", "game_truncated", "getEpisodeFrameNumber", "getFrameNumber",
        "getScreenDims", "getScreenGrayscale", "getScreenRGB", "lives", "restoreState",
    )  # fmt: skip

    def __init__(self, env: JaxPongEnv):
        self._env = env

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        raise AttributeError(
            f"ALEInterface.{name} is not available on jaxpong: its ale implements only "
            f"{', '.join(self._IMPLEMENTED)}"
        )

    def lives(self) -> int:
        return 0  # Pong has no lives; ALE reports 0

    def getEpisodeFrameNumber(self) -> int:  # noqa: N802
        return self._env._episode_frame

    def getFrameNumber(self) -> int:  # noqa: N802
        return self._env._frame_number

    def getScreenDims(self) -> tuple[int, int]:  # noqa: N802
        return (screen.HEIGHT, screen.WIDTH)

    def getScreenRGB(self, buffer: np.ndarray | None = None):  # noqa: N802
        """uint8[210, 160, 3]; with ``buffer``, written into it and ``None`` returned, as ALE."""
        return self._screen("rgb", buffer, (screen.HEIGHT, screen.WIDTH, 3))

    def getScreenGrayscale(self, buffer: np.ndarray | None = None):  # noqa: N802
        """uint8[210, 160]; with ``buffer``, written into it and ``None`` returned, as ALE."""
        return self._screen("gray", buffer, (screen.HEIGHT, screen.WIDTH))

    def _screen(self, kind, buffer, shape):
        frame = self._env._drawn(kind)
        if buffer is None:
            return frame.copy()
        if not isinstance(buffer, np.ndarray) or buffer.shape != shape or buffer.dtype != np.uint8 \
                or not buffer.flags.c_contiguous or not buffer.flags.writeable:
            got = f"{buffer.dtype}{list(buffer.shape)}" if isinstance(buffer, np.ndarray) else type(buffer).__name__
            raise ValueError(f"invalid screen buffer {got}: expected a writeable C-contiguous uint8{list(shape)}")
        np.copyto(buffer, frame)
        return None

    def game_over(self, with_truncation: bool = True) -> bool:
        env = self._env
        return env._terminated or (bool(with_truncation) and env._truncated)

    def game_truncated(self) -> bool:
        return self._env._truncated

    def act(self, action, paddle_strength: float = 1.0) -> int:
        """One emulated frame of ALE action ``action`` (an ``ale_py.Action`` or 0..17), sticky actions
        included; returns the frame's reward. Only for the emulator-level ids (Pong-v5,
        PongNoFrameskip-v4): PongDQN-v0's state is its preprocessing's, not the emulator's."""
        env = self._env
        if env._fns.act is None:
            raise AttributeError(f"ALEInterface.act is not available on jaxpong/{env.env_id}: its state "
                                 f"is a preprocessed env's; use Pong-v5 or PongNoFrameskip-v4")
        if paddle_strength != 1.0:
            raise ValueError(f"invalid paddle_strength {paddle_strength!r}: jaxpong's paddle moves at 1.0 only")
        a = _index(action.value if isinstance(action, enum.Enum) else action)  # ale_py.Action is an Enum
        if a is None or not 0 <= a < FULL_ACTIONS:
            raise ValueError(f"invalid ALE action {action!r}: allowed are ale_py.Action values 0..{FULL_ACTIONS - 1}")
        env._require_reset()
        env._vec, env._big, results = env._fns.act(env._vec, env._big, env._full_actions[a], *env._params)
        reward = env._finish_frame(results, env._fns.frame_results)[0]
        env._emulated()
        return int(reward)

    def cloneState(self, include_rng: bool = False) -> JaxPongALEState:  # noqa: N802
        env = self._env
        env._require_reset()
        return JaxPongALEState(env._fns, env._vec, env._big, env._frame_number, env._episode_frame,
                               env._terminated, env._truncated, bool(include_rng))

    def restoreState(self, state: JaxPongALEState) -> None:  # noqa: N802
        env = self._env
        if not isinstance(state, JaxPongALEState) or state.owner is not env._fns:
            raise ValueError(f"invalid state {type(state).__name__}: expected a cloneState() of a "
                             f"jaxpong/{env.env_id} env")
        vec = state.vec
        if not state.include_rng and env._vec is not None:  # keep the current random stream, as ALE
            k = env._fns.key_end
            vec = jnp.concatenate([env._vec[:k], state.vec[k:]])
        env._vec, env._big = vec, state.big
        env._frame_base = state.frame_number - state.episode_frame
        env._episode_frame, env._terminated, env._truncated = state.episode_frame, state.terminated, state.truncated


def _index(action):
    """``action`` as a Python int if it is an integer scalar (int, numpy integer, 0-d integer
    array), else None. ``operator.index`` is the cheap exact test for that."""
    try:
        return operator.index(action)
    except TypeError:
        return None


class JaxPongEnv(gymnasium.Env, gymnasium.utils.EzPickle):
    """``gymnasium.Env`` over ``jaxpong.make(env_id, **kwargs)``, interchangeable with ale-py's
    ``AtariEnv`` for clients (see the module docstring). Pickles as ale-py's does (``EzPickle``:
    the constructor's arguments, not the game in progress)."""

    metadata = METADATA

    def __init__(self, env_id: str = "Pong-v5", render_mode: str | None = None, **kwargs):
        gymnasium.utils.EzPickle.__init__(self, env_id, render_mode, **kwargs)
        self.render_mode = _check_render_mode(render_mode)
        self.env_id = env_id
        self._fns, params = _compiled(env_id, kwargs)
        self.params = params
        self.jax_env = self._fns.env
        self._params = self._fns.params(params)
        self.observation_space = _observation_space(self.jax_env)
        self.action_space = spaces.Discrete(self.jax_env.num_actions)
        self._frameskip = getattr(self.jax_env, "frameskip", None)  # gymnasium's AtariPreprocessing reads it
        # Each action as a device constant: a step transfers no action.
        self._actions = tuple(jax.device_put(np.int32(a)) for a in range(self.jax_env.num_actions))
        self._full_actions = tuple(jax.device_put(np.int32(a)) for a in range(FULL_ACTIONS)) if self._fns.act else ()
        self.ale = JaxPongALE(self)
        self._vec = self._big = self._screen_carry = None
        self._frame_base = self._episode_frame = 0
        self._terminated = self._truncated = False
        self._screens = {}
        self._seed_game()  # as ale-py's constructor: unseeded until reset(seed=...)

    @property
    def _frame_number(self) -> int:
        return self._frame_base + self._episode_frame

    def _seed_game(self, seed=None):
        """ale-py's ``seed_game``: ``np_random`` from the first word of ``SeedSequence(seed)``, the
        game (JAX key) from the second."""
        np_seed, game_seed = _seed_words(seed)
        self._np_random, _ = seeding.np_random(int(np_seed))
        self._next_key = _game_key(game_seed)
        return np_seed, game_seed

    def get_action_meanings(self) -> list[str]:
        """ALE's action names, as ``AtariEnv.get_action_meanings`` (FireReset and no-op wrappers read it)."""
        return list(self.jax_env.action_names)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed, options=options)
        if seed is not None:
            seeds = self._seed_game(seed)
            self._frame_base = 0
        else:
            self._frame_base = self._frame_number  # ALE counts frames across unseeded resets
        if self._next_key is None:
            self._next_key = self._fns.key_of(self._vec, self._big)
        obs, self._vec, self._big, episode_frame = self._fns.reset(self._next_key, self._params)
        self._next_key = None
        self._episode_frame = int(episode_frame)
        self._terminated = self._truncated = False
        obs = self._emulated(obs)
        info = {"lives": 0, "episode_frame_number": self._episode_frame, "frame_number": self._frame_number}
        if seed is not None:
            info["seeds"] = seeds
        return obs, info

    def step(self, action):
        a = _index(action)
        if a is None or not 0 <= a < len(self._actions):
            raise _action_error(action, len(self._actions), self.jax_env.action_names)
        if self._vec is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        obs, self._vec, self._big, results = self._fns.step(self._vec, self._big, self._actions[a], self._params)
        reward, terminated, truncated, info = self._finish_frame(results)
        return self._emulated(obs), reward, terminated, truncated, info

    def _emulated(self, obs=None):
        """After emulated frames: the screen is the new state's (ALE keeps it until the next frame,
        through restoreState). Returns ``obs`` as a numpy array of the caller's own; where ``obs`` is
        the screen, the device array is kept for ``getScreenRGB``."""
        self._screen_carry = (self._vec, self._big)
        self._screens = {"rgb": obs} if self._fns.draws_screen and obs is not None else {}
        return None if obs is None else np.array(obs)

    def _finish_frame(self, results, layout=None):
        """Host bookkeeping after emulated frames: counters, flags, the info dict."""
        layout = self._fns.results if layout is None else layout
        reward, terminated, truncated, episode_frame, extra = layout.decode(np.asarray(results))
        self._episode_frame, self._terminated, self._truncated = episode_frame, terminated, truncated
        info = {"lives": 0, "episode_frame_number": episode_frame, "frame_number": self._frame_base + episode_frame}
        info.update(extra)
        return reward, terminated, truncated, info

    def _require_reset(self):
        if self._vec is None:
            raise gymnasium.error.ResetNeeded("call reset() before using the env")

    def _drawn(self, kind) -> np.ndarray:
        """The current screen (``"rgb"`` or ``"gray"``), drawn once per emulated frame."""
        self._require_reset()
        if kind not in self._screens:
            draw = self._fns.rgb if kind == "rgb" else self._fns.gray
            self._screens[kind] = draw(*self._screen_carry)
        return np.asarray(self._screens[kind])

    def clone_state(self, include_rng: bool = False) -> JaxPongALEState:
        """As ale-py's ``AtariEnv.clone_state``."""
        return self.ale.cloneState(include_rng=include_rng)

    def restore_state(self, state: JaxPongALEState) -> None:
        """As ale-py's ``AtariEnv.restore_state``."""
        self.ale.restoreState(state)

    def render(self):
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; use render_mode='rgb_array'")
            return None
        return self.ale.getScreenRGB()


# --- the vector env --------------------------------------------------------------------------------


class JaxPongVectorEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` copies of ``jaxpong.make(env_id, **kwargs)`` stepped together under ``vmap``,
    interchangeable with ``SyncVectorEnv([JaxPongEnv] * num_envs, autoreset_mode=SAME_STEP)``.

    On the step where env i's episode ends, ``obs[i]`` is its next episode's first observation; the
    last one is in ``info["final_obs"][i]`` and that step's info in ``info["final_info"]`` (masks
    ``_final_obs``, ``_final_info``); the top-level info of env i is its reset's: ALE's three keys,
    with jaxpong's per-step keys masked off (``_key[i]`` False), as ``SyncVectorEnv`` leaves them.
    """

    def __init__(self, env_id: str = "Pong-v5", num_envs: int = 1, *, render_mode: str | None = None,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.SAME_STEP, **kwargs):
        if not isinstance(num_envs, (int, np.integer)) or isinstance(num_envs, bool) or num_envs < 1:
            raise ValueError(f"invalid num_envs {num_envs!r}: must be an integer >= 1")
        if AutoresetMode(autoreset_mode) is not AutoresetMode.SAME_STEP:
            raise ValueError(f"invalid autoreset_mode {autoreset_mode!r}: JaxPongVectorEnv resets on the same "
                             f"step only (AutoresetMode.SAME_STEP)")
        self.metadata = dict(METADATA, autoreset_mode=AutoresetMode.SAME_STEP)
        self.render_mode = _check_render_mode(render_mode)
        self.env_id = env_id
        self.num_envs = n = int(num_envs)
        self._fns, self.params = _compiled(env_id, kwargs)
        self.jax_env = self._fns.env
        self._params = self._fns.params(self.params)
        self._vector = self._fns.vector(n)
        self.single_observation_space = _observation_space(self.jax_env)
        self.single_action_space = spaces.Discrete(self.jax_env.num_actions)
        self.observation_space = batch_space(self.single_observation_space, n)
        self.action_space = batch_space(self.single_action_space, n)
        # As n ale-py envs, each seeded from fresh entropy until reset(seed=...).
        self._keys = np.stack([_game_key(_seed_words(None)[1]) for _ in range(n)])
        self._vec = self._big = self._obs = None
        self._frame_base = np.zeros(n, np.int64)
        self._episode_frame = np.zeros(n, np.int64)

    def reset(self, *, seed: int | list | None = None, options: dict | None = None):
        """As ``SyncVectorEnv.reset``: ``seed`` None, an int (env i gets ``seed + i``) or one seed (or
        None) per env; ``options["reset_mask"]`` resets only the envs it marks."""
        n = self.num_envs
        if seed is None:
            seeds = [None] * n
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(n)]
        elif isinstance(seed, (list, tuple)) and len(seed) == n:
            seeds = list(seed)
        else:
            raise ValueError(f"invalid seed {seed!r}: expected None, an int or a list of {n} ints or Nones")
        mask = self._reset_mask(options)
        if self._vec is None and not mask.all():
            raise ValueError("reset_mask needs a previous reset(): the first reset resets every env")
        if self._vec is not None:  # envs not reseeded continue their keys, as ale-py's reset()
            self._keys = np.asarray(self._vector.keys_of(self._vec, self._big))
        keys, info_seeds = self._keys.copy(), []
        for i, s in enumerate(seeds):
            if s is not None and mask[i]:
                words = _seed_words(s)
                keys[i] = _game_key(words[1])
                info_seeds.append((i, words))
        old = (self._obs, self._vec, self._big, self._episode_frame.astype(np.int32)) if self._vec is not None else None
        obs, self._vec, self._big, episode_frame = self._vector.reset(keys, mask, old, self._params)
        frame = self._frame_base + self._episode_frame
        self._frame_base = np.where(mask, frame, self._frame_base)
        for i, _ in info_seeds:
            self._frame_base[i] = 0
        self._episode_frame = np.asarray(episode_frame).astype(np.int64)
        self._obs = obs
        infos = self._ale_info(mask)
        if info_seeds:
            infos["seeds"] = np.full(n, None, dtype=object)
            infos["_seeds"] = np.zeros(n, np.bool_)
            for i, words in info_seeds:
                infos["seeds"][i], infos["_seeds"][i] = words, True
        return np.array(obs), infos

    def _reset_mask(self, options):
        n = self.num_envs
        if not options or "reset_mask" not in options:
            return np.ones(n, np.bool_)
        mask = options["reset_mask"]
        if not isinstance(mask, np.ndarray) or mask.shape != (n,) or mask.dtype != np.bool_ or not mask.any():
            raise ValueError(f"invalid reset_mask {mask!r}: expected a bool array of shape ({n},) with a True")
        return mask

    def _ale_info(self, mask):
        """ALE's reset info for the envs in ``mask``, as SyncVectorEnv batches it."""
        values = {"lives": np.zeros(self.num_envs, np.int64), "episode_frame_number": self._episode_frame.copy(),
                  "frame_number": self._frame_base + self._episode_frame}
        infos = {}
        for k, v in values.items():
            infos[k] = np.where(mask, v, 0)
            infos[f"_{k}"] = mask.copy()
        return infos

    def step(self, actions):
        a = np.asarray(actions)
        n, m = self.num_envs, self.single_action_space.n
        if a.shape != (n,) or a.dtype.kind not in "iu" or a.min() < 0 or a.max() >= m:
            bad = a[(a < 0) | (a >= m)][:1].tolist() if a.shape == (n,) and a.dtype.kind in "iu" else None
            raise ValueError(f"invalid actions {a.tolist()!r}: expected shape ({n},) of integers in 0..{m - 1}"
                             + (f" (bad: {bad[0]})" if bad else ""))
        if self._vec is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        (obs, self._vec, self._big, next_frame), final_obs, results = self._vector.step(
            self._vec, self._big, a.astype(np.int32), self._params
        )
        reward, terminated, truncated, episode_frame, extra = self._fns.results.decode_batch(np.asarray(results))
        done = terminated | truncated
        step_info = {"lives": np.zeros(n, np.int64), "episode_frame_number": episode_frame,
                     "frame_number": self._frame_base + episode_frame, **extra}
        self._obs = obs
        if not done.any():
            self._episode_frame = episode_frame
            infos = {}
            for k, v in step_info.items():
                infos[k], infos[f"_{k}"] = v, np.ones(n, np.bool_)
            return np.array(obs), reward, terminated, truncated, infos
        # SyncVectorEnv, SAME_STEP: final_obs / final_info for the envs that ended; their top-level
        # info is their reset's (ALE's keys only), the others' their step's.
        self._frame_base = np.where(done, step_info["frame_number"], self._frame_base)
        self._episode_frame = np.asarray(next_frame).astype(np.int64)
        final = np.asarray(final_obs())
        infos = {"final_obs": np.full(n, None, dtype=object)}
        for i in np.flatnonzero(done):
            infos["final_obs"][i] = final[i].copy()
        infos["_final_obs"] = done.copy()
        infos["final_info"] = {}
        for k, v in step_info.items():
            infos["final_info"][k], infos["final_info"][f"_{k}"] = _where(done, v), done.copy()
        infos["_final_info"] = done.copy()
        reset_info = self._ale_info(done)
        for k, v in step_info.items():
            if k in reset_info:
                infos[k], infos[f"_{k}"] = _where(done, reset_info[k], v), np.ones(n, np.bool_)
            elif not done.all():
                infos[k], infos[f"_{k}"] = _where(~done, v), ~done
        return np.array(obs), reward, terminated, truncated, infos

    def render(self):
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; use render_mode='rgb_array'")
            return None
        if self._vec is None:
            raise gymnasium.error.ResetNeeded("call reset() before render()")
        return tuple(np.array(self._vector.rgb(self._vec, self._big)))


def _where(mask, a, b=None):
    """Per env: ``a`` where ``mask``, else ``b`` (zeros of ``a``'s dtype, as SyncVectorEnv leaves them)."""
    b = np.zeros_like(a) if b is None else b
    return np.where(mask.reshape((-1,) + (1,) * (a.ndim - 1)), a, b)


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
