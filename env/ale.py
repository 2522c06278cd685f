"""The bridge to ALE, the oracle: run ALE and jaxpong side by side, and read a jaxpong state out of ALE.

ALE is driven through gymnasium's ``ALE/Pong-v5`` (frameskip 1, no sticky actions) but stepped with
``ale.act`` directly, one emulator frame at a time, so both sides see exactly the same frames.

A jaxpong state is RAM plus what ALE keeps outside RAM: the paddle resistance (host side in ALE,
tracked here from the actions with ALE's arithmetic), FIRE of the last frame (tracked from the
actions), the collision latches of the last drawn frame (recomputed from the state's geometry, which
is how the TIA latched them), and how the last frame was drawn (attract colours: read off the
screen; the power-on stale ball: only in the reset frame).
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxpong import env as jenv
from jaxpong import render
from jaxpong.core import select_tree
from jaxpong.state import PADDLE_DEFAULT, PADDLE_DELTA, PADDLE_MAX, PADDLE_MIN, EnvState

# RAM byte mirrored by each EnvState field (signed bytes are stored as 8-bit two's complement).
RAM_OF_FIELD = {
    "pot_reading": 4,
    "frame_counter": 8,
    "timer_hi": 9,
    "attract_timer": 10,
    "serve_timer": 11,
    "score_enemy": 13,
    "score_player": 14,
    "last_hitter": 18,
    "enemy_target": 21,
    "ball_x": 49,
    "enemy_y": 50,
    "player_y": 51,
    "ball_y": 54,
    "ball_dy": 56,
    "ball_dx": 58,
    "pot_smoothed": 60,
}
SIGNED_FIELDS = ("ball_dx", "ball_dy")
BACKGROUND_PALETTE_INDEX = 0x22  # the background's colour before the colour offset


WALL_PALETTE_INDEX = 0x0F


def _colour_offset(screen) -> int:
    """The colour offset the last frame was drawn with, read off its background and wall pixels.
    The TIA drops bit 0 of a colour, so the background gives the offset up to its bit 0, and the
    wall (an odd base, where that bit carries) decides it."""
    even = (int(screen[22, 0]) - BACKGROUND_PALETTE_INDEX) & 0xFE
    odd_wall = (WALL_PALETTE_INDEX + even + 1) & 0xFE
    return even + 1 if int(screen[30, 80]) == odd_wall else even


def make_ale(seed: int | None = 0, repeat_action_probability: float = 0.0):
    """A gymnasium ``ALE/Pong-v5`` with one emulator frame per step, reset; returns (env, ale)."""
    import ale_py
    import gymnasium as gym

    gym.register_envs(ale_py)
    env = gym.make(
        "ALE/Pong-v5", frameskip=1, repeat_action_probability=repeat_action_probability
    )
    env.reset(seed=seed)
    return env, env.unwrapped.ale


def ale_action_set(gym_env) -> list:
    """ALE's own action codes for Pong's action indices 0..5 (RIGHT is ALE action 3, not 2)."""
    return list(gym_env.unwrapped._action_set)


def next_resistance(resistance: int, action: int) -> int:
    """ALE's paddle arithmetic for one frame of a Pong action (RIGHT = up lowers it)."""
    if action in (2, 4):
        resistance -= PADDLE_DELTA
    elif action in (3, 5):
        resistance += PADDLE_DELTA
    return min(max(resistance, PADDLE_MIN), PADDLE_MAX)


def _signed(b: int) -> int:
    return b - 256 if b >= 128 else b


