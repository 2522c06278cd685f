"""``jaxpong.make(env_id, **kwargs) -> (env, params)``: named presets mirroring gymnasium's ids.

- ``"Pong-v5"`` = ``ALE/Pong-v5``: frameskip 4, sticky actions p = 0.25, 6 actions, 108,000-frame cap.
- ``"PongNoFrameskip-v4"``: frameskip 1, no sticky actions.
- ``"PongDQN-v0"``: the paper's training environment: ``PongNoFrameskip-v4`` under
  ``AtariPreprocessing`` (30 no-op starts, frame skip 4 with max-pool, grayscale) with a crop of the
  playfield before the 84x84 resize, 3 actions (no-op, up, down), reward shaping (+75 / -75 per point,
  +15 aligned, +30 per hit) and a stack of 4.

Keyword names are gymnasium's (``frameskip``, ``repeat_action_probability``, ``full_action_space``,
``max_num_frames_per_episode``) plus, for PongDQN-v0, the shaping weights, ``crop``, ``noop_max``,
``screen_size`` and ``stack_size``. Unknown ids or keywords and out-of-range values raise ValueError.
"""

from __future__ import annotations

import difflib

from jaxpong.shaping import RewardShaping
from jaxpong.state import ALE_MAX_FRAMES_PER_EPISODE
from jaxpong.wrappers import ActionSubset, AtariEnv, AtariParams, AtariPreprocessing, FrameStackObservation

PLAYFIELD_CROP = (34, 194, 0, 160)  # the rows between the walls, full width


def _atari(frameskip, repeat_action_probability, full_action_space, max_num_frames_per_episode):
    env = AtariEnv(frameskip=frameskip, full_action_space=full_action_space)
    params = AtariParams(
        max_num_frames_per_episode=int(max_num_frames_per_episode),
        repeat_action_probability=float(repeat_action_probability),
    )
    env.check_params(params)
    return env, params


def _pong_v5(frameskip=4, repeat_action_probability=0.25, full_action_space=False,
             max_num_frames_per_episode=ALE_MAX_FRAMES_PER_EPISODE):
    return _atari(frameskip, repeat_action_probability, full_action_space, max_num_frames_per_episode)


def _pong_noframeskip_v4(frameskip=1, repeat_action_probability=0.0, full_action_space=False,
                         max_num_frames_per_episode=ALE_MAX_FRAMES_PER_EPISODE):
    return _atari(frameskip, repeat_action_probability, full_action_space, max_num_frames_per_episode)


def _pong_dqn_v0(repeat_action_probability=0.0, max_num_frames_per_episode=ALE_MAX_FRAMES_PER_EPISODE, noop_max=30,
                 frame_skip=4, screen_size=84, crop=PLAYFIELD_CROP, stack_size=4,
                 point_reward=75.0, concede_reward=-75.0, aligned_reward=15.0, hit_reward=30.0):
    base, params = _atari(1, repeat_action_probability, False, max_num_frames_per_episode)
    env = AtariPreprocessing(base, noop_max=noop_max, frame_skip=frame_skip, screen_size=screen_size, crop=crop)
    env = ActionSubset(env, actions=(0, 2, 3), names=("NOOP", "UP", "DOWN"))
    env = RewardShaping(env, point=point_reward, concede=concede_reward, aligned=aligned_reward, hit=hit_reward)
    return FrameStackObservation(env, stack_size=stack_size), params


REGISTRY = {
    "Pong-v5": _pong_v5,
    "PongNoFrameskip-v4": _pong_noframeskip_v4,
    "PongDQN-v0": _pong_dqn_v0,
}


def make(env_id: str, **kwargs):
    """Build a registered env: returns ``(env, params)``."""
    if env_id not in REGISTRY:
        close = difflib.get_close_matches(str(env_id), REGISTRY, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ValueError(f"unknown env id {env_id!r}{hint}: registered ids are {', '.join(REGISTRY)}")
    factory = REGISTRY[env_id]
    allowed = factory.__code__.co_varnames[: factory.__code__.co_argcount]
    unknown = sorted(set(kwargs) - set(allowed))
    if unknown:
        raise ValueError(f"unknown keyword {unknown[0]!r} for {env_id}: allowed are {', '.join(allowed)}")
    return factory(**kwargs)
