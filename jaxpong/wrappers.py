"""ALE's conventions and the DQN observation pipeline as pure, jittable wrappers.

Each wrapper mirrors the gymnasium / ALE object of the same name and parameters, so results compare
with the literature and a policy moves between jaxpong and ALE unchanged:

- ``AtariEnv``: ALE's own frame skip (rewards summed, last frame returned), sticky actions drawn
  per emulated frame exactly as ALE does (with probability p the previously *executed* action is
  kept), the 18-action full action space mapped as ALE maps it for a paddle game, and the frame cap.
- ``AtariPreprocessing``: gymnasium's wrapper: no-op starts, frame skip with a max over the last two
  frames' grayscale values, INTER_AREA resize reproduced bit for bit, and its stale observation when
  the game ends inside a skip. Optionally the paper's crop of the playfield before the resize.
- ``FrameStackObservation``: gymnasium's stack (oldest first, padded with the reset frame).
- ``ActionSubset``: e.g. the paper's 3 actions (no-op, up, down).

Frames that nobody observes are never drawn: wrappers advance the raw game with ``step_state``.
``AtariPreprocessing`` draws no frame at all: it keeps the game states of the frames it pools and
computes the 84x84 observation from them, recomputing only the outputs a sprite touches
(``jaxpong.pooled``), bit for bit what ``cv2.resize`` makes of gymnasium's pooled frame.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxpong import env as raw
from jaxpong import render
from jaxpong import pooled as pooled_lib
from jaxpong.core import Environment, RawPong, Wrapper, deterministic_reset_table, frame_cap_steps, select_tree
from jaxpong.resize import AreaResize, area_resize_table, opaque_inf  # noqa: F401  (re-exported)
from jaxpong.state import ALE_MAX_FRAMES_PER_EPISODE, EnvParams, EnvState, initial_state

# ALE's 18 actions and, for Pong (a paddle game), the minimal action each one behaves as:
# the RIGHT family moves the paddle up, the LEFT family down, UP/DOWN do nothing, *FIRE presses FIRE.
FULL_ACTION_NAMES = (
    "NOOP", "FIRE", "UP", "RIGHT", "LEFT", "DOWN", "UPRIGHT", "UPLEFT", "DOWNRIGHT", "DOWNLEFT",
    "UPFIRE", "RIGHTFIRE", "LEFTFIRE", "DOWNFIRE", "UPRIGHTFIRE", "UPLEFTFIRE", "DOWNRIGHTFIRE",
    "DOWNLEFTFIRE",
)  # fmt: skip
FULL_TO_MINIMAL = np.array([0, 1, 0, 2, 3, 0, 2, 3, 2, 3, 1, 4, 5, 1, 4, 5, 4, 5], dtype=np.int32)


@struct.dataclass
class AtariParams:
    """Runtime parameters of ``AtariEnv`` (gymnasium's names)."""

    max_num_frames_per_episode: int = ALE_MAX_FRAMES_PER_EPISODE
    repeat_action_probability: float = 0.25


@struct.dataclass
class AtariState:
    game: EnvState
    last_action: jax.Array  # the minimal action ALE executed last frame (what a sticky frame repeats)


def _frame_info_zero():
    return {"player_hits": jnp.int32(0), "frames": jnp.int32(0)}


class AtariEnv(Environment):
    """ALE's Pong: ``gym.make('ALE/Pong-v5', frameskip, repeat_action_probability,
    full_action_space, max_num_frames_per_episode)``. Observations are the RGB frame after the last
    emulated frame (no max-pool, as ALE)."""

    observation_shape = (render.HEIGHT, render.WIDTH, 3)

    def __init__(self, frameskip: int = 4, full_action_space: bool = False):
        if not isinstance(frameskip, (int, np.integer)) or isinstance(frameskip, bool) or frameskip < 1:
            raise ValueError(f"invalid frameskip {frameskip!r}: must be an integer >= 1")
        self.frameskip = int(frameskip)
        self.full_action_space = bool(full_action_space)
        self.action_names = FULL_ACTION_NAMES if full_action_space else raw.ACTION_NAMES
        self.num_actions = len(self.action_names)
        self._raw = RawPong()

    def _describe(self):
        return f"frameskip={self.frameskip}, full_action_space={self.full_action_space}"

    def default_params(self) -> AtariParams:
        return AtariParams()

    def check_params(self, params: AtariParams):
        p = params.repeat_action_probability
        if not isinstance(p, jax.core.Tracer) and not 0.0 <= float(p) <= 1.0:
            raise ValueError(f"invalid repeat_action_probability {p!r}: must be in [0, 1]")
        cap = params.max_num_frames_per_episode
        if not isinstance(cap, jax.core.Tracer) and int(cap) < 0:
            raise ValueError(f"invalid max_num_frames_per_episode {cap!r}: must be >= 0 (0 = no cap)")

    def game_state(self, state: AtariState) -> EnvState:
        return state.game

    def _game_params(self, params: AtariParams) -> EnvParams:
        return EnvParams(max_num_frames_per_episode=params.max_num_frames_per_episode)

    def initial(self, key, params):
        """ALE's reset: deterministic; the previous action becomes NOOP."""
        state = self.initial_state(key, params)
        return self.observe(state), state

    def initial_state(self, key, params):
        return AtariState(game=initial_state(), last_action=jnp.int32(0))

    def reset_table(self, params):
        return deterministic_reset_table(self, params)

    def reset_row(self, key):
        return jnp.int32(0)

    def episode_step_limit(self, params) -> int | None:
        return frame_cap_steps(params.max_num_frames_per_episode, self.frameskip)

    def observe(self, state: AtariState):
        return render.render(state.game)

    def observe_grayscale(self, state: AtariState):
        return render.render_grayscale(state.game)

    def sticky_decisions(self, key, params: AtariParams):
        """bool[frameskip]: which emulated frames repeat the previous action (u < p, as ALE)."""
        u = jax.random.uniform(key, (self.frameskip,))
        return u < params.repeat_action_probability

    def transition(self, key, state, action, params):
        state, reward, terminated, truncated, info = self.step_state(key, state, action, params)
        return self.observe(state), state, reward, terminated, truncated, info

    def step_state(self, key, state, action, params):
        """A step without drawing its frame (for wrappers that observe only some frames)."""
        return self.step_with_decisions(state, action, self.sticky_decisions(key, params), params)

    def step_with_decisions(self, state: AtariState, action, sticky, params: AtariParams):
        """One agent step given the per-frame sticky decisions (exposed so they can be replayed)."""
        action = jnp.asarray(action, jnp.int32)
        if self.full_action_space:  # a traced action outside 0..17 acts as NOOP
            valid = (action >= 0) & (action < len(FULL_TO_MINIMAL))
            action = jnp.where(valid, jnp.asarray(FULL_TO_MINIMAL)[jnp.clip(action, 0, 17)], 0)
        game_params = self._game_params(params)

        def frame(carry, repeat):
            game, last, reward, agg = carry
            executed = jnp.where(repeat, last, action)
            game, r, _, _, info = raw.step_state(game, executed, game_params)
            agg = {
                "player_hits": agg["player_hits"] + info["player_hit"].astype(jnp.int32),
                "frames": agg["frames"] + (game.episode_frame != carry[0].episode_frame),
            }
            return (game, executed, reward + r, agg), None

        init = (state.game, state.last_action, jnp.float32(0), _frame_info_zero())
        (game, last, reward, agg), _ = jax.lax.scan(frame, init, sticky)
        new_state = AtariState(game=game, last_action=last)
        terminated = game.game_over
        truncated = raw.is_truncated(game, game_params)
        info = game_info(game) | agg | {"sticky": sticky, "raw_reward": reward}
        return new_state, reward, terminated, truncated, info


def game_info(game: EnvState) -> dict:
    """What every step reports about the game underneath: raw score and positions."""
    return {
        "score_player": game.score_player,
        "score_enemy": game.score_enemy,
        "episode_frame": game.episode_frame,
        "ball_in_play": game.game_on & (game.serve_timer == 0) & (game.ball_y != 0),
    }


# --- AtariPreprocessing ---------------------------------------------------------------------------


@struct.dataclass
class PreprocessingState:
    inner: object
    pooled: pooled_lib.PooledFrames  # gymnasium's obs_buffer[0], as the frames max-pooled into it
    previous: EnvState  # gymnasium's obs_buffer[1]: the frame grabbed second-to-last
    previous_valid: jax.Array  # False while obs_buffer[1] is still the zeros of a reset


class AtariPreprocessing(Environment):
    """gymnasium.wrappers.AtariPreprocessing over a frameskip-1 Atari env.

    ``crop = (top, bottom, left, right)`` (rows top..bottom-1, cols left..right-1) is the paper's
    addition, applied to the pooled frame before the resize; ``None`` reproduces gymnasium.
    ``terminal_on_life_loss`` is accepted for gymnasium compatibility; Pong has no lives
    (ALE reports 0), so it never triggers.
    """

    def __init__(
        self,
        env: Environment,
        noop_max: int = 30,
        frame_skip: int = 4,
        screen_size: int | tuple[int, int] = 84,
        terminal_on_life_loss: bool = False,
        grayscale_obs: bool = True,
        scale_obs: bool = False,
        crop: tuple[int, int, int, int] | None = None,
    ):
        if frame_skip < 1:
            raise ValueError(f"invalid frame_skip {frame_skip!r}: must be >= 1")
        if noop_max < 0:
            raise ValueError(f"invalid noop_max {noop_max!r}: must be >= 0")
        if frame_skip > 1 and getattr(env, "frameskip", 1) > 1:
            raise ValueError(
                f"AtariPreprocessing does frame skipping itself: the wrapped env must have "
                f"frameskip=1, got frameskip={env.frameskip}"
            )
        self.env = env
        self.noop_max = int(noop_max)
        self.frame_skip = int(frame_skip)
        self.screen_size = (screen_size, screen_size) if isinstance(screen_size, int) else tuple(screen_size)
        if min(self.screen_size) < 1:
            raise ValueError(f"invalid screen_size {screen_size!r}: must be positive")
        self.terminal_on_life_loss = bool(terminal_on_life_loss)
        self.grayscale_obs = bool(grayscale_obs)
        self.scale_obs = bool(scale_obs)
        self.crop = _check_crop(crop)
        top, bottom, left, right = self.crop
        width, height = self.screen_size  # cv2 order: (width, height)
        # Grayscale observations are computed sparsely from the pooled frames' states; RGB ones by
        # the full resize of the drawn pooled frame.
        if grayscale_obs:
            self._observe = pooled_lib.SparseObservation(self.crop, (height, width))
        else:
            resize = AreaResize((bottom - top, right - left), (height, width))
            self._observe = lambda pooled, limit: resize(pooled_lib.pooled_frame(pooled, self.crop, False), limit)
        self.num_actions = env.num_actions
        self.action_names = env.action_names
        self.observation_shape = (height, width) + (() if grayscale_obs else (3,))
        self.observation_dtype = jnp.float32 if scale_obs else jnp.uint8

    def _describe(self):
        return (
            f"{self.env!r}, noop_max={self.noop_max}, frame_skip={self.frame_skip}, "
            f"screen_size={self.screen_size}, crop={self.crop}"
        )

    def default_params(self):
        return self.env.default_params()

    def game_state(self, state: PreprocessingState) -> EnvState:
        return self.env.game_state(state.inner)

    def pooled_frame(self, state: PreprocessingState):
        """gymnasium's ``obs_buffer[0]`` after the step, cropped: the frame the observation resizes."""
        return pooled_lib.pooled_frame(state.pooled, self.crop, self.grayscale_obs)

    def _observation(self, state: PreprocessingState):
        limit = opaque_inf(self.env.game_state(state.inner).episode_frame)  # frame numbers are >= 0
        obs = self._observe(state.pooled, limit)
        return obs.astype(jnp.float32) / 255.0 if self.scale_obs else obs

    def check_params(self, params):
        self.env.check_params(params)

    def initial(self, key, params):
        _, key_reset = jax.random.split(key)
        return self.reset_with_noops(key_reset, params, self._noops(key))

    def _noops(self, key):
        key_noops, _ = jax.random.split(key)
        return jax.random.randint(key_noops, (), 1, self.noop_max + 1) if self.noop_max > 0 else jnp.int32(0)

    def reset_table(self, params):
        """Row k: the reset after k + 1 no-ops (after none when ``noop_max`` is 0). The no-ops are
        NOOPs, and a sticky repeat after a reset repeats NOOP, so the key picks only the count; the
        inner env's reset must itself be deterministic (a one-row table)."""
        inner = self.env.reset_table(params)
        if inner is None or jax.tree_util.tree_leaves(inner)[0].shape[0] != 1:
            return None
        counts = jnp.arange(1, self.noop_max + 1) if self.noop_max > 0 else jnp.zeros(1, jnp.int32)
        return jax.vmap(self.reset_with_noops, in_axes=(None, None, 0))(jax.random.PRNGKey(0), params, counts)

    def reset_row(self, key):
        return jnp.maximum(self._noops(key) - 1, 0)

    def episode_step_limit(self, params) -> int | None:
        inner = self.env.episode_step_limit(params)  # steps of one frame each (frameskip 1)
        return None if inner is None else -(-inner // self.frame_skip)

    def reset_with_noops(self, key, params, noops):
        """Reset, then ``noops`` NOOP steps of the inner env (gymnasium draws 1..noop_max)."""
        key, k0 = jax.random.split(key)
        inner = self.env.initial_state(k0, params)

        def noop(i, carry):
            inner, key = carry
            key, k_step, k_reset = jax.random.split(key, 3)
            stepped, _, terminated, truncated, _ = self.env.step_state(k_step, inner, 0, params)
            fresh = self.env.initial_state(k_reset, params)
            stepped = select_tree(terminated | truncated, fresh, stepped)
            return select_tree(i < noops, stepped, inner), key

        inner, _ = jax.lax.fori_loop(0, self.noop_max, noop, (inner, key))
        game = self.env.game_state(inner)
        state = PreprocessingState(
            inner=inner, pooled=pooled_lib.single(game), previous=game, previous_valid=jnp.bool_(False)
        )
        return self._observation(state), state

    def transition(self, key, state: PreprocessingState, action, params):
        keys = jax.random.split(key, self.frame_skip)

        def advance(carry, k):
            """One emulated frame, skipped once the episode has ended inside this step."""
            inner, reward, done, agg = carry
            stepped, r, terminated, truncated, info = self.env.step_state(k, inner, action, params)
            inner = select_tree(done, inner, stepped)
            reward = reward + jnp.where(done, 0.0, r)
            agg = {name: agg[name] + jnp.where(done, 0, info[name]) for name in agg}
            ends = ~done & (terminated | truncated)
            return (inner, reward, done | ends, agg), (~done & ~ends, terminated, truncated)

        # All frames are emulated in one scan, so XLA compiles the game's logic once whatever the
        # frame skip. The scan hands out each frame's game state; the last two are grabbed (as game
        # states, not pixels) into the buffers gymnasium grabs them into. It breaks out of the loop
        # before grabbing the frame that ended the episode.
        def frame(carry, k):
            carry, (grab, terminated, truncated) = advance(carry, k)
            return carry, (self.env.game_state(carry[0]), grab, terminated, truncated)

        def at(i):
            return jax.tree_util.tree_map(lambda x: x[i], games)

        carry = (state.inner, jnp.float32(0), jnp.bool_(False), _frame_info_zero())
        carry, (games, grabs, terms, truncs) = jax.lax.scan(frame, carry, keys)
        pooled, previous, previous_valid = state.pooled, state.previous, state.previous_valid
        grab_previous = jnp.bool_(False)
        if self.frame_skip >= 2:
            grab_previous = grabs[self.frame_skip - 2]
            previous = select_tree(grab_previous, at(self.frame_skip - 2), previous)
            previous_valid = previous_valid | grab_previous
        grab, term, trunc = grabs[-1], terms[-1], truncs[-1]
        pooled = select_tree(grab, pooled_lib.single(at(self.frame_skip - 1)), pooled)
        inner, reward, _, agg = carry
        if self.frame_skip > 1:  # in place, as gymnasium's np.maximum(out=buf[0])
            pooled = pooled_lib.union(pooled, previous, grab_previous)
        # Once the episode ends the inner state is frozen, so the last frame's flags are the step's.
        terminated, truncated = term, trunc
        info = game_info(self.env.game_state(inner)) | agg | {"raw_reward": reward}
        new_state = PreprocessingState(inner=inner, pooled=pooled, previous=previous, previous_valid=previous_valid)
        return self._observation(new_state), new_state, reward, terminated, truncated, info


def _check_crop(crop):
    if crop is None:
        return (0, render.HEIGHT, 0, render.WIDTH)
    try:
        top, bottom, left, right = (int(v) for v in crop)
    except (TypeError, ValueError):
        raise ValueError(f"invalid crop {crop!r}: expected (top, bottom, left, right)") from None
    if not (0 <= top < bottom <= render.HEIGHT and 0 <= left < right <= render.WIDTH):
        raise ValueError(
            f"invalid crop {crop!r}: need 0 <= top < bottom <= {render.HEIGHT} and "
            f"0 <= left < right <= {render.WIDTH}"
        )
    return top, bottom, left, right


# --- frame stack and action subsets ---------------------------------------------------------------


@struct.dataclass
class StackState:
    inner: object
    stack: jax.Array  # (stack_size, *obs_shape), oldest first


class FrameStackObservation(Environment):
    """gymnasium.wrappers.FrameStackObservation(env, stack_size), padding_type='reset': the reset
    observation fills the stack; frames on a new leading axis, oldest first."""

    def __init__(self, env: Environment, stack_size: int = 4):
        if stack_size < 1:
            raise ValueError(f"invalid stack_size {stack_size!r}: must be >= 1")
        self.env = env
        self.stack_size = int(stack_size)
        self.num_actions = env.num_actions
        self.action_names = env.action_names
        self.observation_shape = (self.stack_size,) + tuple(env.observation_shape)
        self.observation_dtype = env.observation_dtype

    def _describe(self):
        return f"{self.env!r}, stack_size={self.stack_size}"

    def default_params(self):
        return self.env.default_params()

    def game_state(self, state: StackState) -> EnvState:
        return self.env.game_state(state.inner)

    def check_params(self, params):
        self.env.check_params(params)

    def initial(self, key, params):
        obs, inner = self.env.initial(key, params)
        stack = jnp.broadcast_to(obs, self.observation_shape)
        return stack, StackState(inner=inner, stack=stack)

    def reset_table(self, params):
        table = self.env.reset_table(params)
        if table is None:
            return None
        obs, inner = table
        stack = jnp.broadcast_to(obs[:, None], (obs.shape[0],) + self.observation_shape)
        return stack, StackState(inner=inner, stack=stack)

    def reset_row(self, key):
        return self.env.reset_row(key)

    def episode_step_limit(self, params) -> int | None:
        return self.env.episode_step_limit(params)

    def transition(self, key, state: StackState, action, params):
        obs, inner, reward, terminated, truncated, info = self.env.transition(key, state.inner, action, params)
        stack = jnp.concatenate([state.stack[1:], obs[None]], axis=0)
        return stack, StackState(inner=inner, stack=stack), reward, terminated, truncated, info


class ActionSubset(Wrapper):
    """Expose only some of the inner env's actions, e.g. the paper's (NOOP, RIGHT=up, LEFT=down)."""

    def __init__(self, env: Environment, actions=(0, 2, 3), names=("NOOP", "UP", "DOWN")):
        actions = tuple(int(a) for a in actions)
        bad = [a for a in actions if not 0 <= a < env.num_actions]
        if bad or not actions:
            raise ValueError(f"invalid action subset {actions!r}: inner actions are 0..{env.num_actions - 1}")
        if len(names) != len(actions):
            raise ValueError(f"action subset {actions!r} needs one name each, got {names!r}")
        super().__init__(env)
        self.actions = actions
        self.action_names = tuple(names)
        self.num_actions = len(actions)

    def _describe(self):
        return f"{self.env!r}, actions={self.actions}"

    def _inner(self, action):
        """The inner action; a traced action outside the subset acts as NOOP (inner action 0)."""
        action = jnp.asarray(action, jnp.int32)
        valid = (action >= 0) & (action < self.num_actions)
        mapped = jnp.asarray(self.actions, jnp.int32)[jnp.clip(action, 0, self.num_actions - 1)]
        return jnp.where(valid, mapped, 0)

    def transition(self, key, state, action, params):
        return self.env.transition(key, state, self._inner(action), params)

    def step_state(self, key, state, action, params):
        return self.env.step_state(key, state, self._inner(action), params)
