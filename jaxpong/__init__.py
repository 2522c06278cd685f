"""jaxpong: ALE's Atari 2600 Pong in pure JAX, frame-exact, plus a DQN trainer built on it."""

from jaxpong import env, wrappers
from jaxpong.registry import REGISTRY, make
from jaxpong.state import EnvParams, EnvState

__all__ = ["env", "wrappers", "make", "REGISTRY", "EnvParams", "EnvState"]
__version__ = "0.1.0"
