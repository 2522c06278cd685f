"""Raw frames/s of the jaxpong env (one emulator frame per step, RGB obs rendered every frame).

For each batch size N the env is ``vmap``-ed over N games inside one ``jax.lax.scan``:

* a fresh uniform random action in 0..5 per env per frame, drawn inside the scan from a PRNG key;
* the full ``jaxpong.env.step`` (game logic + the ``uint8[210, 160, 3]`` RGB render);
* envs whose episode ended (terminated or truncated) are reset to ``initial_state()`` with
  ``jnp.where`` on the state tree;
* every obs pixel is consumed: the sum of each frame's obs (as int32, wrapping) is added to a
  checksum in the carry, so XLA cannot drop the rendering. Obs are never stacked in the scan output
  (4096 envs x 210x160x3 bytes is 413 MB per frame step).

Compile time (``jit(...).lower(...).compile()``) is reported separately; after one warm-up call the
steady-state time is the median of ``--repeats`` timed calls (``jax.block_until_ready``); the best is
printed too.

In the same run ALE's single-env speed is measured as the reference: gymnasium ``ALE/Pong-v5`` with
``frameskip=1, repeat_action_probability=0`` (RGB obs, i.e. ``getScreenRGB`` every frame) stepping
random actions, and a raw ``ale.act`` + ``ale.getScreenRGB`` loop.

    PYTHONPATH=. python benchmarks/env_raw.py            # full run (a few minutes on 2 CPU cores)
    PYTHONPATH=. python benchmarks/env_raw.py --quick    # smoke run, N = 1, 64, < 1 minute
    PYTHONPATH=. python benchmarks/env_raw.py --num-envs 1 256 --frames 512
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxpong import env
from jaxpong.state import initial_state

DEFAULT_NUM_ENVS = (1, 4, 16, 64, 256, 1024, 4096)


# --------------------------------------------------------------------------------------------------
# jaxpong
# --------------------------------------------------------------------------------------------------


def make_rollout(num_envs: int, num_frames: int, params):
    """``rollout(key) -> (checksum, episodes_ended)`` over ``num_frames`` frames of ``num_envs`` envs."""
    init = initial_state()

    def step_one(state, action):
        obs, state, reward, terminated, truncated, _ = env.step(None, state, action, params)
        return obs, state, terminated | truncated

    batched_step = jax.vmap(step_one)

    def body(carry, _):
        key, state, checksum, episodes = carry
        key, sub = jax.random.split(key)
        actions = jax.random.randint(sub, (num_envs,), 0, env.NUM_ACTIONS, dtype=jnp.int32)
        obs, state, done = batched_step(state, actions)
        # Consume every pixel: wrapping int32 sum of the whole (N, 210, 160, 3) frame batch.
        checksum = checksum + jnp.sum(obs, dtype=jnp.int32)
        # Auto-reset finished envs to the (constant) reset state.
        state = jax.tree_util.tree_map(lambda i, s: jnp.where(done, i, s), init, state)
        episodes = episodes + jnp.sum(done, dtype=jnp.int32)
        return (key, state, checksum, episodes), None

    def rollout(key):
        state = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (num_envs,)), init)
        carry = (key, state, jnp.int32(0), jnp.int32(0))
        (_, _, checksum, episodes), _ = jax.lax.scan(body, carry, None, length=num_frames)
        return checksum, episodes

    return rollout


def default_frames(num_envs: int, total: int) -> int:
    """Frames per env so that each N steps about ``total`` frames in all (at least 8 per env)."""
    return max(total // num_envs, 8)


def bench_jax(num_envs: int, num_frames: int, repeats: int, params):
    rollout = make_rollout(num_envs, num_frames, params)
    key = jax.random.key(0)
    t0 = time.perf_counter()
    compiled = jax.jit(rollout).lower(key).compile()
    compile_s = time.perf_counter() - t0

    t0 = time.perf_counter()
    jax.block_until_ready(compiled(jax.random.key(1)))  # warm-up (first execution, allocations)
    first_s = time.perf_counter() - t0

    times, episodes = [], 0
    for r in range(repeats):
        t0 = time.perf_counter()
        checksum, ep = jax.block_until_ready(compiled(jax.random.key(2 + r)))
        times.append(time.perf_counter() - t0)
        episodes += int(ep)
    frames = num_envs * num_frames
    return {
        "num_envs": num_envs,
        "frames_per_env": num_frames,
        "fps_median": frames / statistics.median(times),
        "fps_best": frames / min(times),
        "compile_s": compile_s,
        "first_s": first_s,
        "episodes": episodes,
        "checksum": int(checksum),
    }


# --------------------------------------------------------------------------------------------------
# ALE reference (single env)
# --------------------------------------------------------------------------------------------------


def bench_ale_gym(num_frames: int, repeats: int, seed: int = 0):
    import gymnasium as gym
    import ale_py

    gym.register_envs(ale_py)
    e = gym.make("ALE/Pong-v5", frameskip=1, repeat_action_probability=0.0)  # obs_type="rgb"
    e.reset(seed=seed)
    rng = np.random.default_rng(seed)
    n_act = e.action_space.n
    acc = 0

    def run():
        nonlocal acc
        actions = rng.integers(0, n_act, size=num_frames)
        t0 = time.perf_counter()
        for a in actions:
            obs, _, terminated, truncated, _ = e.step(a)
            if terminated or truncated:
                e.reset()
        dt = time.perf_counter() - t0
        acc += int(obs[100, 80, 0])  # touch the last frame
        return dt

    run()  # warm-up
    times = [run() for _ in range(repeats)]
    e.close()
    return num_frames / statistics.median(times), num_frames / min(times)


def bench_ale_raw(num_frames: int, repeats: int, seed: int = 0):
    import gymnasium as gym
    import ale_py

    gym.register_envs(ale_py)
    e = gym.make("ALE/Pong-v5", frameskip=1, repeat_action_probability=0.0)
    e.reset(seed=seed)
    ale = e.unwrapped.ale
    action_set = list(e.unwrapped._action_set)
    rng = np.random.default_rng(seed)
    h, w = ale.getScreenDims()
    buf = np.empty((h, w, 3), np.uint8)

    def run():
        actions = [action_set[i] for i in rng.integers(0, len(action_set), size=num_frames)]
        t0 = time.perf_counter()
        for a in actions:
            ale.act(a)
            ale.getScreenRGB(buf)
            if ale.game_over():
                ale.reset_game()
        return time.perf_counter() - t0

    run()  # warm-up
    times = [run() for _ in range(repeats)]
    e.close()
    return num_frames / statistics.median(times), num_frames / min(times)


# --------------------------------------------------------------------------------------------------


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--num-envs", type=int, nargs="+", default=None,
                    help=f"batch sizes N (default {' '.join(map(str, DEFAULT_NUM_ENVS))})")
    ap.add_argument("--frames", type=int, default=None,
                    help="frames per env per timed call (default: about --total-frames / N, >= 8)")
    ap.add_argument("--total-frames", type=int, default=32768,
                    help="frames per timed call summed over envs, when --frames is not given")
    ap.add_argument("--repeats", type=int, default=3, help="timed calls per N (median reported)")
    ap.add_argument("--ale-frames", type=int, default=20000, help="frames per timed ALE run")
    ap.add_argument("--no-ale", action="store_true", help="skip the ALE reference")
    ap.add_argument("--quick", action="store_true", help="smoke run: N = 1, 64, few frames")
    args = ap.parse_args(argv)

    if args.quick:
        num_envs = args.num_envs or [1, 64]
        args.total_frames = min(args.total_frames, 2048)
        args.repeats = min(args.repeats, 2)
        args.ale_frames = min(args.ale_frames, 2000)
    else:
        num_envs = args.num_envs or list(DEFAULT_NUM_ENVS)

    params = env.default_params()
    print(f"jax {jax.__version__} on {jax.devices()[0].platform} ({jax.devices()[0]}), "
          f"nproc {os.cpu_count()}, CPU {cpu_model()}")

    ale_fps = None
    if not args.no_ale:
        import ale_py

        gym_med, gym_best = bench_ale_gym(args.ale_frames, args.repeats)
        raw_med, raw_best = bench_ale_raw(args.ale_frames, args.repeats)
        ale_fps = gym_med
        print(f"ale-py {ale_py.__version__}, {args.ale_frames} frames x {args.repeats} runs, "
              f"median (best):")
        print(f"  gymnasium ALE/Pong-v5 frameskip=1 rap=0 (RGB obs): "
              f"{gym_med:9.0f} frames/s ({gym_best:.0f})")
        print(f"  raw ale.act + getScreenRGB loop:                  "
              f"{raw_med:9.0f} frames/s ({raw_best:.0f})")

    print()
    print("jaxpong env.step (RGB render every frame), vmap over N inside lax.scan; "
          f"frames/s = median of {args.repeats} timed calls (best in brackets); "
          "ratio vs gymnasium ALE single env")
    header = (f"{'N envs':>7} | {'frames/env':>10} | {'frames/s':>10} | {'(best)':>10} | "
              f"{'x ALE':>7} | {'compile s':>9} | {'1st call s':>10} | {'episodes':>8}")
    print(header)
    print("-" * len(header))
    for n in num_envs:
        frames = args.frames or default_frames(n, args.total_frames)
        r = bench_jax(n, frames, args.repeats, params)
        ratio = f"{r['fps_median'] / ale_fps:7.2f}" if ale_fps else f"{'-':>7}"
        print(f"{n:>7} | {frames:>10} | {r['fps_median']:>10.0f} | {r['fps_best']:>10.0f} | "
              f"{ratio} | {r['compile_s']:>9.2f} | {r['first_s']:>10.2f} | {r['episodes']:>8}",
              flush=True)


if __name__ == "__main__":
    main()
