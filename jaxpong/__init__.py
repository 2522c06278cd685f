"""jaxpong: ALE's Atari 2600 Pong in pure JAX, frame-exact, plus a DQN trainer built on it."""

from jaxpong import env
from jaxpong.state import EnvParams, EnvState

__all__ = ["env", "EnvParams", "EnvState"]
__version__ = "0.1.0"
