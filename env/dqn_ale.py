"""The PongDQN-v0 observation pipeline on real ALE, so an agent trained on jaxpong plays ALE unchanged.

``AlePongDQN`` drives gymnasium's ``ALE/Pong-v5`` one emulator frame per ``ale`` step and applies
what jaxpong's ``PongDQN-v0`` applies, in gymnasium's AtariPreprocessing order: no-op starts from the
env's ``np_random``, frame skip with the max of the last two grayscale frames (and its stale
observation when the game ends inside a skip), the crop, cv2's INTER_AREA resize, the action subset
and the frame stack. The settings are read off the jaxpong env, so the two cannot drift apart;
``tests/test_dqn_ale.py`` checks that both give the same observations on the same actions.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxpong.shaping import RewardShaping
from jaxpong.state import ALE_MAX_FRAMES_PER_EPISODE
from jaxpong.wrappers import ActionSubset, AtariPreprocessing, FrameStackObservation


@dataclasses.dataclass(frozen=True)
class PipelineSettings:
    noop_max: int
    frame_skip: int
    crop: tuple
    screen_size: tuple  # (width, height), cv2 order
    stack_size: int
    actions: tuple  # Pong action index for each agent action


def pipeline_settings(env) -> PipelineSettings:
    """Read the preprocessing of a jaxpong ``PongDQN``-style wrapper stack."""
    found = {}
    layer = env
    while layer is not None:
        if isinstance(layer, FrameStackObservation):
            found["stack_size"] = layer.stack_size
        elif isinstance(layer, ActionSubset):
            found["actions"] = layer.actions
        elif isinstance(layer, AtariPreprocessing):
            if not layer.grayscale_obs or layer.scale_obs:
                raise ValueError("the ALE pipeline reproduces grayscale uint8 observations only")
            found.update(noop_max=layer.noop_max, frame_skip=layer.frame_skip, crop=layer.crop, screen_size=layer.screen_size)
        elif not isinstance(layer, RewardShaping):
            break
        layer = getattr(layer, "env", None)
    missing = {"stack_size", "noop_max"} - set(found)
    if missing:
        raise ValueError(f"{env!r} is not a frame-stacked AtariPreprocessing pipeline")
    found.setdefault("actions", tuple(range(6)))
    return PipelineSettings(**found)


class AlePongDQN:
    """Real ALE Pong with jaxpong's PongDQN-v0 observations and actions; rewards are ALE's raw ones."""

    def __init__(self, settings: PipelineSettings, repeat_action_probability: float = 0.0,
                 max_num_frames_per_episode: int = ALE_MAX_FRAMES_PER_EPISODE):
        try:
            import ale_py
            import cv2  # noqa: F401
            import gymnasium as gym
        except ImportError as e:
            raise ValueError(f"the ALE backend needs gymnasium, ale-py and opencv ({e}): pip install -e '.[ale]'") from None

        gym.register_envs(ale_py)
        self.settings = settings
        self.env = gym.make("ALE/Pong-v5", frameskip=1, repeat_action_probability=repeat_action_probability,
                            max_num_frames_per_episode=max_num_frames_per_episode)
        self.ale = self.env.unwrapped.ale
        top, bottom, left, right = settings.crop
        self._crop = (slice(top, bottom), slice(left, right))
        self.noops = 0

    def _gray(self):
        return self.ale.getScreenGrayscale()

    def _observe(self):
        import cv2

        return cv2.resize(self._pooled[self._crop], self.settings.screen_size, interpolation=cv2.INTER_AREA)

    def reset(self, seed: int | None = None) -> np.ndarray:
        self.env.reset(seed=seed)
        s = self.settings
        self.noops = int(self.env.unwrapped.np_random.integers(1, s.noop_max + 1)) if s.noop_max > 0 else 0
        for _ in range(self.noops):
            _, _, terminated, truncated, _ = self.env.step(0)
            if terminated or truncated:
                self.env.reset()
        self._pooled = self._gray()
        self._previous = np.zeros_like(self._pooled)
        obs = self._observe()
        self.stack = np.stack([obs] * s.stack_size)
        return self.stack.copy()

    def step(self, action: int):
        s = self.settings
        if not 0 <= int(action) < len(s.actions):
            raise ValueError(f"invalid action {action!r}: allowed are 0..{len(s.actions) - 1}")
        reward, terminated, truncated = 0.0, False, False
        for t in range(s.frame_skip):
            _, r, terminated, truncated, _ = self.env.step(s.actions[int(action)])
            reward += r
            if terminated or truncated:
                break
            if t == s.frame_skip - 2:
                self._previous = self._gray()
            elif t == s.frame_skip - 1:
                self._pooled = self._gray()
        if s.frame_skip > 1:
            self._pooled = np.maximum(self._pooled, self._previous)
        self.stack = np.concatenate([self.stack[1:], self._observe()[None]])
        return self.stack.copy(), reward, terminated, truncated


def play_ale(env, env_params, network, params, episodes: int, seed: int, epsilon: float = 0.0,
             repeat_action_probability: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """``(scores, truncated)`` of ``episodes`` games of real ALE played by ``network`` (epsilon-greedy)
    through the pipeline and frame limit of the jaxpong ``env``/``env_params`` it was trained on:
    raw scores, and whether the frame limit ended a game before either side won."""
    import jax
    import jax.numpy as jnp

    game = AlePongDQN(pipeline_settings(env), repeat_action_probability, env_params.max_num_frames_per_episode)
    act = jax.jit(lambda obs: jnp.argmax(network.apply(params, obs[None])[0]))
    rng = np.random.default_rng(seed)
    scores, cut = [], []
    for episode in range(episodes):
        obs = game.reset(seed=seed + episode)
        total, terminated, truncated = 0.0, False, False
        while not (terminated or truncated):
            if rng.random() < epsilon:
                action = int(rng.integers(env.num_actions))
            else:
                action = int(act(obs))
            obs, reward, terminated, truncated = game.step(action)
            total += reward
        scores.append(total)
        cut.append(truncated and not terminated)
    return np.array(scores), np.array(cut)
