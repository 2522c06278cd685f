"""Raw frames/s of the jaxpong env (one emulator frame per step, RGB obs rendered every frame),
side by side with one ALE env.

For each batch size N the env is ``vmap``-ed over N games inside one ``jax.lax.scan``:

* a fresh uniform random action in 0..5 per env per frame, drawn inside the scan from a PRNG key;
* the full ``jaxpong.env.step`` (game logic + the ``uint8[210, 160, 3]`` RGB render);
* envs whose episode ended (terminated or truncated) are reset to ``initial_state()`` with
  ``jnp.where`` on the state tree;
* every obs byte is consumed: each step's frames are carried to the next iteration (so they are
  materialised in memory as the uint8 array ``env.step`` returns) and read whole there
  (``harness.consume``), so XLA can neither drop nor subsample the rendering. Obs are never stacked
  in the scan output.

Compile time (``jit(...).lower(...).compile()``) is reported separately, and so is the first call.
Then jaxpong at that N, gymnasium ``ALE/Pong-v5`` (``frameskip=1, repeat_action_probability=0``: RGB
obs, i.e. ``getScreenRGB`` every frame, random actions) and a raw ``ale.act`` + ``ale.getScreenRGB``
loop are timed in ``--repeats`` interleaved rounds (``harness.interleave``). frames/s is the best
round, the median beside it; ``x ALE`` is the median over rounds of jaxpong / gymnasium ALE in the
same round.

    PYTHONPATH=. python benchmarks/env_raw.py            # full run
    PYTHONPATH=. python benchmarks/env_raw.py --quick    # smoke run, N = 1, 64
    PYTHONPATH=. python benchmarks/env_raw.py --num-envs 1 256 --frames 512
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxpong import env
from jaxpong.state import initial_state
from harness import compile_seconds, consume, interleave, round_ratio, summary
from machine import cpu_model, git_rev

DEFAULT_NUM_ENVS = (1, 4, 16, 64, 256, 1024, 4096)


# --------------------------------------------------------------------------------------------------
# jaxpong
# --------------------------------------------------------------------------------------------------


def make_rollout(num_envs: int, num_frames: int, params, render: bool = True):
    """``rollout(key) -> (checksum, episodes_ended)`` over ``num_frames`` frames of ``num_envs`` envs.

    ``render=False`` (``--no-render``) runs only the game logic (``env.step_state``) and checksums
    the player's paddle instead of a frame: the cost of everything but drawing.
    """
    init = initial_state()

    def step_one(state, action):
        if render:
            obs, state, reward, terminated, truncated, _ = env.step(None, state, action, params)
        else:
            state, reward, terminated, truncated, _ = env.step_state(state, action, params)
            obs = state.player_y
        return obs, state, terminated | truncated

    batched_step = jax.vmap(step_one)

    def body(carry, _):
        key, state, frame, total, episodes = carry
        # The last step's frames, as env.step returned them, read whole from the loop's buffer.
        total = total + consume(frame)
        key, sub = jax.random.split(key)
        actions = jax.random.randint(sub, (num_envs,), 0, env.NUM_ACTIONS, dtype=jnp.int32)
        frame, state, done = batched_step(state, actions)
        # Auto-reset finished envs to the (constant) reset state.
        state = jax.tree_util.tree_map(lambda i, s: jnp.where(done, i, s), init, state)
        episodes = episodes + jnp.sum(done, dtype=jnp.int32)
        return (key, state, frame, total, episodes), None

    def rollout(key):
        state = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (num_envs,)), init)
        frame = jnp.zeros((num_envs,) + (env.OBSERVATION_SHAPE if render else ()), jnp.uint8 if render else jnp.int32)
        carry = (key, state, frame, jnp.uint32(0), jnp.int32(0))
        (_, _, frame, total, episodes), _ = jax.lax.scan(body, carry, None, length=num_frames)
        return total + consume(frame), episodes

    return rollout


def default_frames(num_envs: int, total: int) -> int:
    """Frames per env so that each N steps about ``total`` frames in all (at least 4 per env)."""
    return max(total // num_envs, 4)


class JaxRaw:
    """One compiled rollout of ``num_frames`` frames of ``num_envs`` envs; ``run()`` returns frames."""

    def __init__(self, num_envs: int, num_frames: int, params, render: bool = True):
        self.compiled, self.compile_s = compile_seconds(jax.jit(make_rollout(num_envs, num_frames, params, render)),
                                                        jax.random.key(0))
        t0 = time.perf_counter()
        jax.block_until_ready(self.compiled(jax.random.key(1)))
        self.first_s = time.perf_counter() - t0
        self.frames, self.calls, self.episodes = num_envs * num_frames, 2, 0

    def run(self):
        _, episodes = jax.block_until_ready(self.compiled(jax.random.key(self.calls)))
        self.calls += 1
        self.episodes += int(episodes)
        return self.frames


# --------------------------------------------------------------------------------------------------
# ALE reference (single env)
# --------------------------------------------------------------------------------------------------


def _make_ale_env(seed: int):
    import gymnasium as gym
    import ale_py

    gym.register_envs(ale_py)
    # obs_type="rgb" (the default): every step returns getScreenRGB's frame.
    e = gym.make("ALE/Pong-v5", frameskip=1, repeat_action_probability=0.0)
    e.reset(seed=seed)
    return e


class AleGym:
    """gymnasium ``ALE/Pong-v5`` (frameskip 1, no sticky actions), uniform random actions drawn
    outside the loop; ``run()`` returns frames."""

    def __init__(self, num_frames: int, seed: int = 0):
        self.env = _make_ale_env(seed)
        self.rng = np.random.default_rng(seed)
        self.num_frames, self.n_act, self.checksum = num_frames, int(self.env.action_space.n), 0

    def run(self):
        obs = None
        for a in self.rng.integers(0, self.n_act, size=self.num_frames):
            obs, _, terminated, truncated, _ = self.env.step(a)
            if terminated or truncated:
                self.env.reset()
        self.checksum += int(obs[100, 80, 0])
        return self.num_frames


class AleRaw:
    """Bare ``ale.act(a)`` + ``ale.getScreenRGB(buf)`` loop on the same emulator, reset on game over."""

    def __init__(self, num_frames: int, seed: int = 0):
        self.env = _make_ale_env(seed)
        self.ale = self.env.unwrapped.ale
        self.action_set = list(self.env.unwrapped._action_set)
        self.rng = np.random.default_rng(seed)
        h, w = self.ale.getScreenDims()
        self.buf = np.empty((h, w, 3), np.uint8)
        self.num_frames = num_frames

    def run(self):
        ale, buf = self.ale, self.buf
        for i in self.rng.integers(0, len(self.action_set), size=self.num_frames):
            ale.act(self.action_set[i])
            ale.getScreenRGB(buf)
            if ale.game_over():
                ale.reset_game()
        return self.num_frames


# --------------------------------------------------------------------------------------------------


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--num-envs", type=int, nargs="+", default=None,
                    help=f"batch sizes N (default: {' '.join(map(str, DEFAULT_NUM_ENVS))})")
    ap.add_argument("--frames", type=int, default=None,
                    help="frames per env per timed call, for every N (default: --total-frames / N, at least 4)")
    ap.add_argument("--total-frames", type=int, default=65536,
                    help="frames per timed call summed over the N envs, when --frames is not given (default 65536)")
    ap.add_argument("--repeats", type=int, default=5, help="interleaved rounds per N (default 5)")
    ap.add_argument("--ale-frames", type=int, default=10000, help="frames per timed ALE run (default 10000)")
    ap.add_argument("--no-ale", action="store_true", help="skip the ALE reference")
    ap.add_argument("--no-render", action="store_true",
                    help="game logic only (env.step_state, no frame drawn): not comparable with ALE's RGB numbers")
    ap.add_argument("--quick", action="store_true", help="smoke run: N = 1, 64, 2048 frames per call, 2 rounds")
    args = ap.parse_args(argv)
    if args.quick:
        num_envs = args.num_envs or [1, 64]
        args.total_frames, args.repeats, args.ale_frames = min(args.total_frames, 2048), min(args.repeats, 2), 2000
    else:
        num_envs = args.num_envs or list(DEFAULT_NUM_ENVS)
    if min(num_envs) < 1 or (args.frames is not None and args.frames < 1) or args.repeats < 1:
        ap.error("--num-envs, --frames and --repeats must be >= 1")

    params = env.default_params()
    dev = jax.devices()[0]
    print(f"jaxpong {git_rev(('jaxpong/render.py', 'jaxpong/game.py', 'jaxpong/env.py'))} | jax {jax.__version__} on "
          f"{dev.platform} ({dev.device_kind}) | nproc {os.cpu_count()} | CPU {cpu_model()}")
    ale = {} if args.no_ale else {"ALE gym": AleGym(args.ale_frames), "ALE raw": AleRaw(args.ale_frames)}
    if ale:
        import ale_py

        print(f"ALE: ale-py {ale_py.__version__}, one env, {args.ale_frames} random-action frames per run, RGB every frame "
              f"(gym = gymnasium ALE/Pong-v5 frameskip=1 rap=0; raw = ale.act + getScreenRGB)")
    what = "env.step_state (NO render)" if args.no_render else "env.step (RGB obs every frame)"
    print(f"jaxpong {what}, vmap over N envs inside lax.scan; {args.repeats} interleaved rounds per N with ALE; "
          "frames/s best (median); x ALE = median per-round ratio to gymnasium ALE; f/CPU-s = frames per "
          "second of this process's CPU time; cores / other = cores this process / other processes used")
    header = (f"{'N envs':>6} | {'frames/env':>10} | {'frames/s':>9} | {'(median)':>9} | {'x ALE':>6} | "
              f"{'ALE gym':>8} | {'ALE raw':>8} | {'compile s':>9} | {'1st call s':>10} | {'f/CPU-s':>8} | "
              f"{'cores':>5} | {'other':>5} | {'episodes':>8}")
    print(header)
    print("-" * len(header), flush=True)
    for n in num_envs:
        frames = args.frames or default_frames(n, args.total_frames)
        jax_env = JaxRaw(n, frames, params, render=not args.no_render)
        systems = {"jaxpong": jax_env.run} | {name: a.run for name, a in ale.items()}
        results = interleave(systems, args.repeats, report=None)
        x = summary(results["jaxpong"])
        ratio = f"{round_ratio(results['jaxpong'], [s.rate for s in results['ALE gym']]):6.2f}" if ale else f"{'-':>6}"
        ale_cols = " | ".join(f"{summary(results[k])['best']:>8.0f}" if k in results else f"{'-':>8}"
                              for k in ("ALE gym", "ALE raw"))
        print(f"{n:>6} | {frames:>10} | {x['best']:>9.0f} | {x['median']:>9.0f} | {ratio} | {ale_cols} | "
              f"{jax_env.compile_s:>9.2f} | {jax_env.first_s:>10.2f} | {x['best'] / max(x['cores'], 1e-9):>8.0f} | "
              f"{x['cores']:>5.2f} | {x['other']:>5.2f} | {jax_env.episodes:>8}", flush=True)


if __name__ == "__main__":
    main()