def _shown_score(ram, ones_ptr: int, tens_ptr: int) -> int:
    """The score the digit pointers (low byte = 202 + 5 * digit) made the last frame draw."""
    return 10 * ((int(ram[tens_ptr]) - 202) // 5) + (int(ram[ones_ptr]) - 202) // 5


def state_from_ale(ale, resistance: int, fire_latch: bool) -> EnvState:
    """The jaxpong state of the frame ALE has just drawn.

    ``resistance`` and ``fire_latch`` are what ALE's last executed action left (see
    ``next_resistance``); ALE does not expose them.
    """
    ram = ale.getRAM()
    fields = {name: int(ram[i]) for name, i in RAM_OF_FIELD.items()}
    for name in SIGNED_FIELDS:
        fields[name] = _signed(fields[name])
    state = EnvState(
        **{k: jnp.int32(v) for k, v in fields.items()},
        resistance=jnp.int32(resistance),
        shown_score_enemy=jnp.int32(_shown_score(ram, 69, 73)),
        shown_score_player=jnp.int32(_shown_score(ram, 71, 75)),
        fire_latch=jnp.bool_(fire_latch),
        ball_hit_wall=jnp.bool_(False),
        ball_hit_enemy=jnp.bool_(False),
        ball_hit_player=jnp.bool_(False),
        game_on=jnp.bool_(int(ram[16]) & 0x80 != 0),
        colour_offset=jnp.int32(_colour_offset(ale.getScreen())),
        stale_ball=jnp.bool_(ale.getEpisodeFrameNumber() == 0),
        episode_frame=jnp.int32(ale.getEpisodeFrameNumber()),
        game_over=jnp.bool_(ale.game_over(with_truncation=False)),
    )
    wall, enemy, player = _collisions(state)
    return state.replace(ball_hit_wall=wall, ball_hit_enemy=enemy, ball_hit_player=player)


_collisions = jax.jit(render.collisions)


def ram_of_state(state: EnvState) -> dict[int, int]:
    """The RAM bytes a jaxpong state mirrors, as ALE would hold them."""
    return {i: int(getattr(state, name)) & 255 for name, i in RAM_OF_FIELD.items()}


def ram_mismatches(state: EnvState, ram) -> dict[str, tuple[int, int]]:
    """Fields whose mirrored RAM byte differs: name -> (jaxpong, ALE)."""
    out = {}
    for name, i in RAM_OF_FIELD.items():
        ours = int(getattr(state, name)) & 255
        if ours != int(ram[i]):
            out[name] = (ours, int(ram[i]))
    return out


# --- side-by-side runner -------------------------------------------------------------------------

Policy = Callable[[np.ndarray, np.random.Generator], int]
"""A policy sees ALE's RAM of the last frame and a numpy RNG, and returns a Pong action 0..5."""


def uniform_random_policy(ram, rng):
    return int(rng.integers(6))


def make_held_random_policy(max_hold: int = 30) -> Policy:
    """Random actions, each held for a random 1..max_hold frames."""
    held = {"action": 0, "left": 0}

    def policy(ram, rng):
        if held["left"] == 0:
            held["action"], held["left"] = int(rng.integers(6)), int(rng.integers(1, max_hold + 1))
        held["left"] -= 1
        return held["action"]

    return policy


def make_tracking_policy(fire_prob: float = 0.5, lapse_prob: float = 0.0) -> Policy:
    """Follows the ball with the paddle at a per-point offset, so it returns the ball from every part
    of the paddle (edge hits, steep angles, wall bounces), pressing FIRE often to reach top speed.
    With ``lapse_prob`` it aims far off the ball for a whole point now and then, so games end."""
    aim = {"offset": 0, "serve_timer": 0}

    def policy(ram, rng):
        ball_y, paddle_y, serve_timer = int(ram[54]), int(ram[51]), int(ram[11])
        if serve_timer > aim["serve_timer"] or aim["serve_timer"] == 0 and serve_timer > 0:
            # A new point: a new place on the paddle, or now and then a lapse.
            lapse = rng.random() < lapse_prob
            aim["offset"] = 60 if lapse else int(rng.integers(-10, 22))
        aim["serve_timer"] = serve_timer
        fire = rng.random() < fire_prob
        if ball_y == 0:
            return 1 if fire else 0
        error = ball_y - aim["offset"] - paddle_y
        if error < -3:
            return 4 if fire else 2  # up
        if error > 3:
            return 5 if fire else 3  # down
        return 1 if fire else 0

    return policy


POLICIES = {
    "random": lambda: uniform_random_policy,
    "held": make_held_random_policy,
    "tracking": make_tracking_policy,
    "tracking-lapses": lambda: make_tracking_policy(lapse_prob=0.35),
}


@dataclasses.dataclass
class ParityResult:
    """What a side-by-side run saw: every frame compared, and the first divergence if any."""

    policy: str
    frames: int = 0
    identical: int = 0
    first_divergence: int | None = None
    divergence: str = ""
    mismatch_classes: dict = dataclasses.field(default_factory=dict)
    episodes: int = 0
    scores: list = dataclasses.field(default_factory=list)  # (player, enemy) per finished episode
    ball_dx_seen: set = dataclasses.field(default_factory=set)  # ALE's ball dx values (coverage)
    ball_dy_seen: set = dataclasses.field(default_factory=set)

    @property
    def percent(self) -> float:
        return 100.0 * self.identical / max(self.frames, 1)


_RAM_FIELD_NAMES = tuple(RAM_OF_FIELD)
_RAM_INDICES = np.array([RAM_OF_FIELD[k] for k in _RAM_FIELD_NAMES])


@jax.jit
def _rollout(state: EnvState, actions, n, params):
    """jaxpong over a chunk of actions: frames, rewards, terminals and mirrored RAM bytes, and the
    state after the first ``n`` actions (the chunk is padded to one compiled length)."""

    def frame(state, inputs):
        action, i = inputs
        advanced, reward, terminated, _, _ = jenv.step_state(state, action, params)
        ram = jnp.stack([getattr(advanced, k) & 255 for k in _RAM_FIELD_NAMES])
        out = (render.render(advanced), reward, terminated, ram)
        return select_tree(i < n, advanced, state), out

    return jax.lax.scan(frame, state, (actions, jnp.arange(actions.shape[0])))


def _record_ale(ale, action_set, policy, rng, frames: int):
    """Play up to ``frames`` frames of ALE (stopping at game over); returns the arrays seen."""
    actions, screens, rewards, terminals, rams = [], [], [], [], []
    for _ in range(frames):
        action = policy(ale.getRAM(), rng)
        rewards.append(ale.act(action_set[action]))
        actions.append(action)
        screens.append(ale.getScreenRGB())
        terminals.append(ale.game_over(with_truncation=False))
        rams.append(ale.getRAM()[_RAM_INDICES])
        if terminals[-1] or ale.game_truncated():
            break
    return (
        np.array(actions, np.int32),
        np.stack(screens),
        np.array(rewards, np.float32),
        np.array(terminals),
        np.stack(rams),
    )


def run_side_by_side(
    policy_name: str,
    frames: int,
    seed: int = 0,
    whole_episodes: bool = True,
    chunk: int = 1024,
    prepare: Callable | None = None,
) -> ParityResult:
    """Play ALE and jaxpong from reset on the same actions and compare every frame, reward, terminal
    and mirrored RAM byte. The policy acts on ALE's RAM; ALE runs a chunk ahead, then jaxpong replays
    the chunk's actions in one ``lax.scan``. With ``whole_episodes`` the last episode is played to its
    end even past ``frames``; a finished episode starts a new one on both sides.

    ``prepare(ale)``, if given, runs on ALE after its first reset and may ``setRAM`` and play NOOP
    frames; jaxpong then jumps in with ``state_from_ale``, so odd situations can be reached fast."""
    rng = np.random.default_rng(seed)
    policy = POLICIES[policy_name]()
    gym_env, ale = make_ale(seed)
    action_set = ale_action_set(gym_env)
    params = jenv.default_params()
    result = ParityResult(policy_name, episodes=1)
    classes: dict[str, int] = {}
    _, state = jenv.reset(None, params)
    if prepare is not None:
        prepare(ale)
        state = state_from_ale(ale, PADDLE_DEFAULT, fire_latch=False)
    while True:
        actions, screens, rewards, terminals, rams = _record_ale(ale, action_set, policy, rng, chunk)
        n = len(actions)
        padded = np.zeros(chunk, np.int32)  # one compiled shape; frames past n are ignored
        padded[:n] = actions
        state, (obs, our_rewards, our_terminals, our_rams) = _rollout(state, padded, n, params)
        obs, our_rewards = np.asarray(obs[:n]), np.asarray(our_rewards[:n])
        our_terminals, our_rams = np.asarray(our_terminals[:n]), np.asarray(our_rams[:n])
        pixel_bad = _frames_differ(obs, screens)
        reward_bad = our_rewards != rewards
        terminal_bad = our_terminals != terminals
        ram_bad = our_rams != rams
        bad = pixel_bad | reward_bad | terminal_bad | ram_bad.any(axis=1)
        for name, mask in [("pixels", pixel_bad), ("reward", reward_bad), ("terminal", terminal_bad)] + [
            (f"RAM {k}", ram_bad[:, j]) for j, k in enumerate(_RAM_FIELD_NAMES)
        ]:
            if mask.any():
                classes[name] = classes.get(name, 0) + int(mask.sum())
        if bad.any() and result.first_divergence is None:
            i = int(np.argmax(bad))
            result.first_divergence = result.frames + i
            what = []
            if pixel_bad[i]:
                what.append(f"{int((obs[i] != screens[i]).any(-1).sum())} pixels differ")
            if reward_bad[i]:
                what.append(f"reward {our_rewards[i]} vs ALE {rewards[i]}")
            if terminal_bad[i]:
                what.append(f"terminated {our_terminals[i]} vs ALE {terminals[i]}")
            what += [
                f"{k} {our_rams[i, j]} vs ALE {rams[i, j]}"
                for j, k in enumerate(_RAM_FIELD_NAMES)
                if ram_bad[i, j]
            ]
            result.divergence = "; ".join(what)
        result.frames += n
        result.identical += int((~bad).sum())
        result.ball_dx_seen |= {int(v) for v in np.unique(rams[:, _RAM_FIELD_NAMES.index("ball_dx")])}
        result.ball_dy_seen |= {int(v) for v in np.unique(rams[:, _RAM_FIELD_NAMES.index("ball_dy")])}
        if terminals[-1] or ale.game_truncated():
            ram = ale.getRAM()
            result.scores.append((int(ram[14]), int(ram[13])))
            if result.frames >= frames:
                break
            gym_env.reset(seed=int(rng.integers(2**31)))
            _, state = jenv.reset(None, params)
            result.episodes += 1
        elif result.frames >= frames and not whole_episodes:
            break
    result.mismatch_classes = classes
    gym_env.close()
    return result


def _frames_differ(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per frame, whether two uint8 frame stacks differ (compared 8 bytes at a time)."""
    n = a.shape[0]
    return (a.reshape(n, -1).view(np.uint64) != b.reshape(n, -1).view(np.uint64)).any(axis=1)
